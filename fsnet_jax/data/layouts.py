"""Writers of the ScanNet, MegaDepth and pairs-file layouts, fed by the synthetic generator.

Layouts under the output folder DIR (the ones LoFTR and SuperGlue made standard; see
`fsnet_jax.data.readers` for what is read back):

- scannet: `DIR/scene%04d_00/color/<i>.jpg`, `depth/<i>.png` (uint16 millimetres),
  `pose/<i>.txt` (4x4 camera-to-world), `intrinsic/intrinsic_{color,depth}.txt` (4x4, as ScanNet's
  exporter writes them), `DIR/intrinsics.npz` (one 3x3 per scene name) and
  `DIR/index/scene%04d_00.npz` (`name` rows (scene, 0, i, j), `score` overlap).
- megadepth: `DIR/Undistorted_SfM/%04d/images/<i>.jpg`,
  `DIR/phoenix/S6/zl548/MegaDepth_v1/%04d/dense0/depths/<i>.h5` (dataset `depth`, float32 metres)
  and `DIR/scene_info/%04d.npz` (`image_paths`, `depth_paths` relative to DIR, `intrinsics`
  [V,3,3], `poses` [V,4,4] world-to-camera, `pair_infos` ((i, j), overlap, central matches)).
- pairs: `DIR/pairs_with_gt.txt` (`name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16)`), images under
  `DIR/images/scene%04d/<i>.jpg`, and, beyond the format, their depth as
  `DIR/depth/scene%04d/<i>.png` (uint16 millimetres) for RE1 targets.

`DIR/synth_config.json` records the generator settings and per-scene counts.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from fsnet_jax.atomic_io import atomic_path, write_image, write_json, write_npz
from fsnet_jax.data.synthetic import SceneResult, SynthConfig, generate_scene
from fsnet_jax.errors import InputError
from fsnet_jax.runtime.worker_pools import as_completed, spawn_pool

LAYOUTS = ("scannet", "megadepth", "pairs")
MEGADEPTH_DEPTH_ROOT = "phoenix/S6/zl548/MegaDepth_v1"
JPEG_QUALITY = 95


def scene_name(layout: str, index: int) -> str:
    """The folder / scene name of synthetic scene `index` in `layout`."""
    if layout == "scannet":
        return f"scene{index:04d}_00"
    if layout == "megadepth":
        return f"{index:04d}"
    if layout == "pairs":
        return f"scene{index:04d}"
    raise ValueError(f"layout: expected one of {LAYOUTS}, got {layout!r}")


def _write_jpeg(path: Path, rgb: np.ndarray) -> None:
    import cv2

    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise OSError(f"could not encode {path}")
        tmp.write_bytes(buf.tobytes())


def _write_depth_png(path: Path, depth_m: np.ndarray) -> None:
    # `depth_m` is already millimetre-exact (store_depth 'mm'); rint only undoes float32 rounding.
    write_image(path, np.clip(np.rint(depth_m * 1000.0), 0, 65535).astype(np.uint16))


def _write_depth_h5(path: Path, depth_m: np.ndarray) -> None:
    import h5py

    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("depth", data=depth_m.astype(np.float32))


def _write_matrix_txt(path: Path, matrix: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        np.savetxt(tmp, matrix, fmt="%.12g")


def view_paths(layout: str, index: int, view: int) -> tuple[str, str]:
    """(image, depth) paths of one view, relative to the layout's root folder."""
    name = scene_name(layout, index)
    if layout == "scannet":
        return f"{name}/color/{view}.jpg", f"{name}/depth/{view}.png"
    if layout == "megadepth":
        return (f"Undistorted_SfM/{name}/images/{view}.jpg",
                f"{MEGADEPTH_DEPTH_ROOT}/{name}/dense0/depths/{view}.h5")
    return f"images/{name}/{view}.jpg", f"depth/{name}/{view}.png"


def _scene_job(
    out: str, layout: str, index: int, pairs_per_scene: int, config: SynthConfig, seed: int
) -> SceneResult:
    root = Path(out)
    name = scene_name(layout, index)

    def on_view(view, K, T_wc, image, depth):
        image_rel, depth_rel = view_paths(layout, index, view)
        _write_jpeg(root / image_rel, image)
        if layout == "megadepth":
            _write_depth_h5(root / depth_rel, depth)
        else:
            _write_depth_png(root / depth_rel, depth)
        if layout == "scannet":
            _write_matrix_txt(root / name / "pose" / f"{view}.txt", T_wc)

    depth_format = "float32" if layout == "megadepth" else "mm"
    result = generate_scene(index, pairs_per_scene, config, seed, depth_format, on_view)
    if layout == "scannet" and len(result.K):
        K4 = np.eye(4)
        K4[:3, :3] = result.K[0]
        for which in ("color", "depth"):
            _write_matrix_txt(root / name / "intrinsic" / f"intrinsic_{which}.txt", K4)
    return result


def _write_scene_index(root: Path, layout: str, result: SceneResult) -> None:
    name = scene_name(layout, result.index)
    pairs = result.pairs
    if layout == "scannet":
        rows = np.array([[result.index, 0, i, j] for i, j, _ in pairs], dtype=np.int64)
        write_npz(root / "index" / f"{name}.npz", name=rows.reshape(-1, 4),
                  score=np.array([s for *_, s in pairs], dtype=np.float64))
    elif layout == "megadepth":
        n_views = len(result.K)
        image_paths = np.empty(n_views, dtype=object)
        depth_paths = np.empty(n_views, dtype=object)
        for v in range(n_views):
            image_paths[v], depth_paths[v] = view_paths(layout, result.index, v)
        pair_infos = np.empty(len(pairs), dtype=object)
        for k, (i, j, score) in enumerate(pairs):
            # No central matches are computed for synthetic scenes: an empty [0, 4] array.
            pair_infos[k] = ((i, j), score, np.zeros((0, 4)))
        write_npz(
            root / "scene_info" / f"{name}.npz",
            image_paths=image_paths, depth_paths=depth_paths, intrinsics=result.K,
            poses=np.linalg.inv(result.T_wc), pair_infos=pair_infos,
        )


def _pairs_line(layout: str, result: SceneResult, i: int, j: int) -> str:
    T_0to1 = np.linalg.inv(result.T_wc[j]) @ result.T_wc[i]
    numbers = np.concatenate([result.K[i].ravel(), result.K[j].ravel(), T_0to1.ravel()])
    name0 = view_paths(layout, result.index, i)[0].removeprefix("images/")
    name1 = view_paths(layout, result.index, j)[0].removeprefix("images/")
    return " ".join([name0, name1, "0", "0"] + [f"{x:.12g}" for x in numbers])


def write_synthetic(
    out: str | os.PathLike,
    layout: str,
    num_scenes: int,
    pairs_per_scene: int,
    config: SynthConfig | None = None,
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
    overwrite: bool = False,
) -> dict:
    """Generates `num_scenes` synthetic scenes and writes them in `layout` under `out`.

    Scenes run in parallel processes (`workers`); the result does not depend on `workers`.
    `config` defaults to `SynthConfig()`. `out` must be empty or new unless `overwrite` is set
    (files of an earlier, larger run would otherwise be read back as part of this one; with
    `overwrite` they are replaced where this run writes the same names, and left otherwise).

    Returns:
      A summary dict: scenes, views, pairs, scenes_short (scenes that produced fewer pairs than
      asked within the attempt budget), untextured_scenes, overlap (min / mean / max).
    """
    from tqdm import tqdm

    config = SynthConfig() if config is None else config
    if layout not in LAYOUTS:
        raise ValueError(f"layout: expected one of {LAYOUTS}, got {layout!r}")
    if layout == "scannet" and config.focal_jitter:
        raise ValueError("focal_jitter: the scannet layout holds one K per scene; use 0")
    if num_scenes < 1 or pairs_per_scene < 1:
        raise ValueError(
            f"num_scenes and pairs_per_scene: expected >= 1, got {num_scenes}, {pairs_per_scene}"
        )
    config.validate()
    root = Path(out)
    if root.is_dir() and any(root.iterdir()) and not overwrite:
        raise InputError(f"--out {root}: folder is not empty; choose a new one or pass --overwrite")
    root.mkdir(parents=True, exist_ok=True)
    results: dict[int, SceneResult] = {}
    bar = tqdm(total=num_scenes, desc=f"synth {layout}", unit="scene", disable=not progress)
    job_args = [(str(root), layout, i, pairs_per_scene, config, seed) for i in range(num_scenes)]
    if workers <= 1:
        for args in job_args:
            result = _scene_job(*args)
            _write_scene_index(root, layout, result)
            results[result.index] = result
            bar.update()
    else:
        # Spawned workers (`spawn_pool`: no inherited threads or JAX state, none left behind on
        # a signal or error), identical results to a serial run.
        with spawn_pool(workers) as pool:
            futures = [pool.submit(_scene_job, *args) for args in job_args]
            for future in as_completed(futures):
                result = future.result()
                _write_scene_index(root, layout, result)
                results[result.index] = result
                bar.update()
    bar.close()

    ordered = [results[i] for i in range(num_scenes)]
    if layout == "scannet":
        write_npz(root / "intrinsics.npz",
                  **{scene_name(layout, r.index): r.K[0] for r in ordered if len(r.K)})
    elif layout == "pairs":
        lines = [_pairs_line(layout, r, i, j) for r in ordered for i, j, _ in r.pairs]
        with atomic_path(root / "pairs_with_gt.txt") as tmp:
            tmp.write_text("".join(line + "\n" for line in lines))
    scores = np.array([s for r in ordered for *_, s in r.pairs])
    summary = {
        "layout": layout,
        "scenes": num_scenes,
        "views": int(sum(len(r.K) for r in ordered)),
        "pairs": int(len(scores)),
        "scenes_short": [r.index for r in ordered if len(r.pairs) < pairs_per_scene],
        "untextured_scenes": [r.index for r in ordered if r.untextured_walls],
        "overlap": {
            "min": float(scores.min()) if len(scores) else None,
            "mean": float(scores.mean()) if len(scores) else None,
            "max": float(scores.max()) if len(scores) else None,
        },
    }
    write_json(root / "synth_config.json", {
        "seed": seed, "num_scenes": num_scenes, "pairs_per_scene": pairs_per_scene,
        "config": dataclasses.asdict(config), "summary": summary,
    })
    return summary

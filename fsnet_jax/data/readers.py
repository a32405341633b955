"""Readers of the pair sources the field uses, each returning a list of `PairRecord`.

- `read_pairs_file`: SuperGlue / LoFTR test lists, one pair per line,
  `name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16)` (row-major), names relative to an image folder.
- `read_scannet`: ScanNet as LoFTR lays it out (index `.npz` files with `name` rows
  (scene, sub-scene, stem0, stem1) and `score`, one `intrinsics.npz`, camera-to-world pose files).
- `read_megadepth`: MegaDepth scene-info `.npz` files (LoFTR): `image_paths`, `depth_paths`,
  `intrinsics`, world-to-camera `poses`, `pair_infos`.

Malformed list files raise `InputError` naming the file (and line or row). Problems confined to one
pair (an unreadable pose file, a scene missing from the intrinsics) do not: the record carries a
`skip_reason` so that a long job skips and counts it.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path, PurePosixPath

import numpy as np

from fsnet_jax.data.pair import PairRecord, relative_pose
from fsnet_jax.errors import InputError

_PAIRS_FIELDS = 4 + 9 + 9 + 16


def _pair_name(name0: str, name1: str) -> str:
    p0, p1 = PurePosixPath(name0), PurePosixPath(name1)
    if p0.parent == p1.parent:
        prefix = "" if str(p0.parent) == "." else f"{p0.parent}/"
        return f"{prefix}{p0.stem}_{p1.stem}"
    flat = [str(p.with_suffix("")).replace("/", "-") for p in (p0, p1)]
    return f"{flat[0]}__{flat[1]}"


def read_pairs_file(
    path: str | os.PathLike,
    image_dir: str | os.PathLike,
    depth_dir: str | os.PathLike | None = None,
    depth_suffix: str = ".png",
) -> list[PairRecord]:
    """Reads a pairs-with-ground-truth file.

    Args:
      path: the text file; blank lines and lines starting with '#' are ignored.
      image_dir: folder the image names are relative to.
      depth_dir: optional folder holding depth maps under the image names with `depth_suffix`
        (e.g. `images/a/1.jpg` -> `depth/a/1.png`); pairs then carry depth paths.
      depth_suffix: suffix of the depth files ('.png' uint16 mm, '.h5', '.npy').

    Returns:
      One record per line, in file order; duplicate names get a `~<line>` suffix.

    Raises:
      InputError naming the file and line for a line without exactly 38 fields, numbers that do
      not parse, or rotations outside 0..3.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: pairs file not found")
    image_dir = Path(image_dir)
    records: list[PairRecord] = []
    seen: set[str] = set()
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != _PAIRS_FIELDS:
            raise InputError(
                f"{path}:{line_no}: expected {_PAIRS_FIELDS} fields "
                f"(name0 name1 rot0 rot1 K0(9) K1(9) T_0to1(16)), got {len(fields)}"
            )
        name0, name1 = fields[0], fields[1]
        try:
            rot0, rot1 = int(fields[2]), int(fields[3])
            numbers = np.array([float(x) for x in fields[4:]], dtype=np.float64)
        except ValueError as err:
            raise InputError(f"{path}:{line_no}: not a number ({err})") from err
        if not (0 <= rot0 <= 3 and 0 <= rot1 <= 3):
            raise InputError(f"{path}:{line_no}: rot0/rot1 must be quarter turns 0..3, got "
                             f"{rot0} {rot1}")
        name = _pair_name(name0, name1)
        if name in seen:
            name = f"{name}~{line_no}"
        seen.add(name)
        depth0 = depth1 = None
        if depth_dir is not None:
            depth0 = str(Path(depth_dir) / PurePosixPath(name0).with_suffix(depth_suffix))
            depth1 = str(Path(depth_dir) / PurePosixPath(name1).with_suffix(depth_suffix))
        records.append(PairRecord(
            name=name,
            image0_path=str(image_dir / name0),
            image1_path=str(image_dir / name1),
            K0=numbers[:9].reshape(3, 3),
            K1=numbers[9:18].reshape(3, 3),
            T_0to1=numbers[18:].reshape(4, 4),
            depth0_path=depth0,
            depth1_path=depth1,
            rot0=rot0,
            rot1=rot1,
        ))
    return records


def _npz_files(path: Path, what: str) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob("*.npz"))
        if not files:
            raise InputError(f"{path}: no {what} .npz files in this folder")
        return files
    if not path.is_file():
        raise InputError(f"{path}: {what} file or folder not found")
    return [path]


def _load_npz(path: Path, what: str, allow_pickle: bool = False) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=allow_pickle) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise InputError(f"{path}: not a readable {what} .npz ({err})") from err


def _in_range(score: float | None, overlap_range: tuple[float, float] | None) -> bool:
    if overlap_range is None:
        return True
    return score is not None and overlap_range[0] <= score <= overlap_range[1]


def _subsample(indices: list[int], limit: int | None) -> list[int]:
    if limit is None or len(indices) <= limit:
        return indices
    # Evenly spaced, deterministic: the same subset on every run.
    picks = np.linspace(0, len(indices) - 1, limit).round().astype(int)
    return [indices[k] for k in picks]


def read_scannet(
    root: str | os.PathLike,
    index: str | os.PathLike | None = None,
    intrinsics_path: str | os.PathLike | None = None,
    overlap_range: tuple[float, float] | None = None,
    max_pairs_per_scene: int | None = None,
) -> list[PairRecord]:
    """Reads ScanNet pairs in LoFTR's layout.

    Args:
      root: folder holding `scene%04d_%02d/{color,depth,pose}`.
      index: one index `.npz` or a folder of them (default `root/index`); each holds `name`
        [N, 4] integers (scene id, sub-scene id, stem0, stem1) and optionally `score` [N].
      intrinsics_path: `.npz` with one 3x3 (or 9-vector) per scene name (default
        `root/intrinsics.npz`).
      overlap_range: keep only pairs whose index score lies in [min, max].
      max_pairs_per_scene: keep at most this many pairs per index file (evenly spaced).

    Returns:
      Records named `scene%04d_%02d/<stem0>_<stem1>`; T_0to1 = inv(pose1) @ pose0. A pose file
      that cannot be read, or a scene missing from the intrinsics, gives a record with
      `skip_reason` set.
    """
    root = Path(root)
    index_path = Path(index) if index is not None else root / "index"
    intrinsics_path = Path(intrinsics_path) if intrinsics_path is not None else (
        root / "intrinsics.npz")
    if not intrinsics_path.is_file():
        raise InputError(f"{intrinsics_path}: ScanNet intrinsics .npz not found")
    intrinsics = _load_npz(intrinsics_path, "ScanNet intrinsics")
    pose_cache: dict[Path, tuple[np.ndarray, str | None]] = {}

    def pose(path: Path) -> tuple[np.ndarray, str | None]:
        if path not in pose_cache:
            try:
                T = np.loadtxt(path, dtype=np.float64)
                if T.shape != (4, 4):
                    raise ValueError(f"expected a 4x4 matrix, got shape {T.shape}")
                pose_cache[path] = (T, None)
            except (OSError, ValueError) as err:
                pose_cache[path] = (np.full((4, 4), np.nan), f"pose file {path}: {err}")
        return pose_cache[path]

    records = []
    for npz in _npz_files(index_path, "ScanNet index"):
        data = _load_npz(npz, "ScanNet index")
        if "name" not in data:
            raise InputError(f"{npz}: ScanNet index has no 'name' array (rows of 4 integers)")
        names = np.asarray(data["name"])
        if names.ndim != 2 or names.shape[1] != 4 or not np.issubdtype(names.dtype, np.integer):
            raise InputError(f"{npz}: 'name' must be [N, 4] integers (scene, sub-scene, stem0, "
                             f"stem1), got {names.dtype} with shape {names.shape}")
        scores = data.get("score")
        if scores is not None and len(scores) != len(names):
            raise InputError(f"{npz}: 'score' has {len(scores)} entries but 'name' has "
                             f"{len(names)} rows")
        keep = [k for k in range(len(names))
                if _in_range(None if scores is None else float(scores[k]), overlap_range)]
        for k in _subsample(keep, max_pairs_per_scene):
            scene_id, sub_id, stem0, stem1 = (int(x) for x in names[k])
            scene = f"scene{scene_id:04d}_{sub_id:02d}"
            reason = None
            if scene in intrinsics:
                K = np.asarray(intrinsics[scene], dtype=np.float64)
                if K.size != 9:
                    raise InputError(f"{intrinsics_path}: entry {scene!r} must hold 9 numbers, "
                                     f"got shape {K.shape}")
                K = K.reshape(3, 3)
            else:
                K = np.full((3, 3), np.nan)
                reason = f"scene {scene} has no entry in {intrinsics_path}"
            pose0, err0 = pose(root / scene / "pose" / f"{stem0}.txt")
            pose1, err1 = pose(root / scene / "pose" / f"{stem1}.txt")
            reason = reason or err0 or err1
            records.append(PairRecord(
                name=f"{scene}/{stem0}_{stem1}",
                image0_path=str(root / scene / "color" / f"{stem0}.jpg"),
                image1_path=str(root / scene / "color" / f"{stem1}.jpg"),
                K0=K,
                K1=K,
                T_0to1=relative_pose(pose0, pose1, "cam_to_world"),
                depth0_path=str(root / scene / "depth" / f"{stem0}.png"),
                depth1_path=str(root / scene / "depth" / f"{stem1}.png"),
                overlap=None if scores is None else float(scores[k]),
                skip_reason=reason,
            ))
    return records


def _pair_indices(info, npz: Path, k: int) -> tuple[int, int, float | None]:
    """(i, j, score) from one `pair_infos` entry: ((i, j), score, ...) or a row (i, j[, score])."""
    try:
        if isinstance(info, np.ndarray) and info.dtype != object:
            values = info.ravel()
            return int(values[0]), int(values[1]), (float(values[2]) if len(values) > 2 else None)
        ij = np.asarray(info[0]).ravel()
        score = float(info[1]) if len(info) > 1 and info[1] is not None else None
        return int(ij[0]), int(ij[1]), score
    except (TypeError, ValueError, IndexError) as err:
        raise InputError(f"{npz}: pair_infos[{k}] is not ((i, j), overlap, ...) ({err})") from err


def read_megadepth(
    root: str | os.PathLike,
    scene_info: str | os.PathLike,
    overlap_range: tuple[float, float] | None = None,
    max_pairs_per_scene: int | None = None,
) -> list[PairRecord]:
    """Reads MegaDepth pairs from LoFTR scene-info files.

    Args:
      root: folder the `image_paths` / `depth_paths` of the scene infos are relative to.
      scene_info: one scene-info `.npz` or a folder of them. Each holds `image_paths` [V],
        `depth_paths` [V] (optional: without it pairs carry no depth), `intrinsics` [V] of 3x3,
        `poses` [V] of 4x4 world-to-camera, and `pair_infos` [P] of ((i, j), overlap, central
        matches). The format stores object arrays, which NumPy can only read by unpickling:
        read scene-info files only from sources you trust.
      overlap_range: keep only pairs whose overlap score lies in [min, max].
      max_pairs_per_scene: keep at most this many pairs per scene (evenly spaced).

    Returns:
      Records named `<scene-info stem>/<i>_<j>`; T_0to1 = pose_j @ inv(pose_i). A pair whose image,
      intrinsics or pose entry is missing (None, as in LoFTR's files for unused images) or of the
      wrong size gives a record with `skip_reason` set.
    """
    root = Path(root)
    records = []
    for npz in _npz_files(Path(scene_info), "MegaDepth scene-info"):
        data = _load_npz(npz, "MegaDepth scene-info", allow_pickle=True)
        missing = [k for k in ("image_paths", "intrinsics", "poses", "pair_infos") if k not in data]
        if missing:
            raise InputError(f"{npz}: MegaDepth scene info lacks {missing}")
        image_paths = data["image_paths"]
        depth_paths = data.get("depth_paths")
        intrinsics, poses, pair_infos = data["intrinsics"], data["poses"], data["pair_infos"]
        n_views = len(image_paths)
        for name, arr in (("intrinsics", intrinsics), ("poses", poses), ("depth_paths",
                                                                         depth_paths)):
            if arr is not None and len(arr) != n_views:
                raise InputError(f"{npz}: '{name}' has {len(arr)} entries but 'image_paths' has "
                                 f"{n_views}")
        parsed = [_pair_indices(info, npz, k) for k, info in enumerate(pair_infos)]
        keep = [k for k, (_, _, score) in enumerate(parsed) if _in_range(score, overlap_range)]
        for k in _subsample(keep, max_pairs_per_scene):
            i, j, score = parsed[k]
            if not (0 <= i < n_views and 0 <= j < n_views):
                raise InputError(f"{npz}: pair_infos[{k}] indexes views ({i}, {j}) outside "
                                 f"0..{n_views - 1}")
            reason = None
            mats = {}
            for key, idx, shape in (("K0", i, (3, 3)), ("K1", j, (3, 3)), ("P0", i, (4, 4)),
                                    ("P1", j, (4, 4))):
                source = intrinsics if key.startswith("K") else poses
                value = source[idx]
                try:
                    mats[key] = np.asarray(value, dtype=np.float64).reshape(shape)
                except (TypeError, ValueError):
                    mats[key] = np.full(shape, np.nan)
                    what = "intrinsics" if key.startswith("K") else "poses"
                    reason = reason or f"{npz}: {what}[{idx}] is not a {shape[0]}x{shape[1]} matrix"
            img0, img1 = image_paths[i], image_paths[j]
            if img0 is None or img1 is None:
                reason = reason or f"{npz}: image_paths[{i if img0 is None else j}] is None"
            d0, d1 = (None if depth_paths is None or depth_paths[v] is None
                      else str(root / str(depth_paths[v])) for v in (i, j))
            records.append(PairRecord(
                name=f"{npz.stem}/{i}_{j}",
                image0_path=str(root / str(img0)),
                image1_path=str(root / str(img1)),
                K0=mats["K0"],
                K1=mats["K1"],
                T_0to1=relative_pose(mats["P0"], mats["P1"], "world_to_cam"),
                depth0_path=d0,
                depth1_path=d1,
                overlap=score,
                skip_reason=reason,
            ))
    return records

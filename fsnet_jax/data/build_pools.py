"""From pair records (any reader) to hypothesis pools on disk, in parallel and resumable.

For each pair: correspondences (SIFT, or external matches from `<matches_dir>/<pair name>.npz`),
then one pool per kind with `fsnet_jax.hypotheses.generate_pool` (ground-truth pose errors from the
record's K and T_0to1 and, when the record has depth, RE1 over the dense ground truth), saved with
`save_pool` as `<out>/<kind>/<pair name>.npz`. Each kind folder gets a `pools.json` index, and
`<out>/build_summary.json` and `<out>/skipped.json` say what happened.

Training pools can give a pair with too few correspondences (`BuildConfig.depth_matches_below`)
matches drawn from its depth maps instead (`depth_matches`: ground-truth matches with pixel noise
and uniform outliers), so that the hard pairs (low overlap, weak texture) are not left out of
training for an empty pool. The pool is then built from them exactly as from SIFT matches; its
`matches_source` says which matches it holds ("sift", "external" or "depth").

A pair whose pool files all exist is already done and is skipped without being read (pool files are
written atomically, so an existing file is a complete one). A pair that cannot be used (corrupt or
missing image, missing or unreadable depth, non-finite pose or intrinsics, missing matches file) is
skipped with its reason logged and counted; it never ends the job.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import dataclasses
import logging
import os
import time
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.correspondences import (
    SiftConfig,
    check_matches_in_images,
    load_matches,
    sift_correspondences_rgb,
)
from fsnet_jax.data.pair import PairRecord, load_depth
from fsnet_jax.errors import InputError
from fsnet_jax.geometry.dense_correspondences import dense_correspondences
from fsnet_jax.hypotheses import FORMAT_VERSION, pool_index_entry, read_pool_arrays
from fsnet_jax.metrics import LOW_CORRESPONDENCE_MAX
from fsnet_jax.preprocessing import read_image
from fsnet_jax.runtime.worker_pools import PARENT_POLL_S, check_signals, spawn_pool

log = logging.getLogger(__name__)

# The paper reports pairs with at most 100 correspondences apart from the others.
CORRESPONDENCE_SPLIT = LOW_CORRESPONDENCE_MAX
HISTOGRAM_EDGES = (0, 10, 25, 50, 100, 200, 500, 1000, 2000)
SUMMARY_NAME = "build_summary.json"
SKIPPED_NAME = "skipped.json"


@dataclasses.dataclass(frozen=True)
class BuildConfig:
    """Pool-building settings.

    Attributes:
      kinds: pool kinds to build per pair, from ('fundamental', 'essential').
      num: hypotheses per pool.
      seed: base seed; each pair's sampling seed is derived from it and the pair name, so a pool
        does not depend on worker count or order.
      add_ground_truth: put the ground-truth model in the pool (training pools, as in the paper).
      matches_dir: folder of external matches `<pair name>.npz` (keypoints0, keypoints1, scores);
        None = SIFT.
      sift: SIFT matching settings (when `matches_dir` is None).
      dense_step, rel_depth_tol: dense ground truth for RE1 (pixels between grid points, relative
        depth tolerance).
      inlier_fraction, inlier_threshold_px: share of each pool drawn from minimal samples of the
        ground-truth inliers, and their Sampson threshold in pixels (training pools;
        `hypotheses.generation`); 0 = uniform samples only.
      strict_keypoints: skip a pair whose external matches lie outside its images (default: a
        warning with the count, and the pool is built).
      depth_matches_below: pairs with depth and fewer correspondences than this build their pool
        from `depth_matches` instead, when those are more (training pools; 0 = off).
      depth_matches_num, depth_matches_noise_px, depth_matches_outlier_share: those matches:
        how many, the standard deviation of their Gaussian pixel noise (both images) and the
        share of them that are outliers (see `depth_matches`).
    """

    kinds: tuple[str, ...] = ("fundamental",)
    num: int = 500
    seed: int = 0
    add_ground_truth: bool = False
    matches_dir: str | None = None
    sift: SiftConfig = SiftConfig()
    dense_step: int = 8
    rel_depth_tol: float = 0.2
    inlier_fraction: float = 0.0
    inlier_threshold_px: float = 2.0
    strict_keypoints: bool = False
    depth_matches_below: int = 0
    depth_matches_num: int = 30
    depth_matches_noise_px: float = 1.0
    depth_matches_outlier_share: float = 0.3

    def __post_init__(self) -> None:
        if self.depth_matches_below < 0 or self.depth_matches_num < 0:
            raise InputError(f"depth_matches_below, depth_matches_num: expected counts >= 0, "
                             f"got {self.depth_matches_below}, {self.depth_matches_num}")
        if not 0.0 <= self.depth_matches_outlier_share < 1.0:
            raise InputError(f"depth_matches_outlier_share: expected a share in [0, 1), got "
                             f"{self.depth_matches_outlier_share}")
        if not self.depth_matches_noise_px >= 0.0:
            raise InputError(f"depth_matches_noise_px: expected >= 0 pixels, got "
                             f"{self.depth_matches_noise_px}")


def pair_seed(seed: int, name: str) -> int:
    """The sampling seed of pair `name` under base seed `seed` (stable across runs and machines)."""
    state = np.random.SeedSequence([int(seed), zlib.crc32(name.encode())]).generate_state(1)
    return int(state[0])


def pool_path(out: str | os.PathLike, kind: str, name: str) -> Path:
    """Where the `kind` pool of pair `name` is stored under `out`."""
    return Path(out) / kind / f"{name}.npz"


class SkipPair(Exception):
    """A pair that cannot be used; `category` is what the summary counts."""

    def __init__(self, category: str, detail: str):
        super().__init__(detail)
        self.category = category
        self.detail = detail


def _read_image(path: str, which: str) -> np.ndarray:
    if not Path(path).is_file():
        raise SkipPair("missing image", f"{which}: {path} not found")
    try:
        return read_image(path)
    except InputError as err:
        raise SkipPair("corrupt image", str(err)) from err


def _read_depth(path: str, which: str, image_shape: tuple[int, ...]) -> np.ndarray:
    if not Path(path).is_file():
        raise SkipPair("missing depth", f"{which}: {path} not found")
    try:
        depth = load_depth(path)
    except InputError as err:
        raise SkipPair("corrupt depth", str(err)) from err
    if depth.shape != tuple(image_shape[:2]):
        raise SkipPair("depth size mismatch", f"{which}: {path} is {depth.shape}, its image is "
                                              f"{tuple(image_shape[:2])}")
    return depth


def _correspondences(record: PairRecord, image0, image1, config: BuildConfig):
    if config.matches_dir is not None:
        path = Path(config.matches_dir) / f"{record.name}.npz"
        if not path.is_file():
            raise SkipPair("missing matches", f"{path} not found")
        try:
            kpts0, kpts1, scores = load_matches(path)
            check_matches_in_images(kpts0, kpts1, image0.shape, image1.shape, str(path),
                                    strict=config.strict_keypoints)
        except InputError as err:
            raise SkipPair("corrupt matches", str(err)) from err
        return kpts0, kpts1, scores
    return sift_correspondences_rgb(image0, image1, config.sift)


def depth_matches(depth0: np.ndarray, K0: np.ndarray, K1: np.ndarray, T_0to1: np.ndarray,
                  depth1: np.ndarray | None, image_shape0: tuple[int, int],
                  image_shape1: tuple[int, int], seed: int, num: int = 30,
                  noise_px: float = 1.0, outlier_share: float = 0.3, step: int = 8,
                  rel_depth_tol: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Matches that look like a matcher's, drawn from a pair's dense ground truth.

    Inliers are distinct points of `dense_correspondences` (view-0 grid pixels with depth, and
    where they land in view 1), each moved by Gaussian pixel noise in both images; outliers pair
    a point uniform in image 0 with one uniform in image 1. All points are clipped to their image
    (pixel centres 0 .. W-1, 0 .. H-1), and inliers and outliers are shuffled together. A pair
    with fewer dense points than the inliers wanted gets them all and outliers in proportion, so
    that `outlier_share` holds; one without any gets no matches.

    Args:
      depth0, K0, K1, T_0to1, depth1, step, rel_depth_tol: as `dense_correspondences`.
      image_shape0, image_shape1: (H, W) of the images, pixels.
      seed: the pair's seed (`pair_seed`); the draws use `default_rng([seed, 2])`, a stream of
        their own next to the pool's samples (`generate_pool` uses `seed` and `[seed, 1]`).
      num: matches wanted; noise_px: noise standard deviation, pixels; outlier_share: in [0, 1).

    Returns:
      (kpts0 [M, 2], kpts1 [M, 2]) float64 pixels (x, y), M <= num.
    """
    dense0, dense1 = dense_correspondences(depth0, K0, K1, T_0to1, depth1=depth1, step=step,
                                           rel_depth_tol=rel_depth_tol,
                                           image_shape1=tuple(image_shape1[:2]))
    rng = np.random.default_rng([int(seed), 2])
    num_in = min(int(num) - int(round(int(num) * float(outlier_share))), len(dense0))
    num_out = int(round(num_in * float(outlier_share) / (1.0 - float(outlier_share))))
    pick = rng.choice(len(dense0), size=num_in, replace=False)
    noise = rng.normal(0.0, float(noise_px), (2, num_in, 2))
    points = []
    for view, (dense, shape) in enumerate(((dense0, image_shape0), (dense1, image_shape1))):
        extent = np.array([shape[1] - 1, shape[0] - 1], dtype=np.float64)
        outliers = rng.uniform(0.0, 1.0, (num_out, 2)) * extent
        points.append(np.clip(np.concatenate([dense[pick] + noise[view], outliers]), 0, extent))
    order = rng.permutation(num_in + num_out)
    return points[0][order], points[1][order]


def build_pair(record: PairRecord, out: str, config: BuildConfig) -> dict[str, Any]:
    """Builds and saves the pools of one pair.

    Returns:
      {'name', 'status': 'done' | 'skipped', 'category', 'detail', 'num_correspondences',
      'entries': {kind: pools.json record}, 'seconds'}. Never raises for a bad pair.
    """
    from fsnet_jax.hypotheses import generate_pool, pool_index_entry, save_pool

    start = time.perf_counter()
    try:
        problem = record.problem()
        if problem is not None:
            category = "pose not finite" if "pose" in problem else (
                "intrinsics not finite" if "intrinsics" in problem else "unusable record")
            raise SkipPair(category, problem)
        image0 = _read_image(record.image0_path, "image0")
        image1 = _read_image(record.image1_path, "image1")
        depth0 = depth1 = None
        if record.depth0_path is not None:
            depth0 = _read_depth(record.depth0_path, "depth0", image0.shape)
        if record.depth1_path is not None:
            depth1 = _read_depth(record.depth1_path, "depth1", image1.shape)
        kpts0, kpts1, scores = _correspondences(record, image0, image1, config)
        source = "sift" if config.matches_dir is None else "external"
        seed = pair_seed(config.seed, record.name)
        if depth0 is not None and len(kpts0) < config.depth_matches_below:
            d0, d1 = depth_matches(
                depth0, record.K0, record.K1, record.T_0to1, depth1, image0.shape[:2],
                image1.shape[:2], seed, num=config.depth_matches_num,
                noise_px=config.depth_matches_noise_px,
                outlier_share=config.depth_matches_outlier_share, step=config.dense_step,
                rel_depth_tol=config.rel_depth_tol)
            # Never fewer matches than the matcher found (a pair without co-visible depth).
            if len(d0) > len(kpts0):
                kpts0, kpts1, scores, source = d0, d1, None, "depth"
        entries = {}
        for kind in config.kinds:
            pool = generate_pool(
                kpts0, kpts1, kind=kind, num=config.num, seed=seed, K0=record.K0, K1=record.K1,
                T_0to1=record.T_0to1, depth0=depth0, depth1=depth1,
                add_ground_truth=config.add_ground_truth, scores=scores,
                dense_step=config.dense_step, rel_depth_tol=config.rel_depth_tol,
                inlier_fraction=config.inlier_fraction,
                inlier_threshold_px=config.inlier_threshold_px,
            )
            pool["image0"], pool["image1"] = record.image0_path, record.image1_path
            if record.depth0_path is not None and record.depth1_path is not None:
                pool["depth0"], pool["depth1"] = record.depth0_path, record.depth1_path
            pool["image_shape0"] = np.array(image0.shape[:2], dtype=np.int64)
            pool["image_shape1"] = np.array(image1.shape[:2], dtype=np.int64)
            pool["matches_source"] = source
            path = pool_path(out, kind, record.name)
            save_pool(path, pool)
            entries[kind] = pool_index_entry(pool, f"{record.name}.npz")
        return {"name": record.name, "status": "done", "num_correspondences": int(len(kpts0)),
                "entries": entries, "seconds": time.perf_counter() - start}
    except SkipPair as skip:
        return {"name": record.name, "status": "skipped", "category": skip.category,
                "detail": skip.detail, "seconds": time.perf_counter() - start}
    except Exception as err:  # noqa: BLE001 - one bad pair must not end a long job
        return {"name": record.name, "status": "skipped",
                "category": f"error: {type(err).__name__}",
                "detail": f"{type(err).__name__}: {err}", "seconds": time.perf_counter() - start}


def _existing_entries(out: str, kinds: Sequence[str], name: str) -> dict[str, Any] | None:
    """pools.json records of an already-built pair, or None when a kind's pool is missing,
    cannot be read or was written by an older pool format (it is then rebuilt, so a resumed
    build's folder holds pools of one generator)."""
    entries = {}
    for kind in kinds:
        path = pool_path(out, kind, name)
        if not path.is_file():
            return None
        try:
            pool = read_pool_arrays(path, ("image0", "image1", "kind", "fundamentals",
                                           "keypoints0", "empty_reason", "format_version",
                                           "depth0", "depth1", "matches_source"))
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            return None
        if pool["kind"] is None or pool["fundamentals"] is None or pool["keypoints0"] is None:
            return None
        if (pool["format_version"] or 1) < FORMAT_VERSION:
            return None
        entries[kind] = pool_index_entry(dict(pool, empty_reason=pool["empty_reason"] or ""),
                                         f"{name}.npz")
    return entries


def correspondence_histogram(counts: Sequence[int]) -> dict[str, Any]:
    """Pairs per correspondence-count bin, and the paper's split at 100 (<= 100 vs > 100)."""
    counts = np.asarray(list(counts), dtype=np.int64)
    edges = list(HISTOGRAM_EDGES)
    bins = {}
    for lo, hi in zip(edges, edges[1:] + [None], strict=True):
        sel = counts >= lo if hi is None else (counts >= lo) & (counts < hi)
        bins[f"{lo}-{'inf' if hi is None else hi - 1}"] = int(np.count_nonzero(sel))
    return {
        f"0-{CORRESPONDENCE_SPLIT}": int(np.count_nonzero(counts <= CORRESPONDENCE_SPLIT)),
        f"{CORRESPONDENCE_SPLIT}-inf": int(np.count_nonzero(counts > CORRESPONDENCE_SPLIT)),
        "bins": bins,
        "median": float(np.median(counts)) if len(counts) else None,
    }


def build_pools(
    records: Sequence[PairRecord],
    out: str | os.PathLike,
    config: BuildConfig = BuildConfig(),
    workers: int = 1,
    progress: bool = True,
    max_pairs_per_worker: int | None = 200,
) -> dict[str, Any]:
    """Builds the pools of every record under `out` (see the module docstring for the layout).

    Args:
      records: pairs from any reader; names must be unique.
      out: output folder.
      config: what to build.
      workers: parallel processes (1 = in this process).
      progress: show a tqdm bar with pairs/s.
      max_pairs_per_worker: replace a worker process after this many pairs (Python >= 3.11;
        None = never). JAX keeps one compiled program per input shape, and pairs bring new
        shapes, so a long-lived worker's memory creeps up; recycling keeps it bounded.

    Returns:
      The summary written to `out/build_summary.json`: total, done, already_done, skipped,
      skip_reasons {category: count}, correspondences (histogram of the pairs with pools, of
      the matches their pools were built from), depth_matched (pairs with pools from depth
      matches), seconds, pairs_per_second (pairs built in this run).
    """
    from tqdm import tqdm

    from fsnet_jax.atomic_io import write_json
    from fsnet_jax.hypotheses import KINDS, write_pool_index

    bad = [k for k in config.kinds if k not in KINDS]
    if bad or not config.kinds:
        raise InputError(f"kinds: expected a non-empty subset of {KINDS}, got {config.kinds}")
    names = [r.name for r in records]
    dupes = [n for n, c in collections.Counter(names).items() if c > 1]
    if dupes:
        raise InputError(f"records: pair names must be unique, repeated: {dupes[:5]}")
    if config.matches_dir is not None and not Path(config.matches_dir).is_dir():
        raise InputError(f"--matches {config.matches_dir}: not a folder")
    out = str(out)
    Path(out).mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()

    entries: dict[str, dict[str, Any]] = {}
    counts: dict[str, int] = {}
    todo: list[PairRecord] = []
    for record in records:
        existing = _existing_entries(out, config.kinds, record.name)
        if existing is None:
            todo.append(record)
        else:
            entries[record.name] = existing
            counts[record.name] = next(iter(existing.values()))["num_correspondences"]
    already_done = len(entries)
    skipped: dict[str, dict[str, str]] = {}
    reasons: collections.Counter[str] = collections.Counter()
    built = 0

    def collect(result: dict[str, Any]) -> None:
        nonlocal built
        if result["status"] == "done":
            built += 1
            entries[result["name"]] = result["entries"]
            counts[result["name"]] = result["num_correspondences"]
        else:
            reasons[result["category"]] += 1
            skipped[result["name"]] = {"reason": result["category"], "detail": result["detail"]}
            log.warning("skipped pair %s: %s", result["name"], result["detail"])

    bar = tqdm(total=len(todo), desc="build-pools", unit="pair", disable=not progress,
               initial=0, smoothing=0.1)
    if workers <= 1 or len(todo) <= 1:
        for record in todo:
            collect(build_pair(record, out, config))
            bar.update()
            bar.set_postfix(skipped=len(skipped), refresh=False)
    else:
        # Spawned workers (JAX does not survive fork); a bounded number of pairs in flight keeps
        # the parent's memory independent of the number of pairs.
        # `spawn_pool` kills them on a signal or error, and they exit if this process dies.
        pending: set[cf.Future] = set()
        queue = iter(todo)
        with spawn_pool(workers, max_tasks_per_child=max_pairs_per_worker) as pool:
            while True:
                while len(pending) < 4 * workers:
                    record = next(queue, None)
                    if record is None:
                        break
                    pending.add(pool.submit(build_pair, record, out, config))
                if not pending:
                    break
                # With a timeout, so that a signal stops the job (see worker_pools.as_completed).
                finished, pending = cf.wait(pending, timeout=PARENT_POLL_S,
                                            return_when=cf.FIRST_COMPLETED)
                check_signals()
                for future in finished:
                    collect(future.result())
                    bar.update()
                bar.set_postfix(skipped=len(skipped), refresh=False)
    bar.close()

    order = [r.name for r in records if r.name in entries]
    for kind in config.kinds:
        write_pool_index(Path(out) / kind, [entries[n][kind] for n in order])
    seconds = time.perf_counter() - start
    summary = {
        "total": len(records),
        "done": built,
        "already_done": already_done,
        "skipped": len(skipped),
        "skip_reasons": dict(sorted(reasons.items())),
        "correspondences": correspondence_histogram([counts[n] for n in order]),
        # Pairs whose pools hold depth-derived matches (`depth_matches_below`).
        "depth_matched": sum(entries[n][config.kinds[0]].get("matches_source") == "depth"
                             for n in order),
        "kinds": list(config.kinds),
        "seconds": round(seconds, 3),
        "pairs_per_second": round(built / seconds, 4) if seconds > 0 else None,
    }
    write_json(Path(out) / SUMMARY_NAME, summary)
    write_json(Path(out) / SKIPPED_NAME, skipped)
    return summary

"""Hypothesis pools: generation from random minimal samples and the on-disk format.

One pool per image pair, shared by every scoring method. Hypotheses come from uniformly random
minimal samples of the pair's finite correspondences (7-point F, or 5-point E in normalised
coordinates); every real root is one hypothesis; samples are drawn until the pool holds `num`
(the excess of the last sample is dropped). Seeded with `numpy.random.default_rng(seed)`.

On-disk format (format_version 1): one uncompressed `.npz` per pair, written atomically, readable
with `numpy.load(path, allow_pickle=False)`. H = number of hypotheses, M = correspondences,
s = sample size (7 for F, 5 for E).

| key              | shape    | dtype   | meaning
| ---------------- | -------- | ------- | ----------------------------------------------------------
| format_version   | []       | int64   | 1
| kind             | []       | str     | "fundamental" or "essential": how hypotheses were made
| keypoints0       | [M, 2]   | float64 | correspondences in image 0, pixels (x, y); may hold NaN
| keypoints1       | [M, 2]   | float64 | correspondences in image 1, pixels
| fundamentals     | [H, 3, 3]| float64 | F for pixels, x1^T F x0 = 0, unit Frobenius norm (always)
| sample_indices   | [H, s]   | int32   | rows of keypoints* in each hypothesis' sample; -1 = added
|                  |          |         | ground-truth model
| num_requested    | []       | int64   | the requested pool size
| seed             | []       | int64   | the sampling seed
| gt_index         | []       | int64   | row of the added ground-truth model, -1 if none
| empty_reason     | []       | str     | "" or why H = 0: "too_few_correspondences", "degenerate"
| essentials       | [H, 3, 3]| float64 | E = K1^T F K0 for normalised coordinates, unit norm (K)
| K0, K1           | [3, 3]   | float64 | intrinsics, pixels (when known)
| T_0to1           | [4, 4]   | float64 | ground-truth pose, x1 = R x0 + t (when known)
| err_R, err_t     | [H]      | float64 | pose errors of each hypothesis, degrees (K and T known)
| re1              | [H]      | float64 | mean Sampson distance over dense ground truth, pixels
|                  |          |         | (depth0, K and T known; +inf without dense points)
| scores           | [M]      | float64 | matcher confidences (when given)
| image0, image1   | []       | str     | image paths as given (when known)
| image_shape0/1   | [2]      | int64   | (height, width) of the images, pixels (when known)

A folder of pools has an index `pools.json` (`POOL_INDEX_NAME`):
`{"format_version": 1, "pairs": [{"file": "<name>.npz", "image0": ..., "image1": ..., "kind": ...,
"num_hypotheses": H, "num_correspondences": M, "empty_reason": ""}, ...]}`, file names relative to
the folder.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.atomic_io import write_json, write_npz
from fsnet_jax.errors import InputError
from fsnet_jax.geometry.dense_correspondences import dense_correspondences, mean_dense_residual
from fsnet_jax.geometry.minimal_solvers import five_point, seven_point
from fsnet_jax.geometry.residuals import sampson
from fsnet_jax.geometry.two_view import (
    essential_from_fundamental,
    essential_from_pose,
    fundamental_from_essential,
    normalize_points,
    pose_errors_of_fundamentals,
)

FORMAT_VERSION = 1
POOL_INDEX_NAME = "pools.json"
KINDS = ("fundamental", "essential")
SAMPLE_SIZE = {"fundamental": 7, "essential": 5}
REQUIRED_KEYS = ("kind", "keypoints0", "keypoints1", "fundamentals", "sample_indices")
_STRING_KEYS = ("kind", "empty_reason", "image0", "image1")
_INT_KEYS = ("format_version", "num_requested", "seed", "gt_index")
# Draws per requested hypothesis before a pair whose samples keep failing is given up as degenerate.
_MAX_DRAWS_PER_HYPOTHESIS = 20


def _unit(M: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(M.reshape(len(M), 9), axis=1)
    return M / np.where(n > 0, n, 1.0)[:, None, None]


def _as_matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray | None:
    if value is None:
        return None
    value = np.asarray(value, dtype=np.float64)
    if value.shape != shape or not np.all(np.isfinite(value)):
        raise InputError(
            f"{name}: expected a finite {shape[0]}x{shape[1]} matrix, got {value.shape}"
        )
    return value


def generate_pool(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    kind: str = "fundamental",
    num: int = 500,
    seed: int = 0,
    K0: np.ndarray | None = None,
    K1: np.ndarray | None = None,
    T_0to1: np.ndarray | None = None,
    depth0: np.ndarray | None = None,
    depth1: np.ndarray | None = None,
    add_ground_truth: bool = False,
    scores: np.ndarray | None = None,
    dense_step: int = 8,
    rel_depth_tol: float = 0.2,
) -> dict[str, Any]:
    """The hypothesis pool of one pair (see the module docstring for the keys).

    Args:
      kpts0, kpts1: [M, 2] correspondences, pixels. Rows with NaN/inf are never sampled.
      kind: "fundamental" (7-point on pixels) or "essential" (5-point on normalised coordinates,
        needs K0 and K1).
      num: pool size H (fewer only when the pair is degenerate).
      seed: sampling seed.
      K0, K1: [3, 3] intrinsics, pixels (optional for F pools).
      T_0to1: [4, 4] ground-truth pose; with K0, K1 gives err_R, err_t.
      depth0, depth1: [H, W] depth maps (units of T's translation, 0 = none); depth0 with K and T
        gives re1 over `dense_correspondences` (depth1 adds the consistency check).
      add_ground_truth: replace the last hypothesis with the ground-truth model (needs K and T).
      scores: optional [M] matcher confidences, stored as they are.
      dense_step, rel_depth_tol: grid step (pixels) and depth tolerance for the dense ground truth.

    Returns:
      dict of NumPy arrays / Python scalars. Fewer finite correspondences than a sample gives an
      empty pool (H = 0) with `empty_reason` set, never an exception.
    """
    if kind not in KINDS:
        raise InputError(f"kind: expected one of {KINDS}, got {kind!r}")
    if int(num) < 0:
        raise InputError(f"num: expected a non-negative pool size, got {num}")
    kpts0 = np.asarray(kpts0, dtype=np.float64)
    kpts1 = np.asarray(kpts1, dtype=np.float64)
    if kpts0.ndim != 2 or kpts0.shape[1:] != (2,) or kpts0.shape != kpts1.shape:
        raise InputError(
            f"keypoints: expected two [M, 2] arrays of equal length, got {kpts0.shape} and "
            f"{kpts1.shape}"
        )
    K0 = _as_matrix("K0", K0, (3, 3))
    K1 = _as_matrix("K1", K1, (3, 3))
    has_K = K0 is not None and K1 is not None
    T = None if T_0to1 is None else np.asarray(T_0to1, dtype=np.float64)
    if T is not None and T.shape not in ((4, 4), (3, 4)):
        raise InputError(f"T_0to1: expected a 4x4 matrix, got {T.shape}")
    if T is not None and T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if kind == "essential" and not has_K:
        raise InputError("kind='essential' needs the intrinsics K0 and K1")
    if add_ground_truth and (T is None or not has_K):
        raise InputError("add_ground_truth needs K0, K1 and T_0to1")

    s = SAMPLE_SIZE[kind]
    finite = np.flatnonzero(np.all(np.isfinite(kpts0), axis=1) & np.all(np.isfinite(kpts1), axis=1))
    if kind == "essential":
        x0n, x1n = normalize_points(kpts0, K0), normalize_points(kpts1, K1)

    rng = np.random.default_rng(seed)
    models: list[np.ndarray] = []
    indices: list[np.ndarray] = []
    count, draws = 0, 0
    max_draws = _MAX_DRAWS_PER_HYPOTHESIS * max(int(num), 1)
    empty_reason = ""
    if len(finite) < s:
        empty_reason = "too_few_correspondences"
    else:
        while count < num and draws < max_draws:
            draws += 1
            sample = np.sort(rng.choice(finite, size=s, replace=False))
            if kind == "fundamental":
                sols = seven_point(kpts0[sample], kpts1[sample])
            else:
                sols = five_point(x0n[sample], x1n[sample])
            sols = sols[: num - count]
            if len(sols):
                models.append(sols)
                indices.append(np.repeat(sample[None].astype(np.int32), len(sols), axis=0))
                count += len(sols)
        if count == 0:
            empty_reason = "degenerate"

    models_arr = np.concatenate(models) if models else np.zeros((0, 3, 3))
    idx_arr = np.concatenate(indices) if indices else np.zeros((0, s), np.int32)
    gt_index = -1
    if add_ground_truth and num > 0:
        E_gt = essential_from_pose(T[:3, :3], T[:3, 3])
        gt = E_gt if kind == "essential" else fundamental_from_essential(E_gt, K0, K1)
        gt = _unit(gt[None])
        keep = min(len(models_arr), int(num) - 1)
        models_arr = np.concatenate([models_arr[:keep], gt])
        idx_arr = np.concatenate([idx_arr[:keep], np.full((1, s), -1, np.int32)])
        gt_index = keep
        empty_reason = ""

    if kind == "fundamental":
        fundamentals = _unit(models_arr)
        essentials = _unit(essential_from_fundamental(models_arr, K0, K1)) if has_K else None
    else:
        essentials = _unit(models_arr)
        fundamentals = _unit(fundamental_from_essential(models_arr, K0, K1))

    pool: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "keypoints0": kpts0,
        "keypoints1": kpts1,
        "fundamentals": fundamentals,
        "sample_indices": idx_arr.astype(np.int32),
        "num_requested": int(num),
        "seed": int(seed),
        "gt_index": gt_index,
        "empty_reason": empty_reason,
    }
    if has_K:
        pool["essentials"] = essentials
        pool["K0"], pool["K1"] = K0, K1
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(scores) != len(kpts0):
            raise InputError(f"scores: expected {len(kpts0)} values, got {len(scores)}")
        pool["scores"] = scores
    if T is not None:
        pool["T_0to1"] = T
        if has_K:
            err_R, err_t = pose_errors_of_fundamentals(fundamentals, K0, K1, kpts0, kpts1, T)
            pool["err_R"], pool["err_t"] = err_R, err_t
            if depth0 is not None:
                pool["re1"] = dense_sampson_errors(
                    fundamentals, depth0, K0, K1, T, depth1, dense_step, rel_depth_tol
                )
    return pool


def dense_sampson_errors(
    fundamentals: np.ndarray,
    depth0: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
    T_0to1: np.ndarray,
    depth1: np.ndarray | None = None,
    step: int = 8,
    rel_depth_tol: float = 0.2,
) -> np.ndarray:
    """RE1 of each hypothesis: the mean Sampson distance over dense ground-truth correspondences.

    Args:
      fundamentals: [H, 3, 3] (pixels); depth0, depth1: [H, W] depth maps; K0, K1: [3, 3];
      T_0to1: [4, 4]; step, rel_depth_tol: see `dense_correspondences`.

    Returns:
      [H] float64 pixels; +inf when no dense correspondence survives or none is finite.
    """
    d0, d1 = dense_correspondences(
        depth0, K0, K1, T_0to1, depth1=depth1, step=step, rel_depth_tol=rel_depth_tol
    )
    return mean_dense_residual(sampson, fundamentals, d0, d1)


def save_pool(path: str | os.PathLike, pool: dict[str, Any]) -> None:
    """Writes a pool (a `generate_pool` dict) to `path` atomically, after validating it."""
    validate_pool(pool, str(path))
    arrays = {}
    for key, value in pool.items():
        if value is None:
            continue
        arrays[key] = np.asarray(value, dtype=np.str_) if key in _STRING_KEYS else np.asarray(value)
    write_npz(path, **arrays)


def validate_pool(pool: dict[str, Any], source: str = "pool") -> None:
    """Raises InputError naming `source` unless the pool's keys, shapes and kinds are consistent."""
    missing = [k for k in REQUIRED_KEYS if k not in pool]
    if missing:
        raise InputError(f"{source}: not a hypothesis pool, missing keys {missing}")
    kind = str(pool["kind"])
    if kind not in KINDS:
        raise InputError(f"{source}: kind must be one of {KINDS}, got {kind!r}")

    def shape(key):
        return np.shape(pool[key])

    k0, k1 = shape("keypoints0"), shape("keypoints1")
    if len(k0) != 2 or k0[1] != 2 or k0 != k1:
        raise InputError(f"{source}: keypoints0/keypoints1 must both be [M, 2], got {k0} and {k1}")
    m = k0[0]
    f = shape("fundamentals")
    if len(f) != 3 or f[1:] != (3, 3):
        raise InputError(f"{source}: fundamentals must be [H, 3, 3], got {f}")
    h = f[0]
    si = shape("sample_indices")
    if si != (h, SAMPLE_SIZE[kind]):
        raise InputError(
            f"{source}: sample_indices must be [{h}, {SAMPLE_SIZE[kind]}] for a {kind} pool, "
            f"got {si}"
        )
    idx = np.asarray(pool["sample_indices"])
    if idx.size and (idx.min() < -1 or idx.max() >= m):
        raise InputError(f"{source}: sample_indices out of range for {m} correspondences")
    expected = {
        "essentials": (h, 3, 3), "K0": (3, 3), "K1": (3, 3), "T_0to1": (4, 4),
        "err_R": (h,), "err_t": (h,), "re1": (h,), "scores": (m,),
        "image_shape0": (2,), "image_shape1": (2,),
    }
    for key, want in expected.items():
        if key in pool and pool[key] is not None and shape(key) != want:
            raise InputError(f"{source}: {key} must have shape {want}, got {shape(key)}")
    if kind == "essential" and not ("K0" in pool and "K1" in pool and "essentials" in pool):
        raise InputError(f"{source}: an essential pool must hold essentials, K0 and K1")


def load_pool(path: str | os.PathLike) -> dict[str, Any]:
    """Reads and validates a pool file; scalars come back as Python str / int.

    Raises:
      InputError naming the file when it is missing, not an `.npz`, or not a valid pool.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such pool file")
    try:
        with np.load(path, allow_pickle=False) as data:
            pool: dict[str, Any] = {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise InputError(f"{path}: not a readable .npz pool ({err})") from err
    for key in _STRING_KEYS:
        if key in pool:
            pool[key] = str(pool[key])
    for key in _INT_KEYS:
        if key in pool:
            pool[key] = int(pool[key])
    validate_pool(pool, str(path))
    version = pool.get("format_version", FORMAT_VERSION)
    if version > FORMAT_VERSION:
        raise InputError(f"{path}: pool format_version {version} is newer than supported")
    pool.setdefault("gt_index", -1)
    pool.setdefault("empty_reason", "" if len(pool["fundamentals"]) else "degenerate")
    return pool


def pool_index_entry(pool: dict[str, Any], file: str) -> dict[str, Any]:
    """The `pools.json` record of one pool stored as `file` (relative to the index's folder)."""
    return {
        "file": str(file),
        "image0": pool.get("image0"),
        "image1": pool.get("image1"),
        "kind": str(pool["kind"]),
        "num_hypotheses": int(len(pool["fundamentals"])),
        "num_correspondences": int(len(pool["keypoints0"])),
        "empty_reason": str(pool.get("empty_reason", "")),
    }


def write_pool_index(folder: str | os.PathLike, entries: list[dict[str, Any]]) -> Path:
    """Writes `folder/pools.json` atomically with the given `pool_index_entry` records."""
    path = Path(folder) / POOL_INDEX_NAME
    write_json(path, {"format_version": FORMAT_VERSION, "pairs": list(entries)})
    return path


def read_pool_index(folder: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of `folder/pools.json` (InputError naming the file if it is unreadable)."""
    path = Path(folder) / POOL_INDEX_NAME
    try:
        data = json.loads(path.read_text())
        pairs = data["pairs"]
        if not isinstance(pairs, list) or not all("file" in p for p in pairs):
            raise ValueError("pairs must be a list of records with a 'file'")
    except FileNotFoundError as err:
        raise InputError(f"{path}: no pool index") from err
    except (ValueError, KeyError, TypeError) as err:
        raise InputError(f"{path}: not a pool index ({err})") from err
    return pairs


def add_to_pool_index(folder: str | os.PathLike, entry: dict[str, Any]) -> Path:
    """Adds (or replaces, by file name) one record in `folder/pools.json`, creating it if needed."""
    path = Path(folder) / POOL_INDEX_NAME
    entries = read_pool_index(folder) if path.exists() else []
    entries = [e for e in entries if e["file"] != entry["file"]] + [entry]
    return write_pool_index(folder, entries)

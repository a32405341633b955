"""The on-disk format of hypothesis pools, its index and the one reader of pool files.

On-disk format (format_version 2): one uncompressed `.npz` per pair, written atomically, readable
with `numpy.load(path, allow_pickle=False)`. H = number of hypotheses, M = correspondences,
s = sample size (7 for F, 5 for E).

Versions: 2 solves the samples with the batched numba solvers (`geometry.minimal_solvers`); 1 did
with per-sample NumPy / OpenCV solvers. The keys are the same, so version-1 pools load and score
as they are. For the same seed both draw the same samples and the same real roots (to ~1e-9),
but a sample's roots may come in another order, so the rows of a pool (and, where the last sample
was cut to fit `num`, a few of its hypotheses) differ; a resumed `build-pools` rebuilds version-1
files (`data.build_pools`), and rebuilding a folder by hand is `fsnet-jax build-pools` into a new
`--out`.

| key              | shape    | dtype   | meaning
| ---------------- | -------- | ------- | ----------------------------------------------------------
| format_version   | []       | int64   | 2 (1: earlier pools, same keys)
| kind             | []       | str     | "fundamental" or "essential": how hypotheses were made
| keypoints0       | [M, 2]   | float64 | correspondences in image 0, pixels (x, y); may hold NaN
| keypoints1       | [M, 2]   | float64 | correspondences in image 1, pixels
| fundamentals     | [H, 3, 3]| float64 | F for pixels, x1^T F x0 = 0, unit Frobenius norm (always)
| sample_indices   | [H, s]   | int32   | rows of keypoints* in each hypothesis' sample; -1 = added
|                  |          |         | ground-truth model
| num_requested    | []       | int64   | the requested pool size
| seed             | []       | int64   | the sampling seed
| gt_index         | []       | int64   | row of the added ground-truth model, -1 if none
| empty_reason     | []       | str     | "" or why H = 0: "too_few_correspondences", "degenerate",
|                  |          |         | "none_requested" (num = 0)
| essentials       | [H, 3, 3]| float64 | E = K1^T F K0 for normalised coordinates, unit norm (K)
| K0, K1           | [3, 3]   | float64 | intrinsics, pixels (when known)
| T_0to1           | [4, 4]   | float64 | ground-truth pose, x1 = R x0 + t (when known)
| err_R, err_t     | [H]      | float64 | pose errors of each hypothesis, degrees (K and T known)
| re1              | [H]      | float64 | mean Sampson distance over dense ground truth, pixels
|                  |          |         | (depth0, K and T known; +inf without dense points)
| scores           | [M]      | float64 | matcher confidences (when given)
| image0, image1   | []       | str     | image paths as given (when known)
| image_shape0/1   | [2]      | int64   | (height, width) of the images, pixels (when known)
| num_inlier_sampled | []     | int64   | hypotheses from ground-truth inlier samples (training
|                  |          |         | pools with `inlier_fraction`; the last rows before the GT)
| depth0, depth1   | []       | str     | depth map paths as given (when known; line coverage and
|                  |          |         | matching losses read them)
| matches_source   | []       | str     | where keypoints* come from (`build-pools`): "sift",
|                  |          |         | "external" (--matches) or "depth" (drawn from the depth
|                  |          |         | maps, `BuildConfig.depth_matches_below`)

A folder of pools has an index `pools.json` (`POOL_INDEX_NAME`):
`{"format_version": 2, "pairs": [{"file": "<name>.npz", "image0": ..., "image1": ..., "kind": ...,
"num_hypotheses": H, "num_correspondences": M, "empty_reason": "", "matches_source": ...}, ...]}`
(depth0, depth1 and matches_source when the pool holds them), file names relative to the folder.

`load_pool` reads and validates a whole pool; `read_pool_arrays` is the lazy reader for callers
that need a few arrays of many pools (training examples, a resumed build's index): `.npz` members
are decompressed only when asked for.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.atomic_io import read_npz, write_json, write_npz
from fsnet_jax.errors import InputError

FORMAT_VERSION = 2
POOL_INDEX_NAME = "pools.json"
KINDS = ("fundamental", "essential")
# Correspondences per minimal sample: the width of sample_indices.
SAMPLE_SIZE = {"fundamental": 7, "essential": 5}
REQUIRED_KEYS = ("kind", "keypoints0", "keypoints1", "fundamentals", "sample_indices")
_STRING_KEYS = ("kind", "empty_reason", "image0", "image1", "depth0", "depth1", "matches_source")
_INT_KEYS = ("format_version", "num_requested", "seed", "gt_index")


def _python_scalars(pool: dict[str, Any]) -> dict[str, Any]:
    for key in _STRING_KEYS:
        if pool.get(key) is not None:
            pool[key] = str(pool[key])
    for key in _INT_KEYS:
        if pool.get(key) is not None:
            pool[key] = int(pool[key])
    return pool


def _check_format_version(value: np.ndarray, path: Path) -> None:
    """InputError unless a pool's format_version is an integer from 1 to FORMAT_VERSION (a
    float, 0 or a negative number is no version this package wrote)."""
    v = np.asarray(value)
    if v.ndim != 0 or not np.issubdtype(v.dtype, np.integer) or int(v) < 1:
        raise InputError(f"{path}: pool format_version must be an integer from 1 to "
                         f"{FORMAT_VERSION}, got {v.tolist()!r} (not a pool fsnet-jax wrote)")
    if int(v) > FORMAT_VERSION:
        raise InputError(f"{path}: pool format_version {int(v)} is newer than supported "
                         f"({FORMAT_VERSION}); update fsnet-jax, or rebuild the pools with this "
                         "version (`fsnet-jax build-pools ... --out NEW_FOLDER`)")


def read_pool_arrays(path: str | os.PathLike, keys: Sequence[str]) -> dict[str, Any]:
    """Only `keys` of a pool file, None for those it does not hold; string and integer scalars
    as Python str / int. No validation (see `load_pool`); NumPy reads only these members.

    Raises:
      OSError / ValueError / KeyError / zipfile.BadZipFile from NumPy for an unreadable file.
    """
    with np.load(path, allow_pickle=False) as data:
        return _python_scalars({k: data[k] if k in data.files else None for k in keys})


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
    raw = read_npz(path, "pool")
    if "format_version" in raw:
        _check_format_version(raw["format_version"], path)
    pool: dict[str, Any] = _python_scalars(raw)
    validate_pool(pool, str(path))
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
        **{k: str(pool[k]) for k in ("depth0", "depth1", "matches_source") if pool.get(k)},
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

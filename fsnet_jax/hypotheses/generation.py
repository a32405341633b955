"""Hypothesis pools: generation from random minimal samples and the on-disk format.

One pool per image pair, shared by every scoring method. Hypotheses come from uniformly random
minimal samples of the pair's finite correspondences (7-point F, or 5-point E in normalised
coordinates; `geometry.minimal_solvers`); every real root is one hypothesis, scaled to unit
Frobenius norm with its largest-magnitude entry positive; samples are drawn until the pool holds
`num` (the excess of the last sample is dropped). Seeded with `numpy.random.default_rng(seed)`:
the i-th sample is the i-th `rng.choice` draw, whatever the batching.

Training pools can also hold hypotheses that look like the good ones of a test pool: with
`inlier_fraction` > 0 that share of the pool comes from minimal samples of the ground-truth
inliers alone (Sampson distance under the true model below `inlier_threshold_px`), drawn after
the uniform ones from their own stream, `default_rng([seed, 1])`. They are the low-error models a
real pool holds, fitted to real matches with their noise (unlike a perturbed ground truth, whose
lines move far more than a pool hypothesis of the same pose error), and fill the low-error bins
that training draws from; with 0 the pool is exactly the uniform one.

`generate_pool` returns the dict that `storage.save_pool` writes (see `storage` for its keys).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fsnet_jax.errors import InputError
from fsnet_jax.geometry.minimal_solvers import five_point_batch, seven_point_batch
from fsnet_jax.geometry.two_view import (
    essential_from_fundamental,
    essential_from_pose,
    fundamental_from_essential,
    normalize_points,
    sampson_signed,
)
from fsnet_jax.hypotheses.labels import dense_sampson_errors, pose_errors_of_fundamentals
from fsnet_jax.hypotheses.storage import FORMAT_VERSION, KINDS, SAMPLE_SIZE

# Draws per requested hypothesis before a pair whose samples keep failing is given up as degenerate.
_MAX_DRAWS_PER_HYPOTHESIS = 20


def _unit(M: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(M.reshape(len(M), 9), axis=1)
    return M / np.where(n > 0, n, 1.0)[:, None, None]


def _largest_entry_positive(M: np.ndarray) -> np.ndarray:
    """[k, 3, 3] models with the sign that makes each one's largest-magnitude entry positive."""
    flat = M.reshape(len(M), 9)
    sign = np.sign(flat[np.arange(len(flat)), np.argmax(np.abs(flat), axis=1)])
    return M * sign[:, None, None]


def _solve(kind: str, x0: np.ndarray, x1: np.ndarray) -> list[np.ndarray]:
    """The real solutions of each [B, s, 2] sample (pixels for F, normalised for E)."""
    solver = seven_point_batch if kind == "fundamental" else five_point_batch
    models, valid = solver(x0, x1)
    return [_largest_entry_positive(m[v]) for m, v in zip(models, valid, strict=True)]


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
    inlier_fraction: float = 0.0,
    inlier_threshold_px: float = 2.0,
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
      inlier_fraction: share of the pool drawn from minimal samples of the ground-truth inliers
        (needs K and T; see the module docstring); fewer when the pair has under a sample's
        worth of inliers. Recorded as `num_inlier_sampled`.
      inlier_threshold_px: Sampson distance under the true F (pixels) below which a
        correspondence counts as a ground-truth inlier.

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
    if not 0.0 <= float(inlier_fraction) <= 1.0:
        raise InputError(f"inlier_fraction: expected a share in [0, 1], got {inlier_fraction}")
    if inlier_fraction > 0 and (T is None or not has_K):
        raise InputError("inlier_fraction > 0 needs K0, K1 and T_0to1")

    s = SAMPLE_SIZE[kind]
    finite = np.flatnonzero(np.all(np.isfinite(kpts0), axis=1) & np.all(np.isfinite(kpts1), axis=1))
    x0, x1 = kpts0, kpts1
    if kind == "essential":
        x0, x1 = normalize_points(kpts0, K0), normalize_points(kpts1, K1)

    def draw(rng: np.random.Generator, rows: np.ndarray, wanted: int) -> int:
        """Appends the roots of samples of `rows` until `wanted` models; returns how many."""
        count, draws = 0, 0
        max_draws = _MAX_DRAWS_PER_HYPOTHESIS * max(int(wanted), 1)
        while count < wanted and draws < max_draws:
            # A batch of the next draws, solved in one call: about one sample per hypothesis
            # still missing (a sample has ~1.7 real roots for F, ~4 for E), at least 16.
            batch = min(max(wanted - count, 16), max_draws - draws)
            samples = np.stack([np.sort(rng.choice(rows, size=s, replace=False))
                                for _ in range(batch)])
            for sample, sols in zip(samples, _solve(kind, x0[samples], x1[samples]), strict=True):
                draws += 1
                sols = sols[: wanted - count]
                if len(sols):
                    models.append(sols)
                    indices.append(np.repeat(sample[None].astype(np.int32), len(sols), axis=0))
                    count += len(sols)
                if count >= wanted:
                    break
        return count

    models: list[np.ndarray] = []
    indices: list[np.ndarray] = []
    empty_reason = ""
    num_inlier_sampled = 0
    inliers = np.zeros(0, np.int64)
    if inlier_fraction > 0 and len(finite) >= s:
        F_gt = fundamental_from_essential(essential_from_pose(T[:3, :3], T[:3, 3]), K0, K1)
        # NumPy: one model against a pair's own number of matches, which the jit-compiled
        # `residuals.sampson` would compile for anew at every pair.
        dist = np.abs(sampson_signed(F_gt[None], kpts0[finite], kpts1[finite]))[0]
        inliers = finite[dist < float(inlier_threshold_px)]
    wanted_inlier = int(round(int(num) * float(inlier_fraction))) if len(inliers) >= s else 0
    if int(num) == 0:
        empty_reason = "none_requested"  # not the points' fault
    elif len(finite) < s:
        empty_reason = "too_few_correspondences"
    else:
        count = draw(np.random.default_rng(seed), finite, int(num) - wanted_inlier)
        if wanted_inlier:
            num_inlier_sampled = draw(np.random.default_rng([int(seed), 1]), inliers,
                                      wanted_inlier)
            count += num_inlier_sampled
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
    if inlier_fraction > 0:
        pool["num_inlier_sampled"] = int(num_inlier_sampled)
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

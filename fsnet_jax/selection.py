"""Selecting one model from a hypothesis pool: the path every scoring method shares.

`select(pool, scorer)` takes the highest-scoring hypothesis, finds the correspondences that agree
with it (Sampson distance below one threshold, the same for every method), refines it on them
(least squares, then Levenberg-Marquardt on the Sampson error), decomposes it into (R, t) and, when
the pool has ground truth, measures its pose errors. A scorer is any callable `scorer(pool) ->
scores [H]`, higher is better, and the best is `ranking.best_index`'s; FSNet is wrapped as
-max(e_t, e_R) (`ranking.max_error_cost`) by its caller.

Fundamental pools are scored and refined as F on pixel coordinates; essential pools as E on
normalised coordinates, with thresholds divided by the mean focal length (LoFTR convention).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fsnet_jax.geometry.magsac import (
    MAGSAC_DOF,
    MAGSAC_K,
    essential_threshold,
    magsac_scores,
    ransac_scores,
)
from fsnet_jax.geometry.refinement import refine as refine_model
from fsnet_jax.geometry.two_view import (
    essential_from_fundamental,
    fundamental_from_essential,
    normalize_points,
    pose_from_essential_and_matches,
    rotation_error_deg,
    sampson_signed,
    translation_error_deg,
)
from fsnet_jax.ranking import best_index

Scorer = Callable[[dict[str, Any]], np.ndarray]
# Errors reported for a pair whose pool is empty: the worst possible, so metrics count a failure.
FAILED_ERROR_DEG = 180.0


@dataclass
class Selection:
    """The model a method selected for one pair.

    Attributes:
      index: row of the selected hypothesis in the pool (-1 for an empty pool).
      F: [3, 3] selected (refined) fundamental matrix, pixels, unit norm; None for an empty pool.
      E: [3, 3] essential matrix when the pool has intrinsics, else None.
      R, t: [3, 3] rotation and [3] unit translation (x1 = R x0 + t), when intrinsics are known.
      err_R, err_t: pose errors in degrees when the pool has ground truth, else None.
      inliers: [M] bool, the correspondences the refinement used.
      scores: [H] the scorer's scores.
      refined: whether the refined model replaced the hypothesis.
    """

    index: int
    F: np.ndarray | None
    E: np.ndarray | None
    R: np.ndarray | None
    t: np.ndarray | None
    err_R: float | None
    err_t: float | None
    inliers: np.ndarray
    scores: np.ndarray
    refined: bool = False

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict: `index`, `R`, `t`, `F`, `E`, `num_inliers`, `refined`, and `err_R`,
        `err_t` (degrees) when known."""

        def lst(a):
            return None if a is None else np.asarray(a, dtype=float).tolist()

        out: dict[str, Any] = {
            "index": int(self.index),
            "R": lst(self.R),
            "t": lst(self.t),
            "F": lst(self.F),
            "E": lst(self.E),
            "num_inliers": int(np.sum(self.inliers)),
            "refined": bool(self.refined),
        }
        if self.err_R is not None:
            out["err_R"] = float(self.err_R)
            out["err_t"] = float(self.err_t)
        return out


def _has_intrinsics(pool: dict[str, Any]) -> bool:
    return pool.get("K0") is not None and pool.get("K1") is not None


def scoring_inputs(pool: dict[str, Any], threshold_px: float):
    """The hypotheses, coordinates and threshold a correspondence-based scorer uses for a pool.

    Args:
      pool: a hypothesis pool; threshold_px: a threshold in pixels.

    Returns:
      (models [H, 3, 3], x0 [M, 2], x1 [M, 2], threshold): F, pixels and the pixel threshold for
      fundamental pools; E, normalised coordinates and threshold / mean focal for essential pools.
    """
    kpts0 = np.asarray(pool["keypoints0"], dtype=np.float64)
    kpts1 = np.asarray(pool["keypoints1"], dtype=np.float64)
    if str(pool["kind"]) == "essential":
        K0, K1 = pool["K0"], pool["K1"]
        return (
            np.asarray(pool["essentials"], dtype=np.float64),
            normalize_points(kpts0, K0),
            normalize_points(kpts1, K1),
            essential_threshold(threshold_px, K0, K1),
        )
    return np.asarray(pool["fundamentals"], dtype=np.float64), kpts0, kpts1, float(threshold_px)


def ransac_scorer(threshold_px: float = 1.0) -> Scorer:
    """RANSAC scorer: inlier counts at `threshold_px` pixels (Sampson distance)."""
    def scorer(pool: dict[str, Any]) -> np.ndarray:
        models, x0, x1, thr = scoring_inputs(pool, threshold_px)
        return ransac_scores(models, x0, x1, thr)

    scorer.__name__ = f"ransac_{threshold_px:g}px"
    return scorer


def magsac_scorer(tau_max_px: float = 3.0, k: float = MAGSAC_K, n: int = MAGSAC_DOF) -> Scorer:
    """MAGSAC++ scorer: quality with the largest threshold `tau_max_px` pixels (k, n: see
    `geometry.magsac`)."""
    def scorer(pool: dict[str, Any]) -> np.ndarray:
        models, x0, x1, tau = scoring_inputs(pool, tau_max_px)
        return magsac_scores(models, x0, x1, tau_max=tau, k=k, n=n)

    scorer.__name__ = f"magsac_{tau_max_px:g}px"
    return scorer


def _msac_cost(models, x0, x1, threshold):
    """Truncated squared Sampson cost per model, to accept a refinement only if it helps."""
    costs = []
    for M in models:
        r = sampson_signed(M, x0, x1)
        r = np.where(np.isfinite(r), np.minimum(r * r, threshold**2), threshold**2)
        costs.append(float(np.sum(r)))
    return costs


def select(
    pool: dict[str, Any],
    scorer: Scorer,
    refine: bool = True,
    inlier_threshold_px: float = 1.0,
) -> Selection:
    """Scores a pool, picks the best hypothesis, refines it and measures it.

    Args:
      pool: a hypothesis pool (`hypotheses.generate_pool` / `hypotheses.load_pool`).
      scorer: callable(pool) -> [H] scores, higher is better (NaN counts as worst).
      refine: refine the selected hypothesis on its inliers.
      inlier_threshold_px: Sampson threshold (pixels) defining the inliers used by the
        refinement, the same for every method.

    Returns:
      A `Selection`. An empty pool gives index -1, no model and, with ground truth,
      errors of 180 degrees.
    """
    kind = str(pool["kind"])
    kpts0 = np.asarray(pool["keypoints0"], dtype=np.float64)
    kpts1 = np.asarray(pool["keypoints1"], dtype=np.float64)
    has_K = _has_intrinsics(pool)
    has_gt = has_K and pool.get("T_0to1") is not None
    h = len(pool["fundamentals"])
    if h == 0:
        err = FAILED_ERROR_DEG if has_gt else None
        return Selection(-1, None, None, None, None, err, err, np.zeros(len(kpts0), bool),
                         np.zeros(0, np.float32))

    scores = np.asarray(scorer(pool), dtype=np.float64).reshape(-1)
    if scores.shape != (h,):
        raise ValueError(f"scorer returned {scores.shape} scores for a pool of {h} hypotheses")
    index = best_index(scores)

    models, x0, x1, thr = scoring_inputs(pool, inlier_threshold_px)
    model = models[index] / np.linalg.norm(models[index])
    with np.errstate(invalid="ignore"):  # NaN residuals (NaN keypoints) are outliers
        inliers = np.abs(sampson_signed(model, x0, x1)) < thr
    refined = False
    if refine and inliers.sum() > 0:
        candidate = refine_model(model, kpts0[inliers], kpts1[inliers],
                                 "E" if kind == "essential" else "F", pool.get("K0"),
                                 pool.get("K1"), method="inliers")
        before, after = _msac_cost([model, candidate], x0, x1, thr)
        if np.all(np.isfinite(candidate)) and after <= before:
            model, refined = candidate, True

    if kind == "essential":
        E = model
        F = fundamental_from_essential(E, pool["K0"], pool["K1"])
        F = F / np.linalg.norm(F)
    else:
        F = model
        E = None
        if has_K:
            E = essential_from_fundamental(F, pool["K0"], pool["K1"])
            E = E / np.linalg.norm(E)

    R = t = err_R = err_t = None
    if has_K:
        # Cheirality on all the pair's correspondences, as the pool's err_R / err_t were
        # computed, so an unrefined selection reports exactly its hypothesis' pool errors.
        R, t = pose_from_essential_and_matches(E, kpts0, kpts1, pool["K0"], pool["K1"])
        if has_gt:
            T = np.asarray(pool["T_0to1"], dtype=np.float64)
            err_R = float(rotation_error_deg(R, T[:3, :3]))
            err_t = float(translation_error_deg(t, T[:3, 3]))
    return Selection(index, F, E, R, t, err_R, err_t, inliers, scores.astype(np.float32), refined)

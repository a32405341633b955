"""The estimator as rows of `evaluate.py`: `estimator_magsac`, `estimator_fsnet_candidate_filter`.

The paper's methods select from a pair's fixed pool; these run the estimator of the pool's own kind
on the same pair's correspondences, so a user sees both side by side: `estimate_relative_pose` for
essential pools, `estimate_fundamental` for fundamental ones (even where the pool carries
intrinsics: those only turn the estimated F into a pose, as for the pool's rows). The result is a
`selection.Selection` (index -1: not a pool row) whose pose errors are computed against the pool's
ground truth exactly as `select` does, except that the cheirality test uses the estimate's own
inliers.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from fsnet_jax.estimation.estimator import estimate_fundamental, estimate_relative_pose
from fsnet_jax.geometry.two_view import (
    essential_from_fundamental,
    normalize_points,
    pose_from_essential,
    rotation_error_deg,
    translation_error_deg,
)
from fsnet_jax.selection import FAILED_ERROR_DEG, Selection

ESTIMATOR_METHODS = ("estimator_magsac", "estimator_fsnet_candidate_filter")
ESTIMATOR_FSNET_METHODS = frozenset({"estimator_fsnet_candidate_filter"})


def estimator_selection(pool: dict[str, Any], method: str, scorer: Any = None,
                        threshold_px: float = 1.0, seed: int = 0) -> tuple[Selection, float]:
    """Runs the estimator on a pool's correspondences.

    Args:
      pool: a hypothesis pool (its keypoints, intrinsics, ground truth and image paths are used;
        its hypotheses are not).
      method: one of ESTIMATOR_METHODS.
      scorer: an `FSNetScorer` for "estimator_fsnet_candidate_filter".
      threshold_px: the estimator's inlier threshold, pixels.
      seed: the estimator's seed.

    Returns:
      (Selection, seconds spent, including reading the images for FSNet).
    """
    start = time.perf_counter()
    kpts0 = np.asarray(pool["keypoints0"], np.float64).reshape(-1, 2)
    kpts1 = np.asarray(pool["keypoints1"], np.float64).reshape(-1, 2)
    finite = np.all(np.isfinite(kpts0), axis=1) & np.all(np.isfinite(kpts1), axis=1)
    x0, x1 = kpts0[finite], kpts1[finite]
    K0, K1 = pool.get("K0"), pool.get("K1")
    has_K = K0 is not None and K1 is not None
    essential = str(pool["kind"]) == "essential"
    has_gt = has_K and pool.get("T_0to1") is not None
    kwargs: dict[str, Any] = {"threshold_px": threshold_px, "seed": seed}
    if method == "estimator_fsnet_candidate_filter":
        from fsnet_jax.preprocessing import read_image

        kwargs.update(method="fsnet_candidate_filter", scorer=scorer,
                      image0=read_image(str(pool["image0"])),
                      image1=read_image(str(pool["image1"])))
    if essential:
        est = estimate_relative_pose(x0, x1, K0, K1, **kwargs)
    else:
        est = estimate_fundamental(x0, x1, **kwargs)
    inliers = np.zeros(len(kpts0), bool)
    inliers[finite] = est.inlier_mask
    if not est.success:
        err = FAILED_ERROR_DEG if has_gt else None
        sel = Selection(-1, None, None, None, None, err, err, inliers, np.zeros(0, np.float32),
                        True)
        return sel, time.perf_counter() - start
    E, R, t = est.E, est.R, est.t
    if has_K and E is None:
        E = essential_from_fundamental(est.F, K0, K1)
        E = E / np.linalg.norm(E)
        R, t, _ = pose_from_essential(E, normalize_points(x0[est.inlier_mask], K0),
                                      normalize_points(x1[est.inlier_mask], K1))
    err_R = err_t = None
    if has_gt:
        T = np.asarray(pool["T_0to1"], np.float64)
        err_R = float(rotation_error_deg(R, T[:3, :3]))
        err_t = float(translation_error_deg(t, T[:3, 3]))
    sel = Selection(-1, est.F, E, R, t, err_R, err_t, inliers, np.zeros(0, np.float32), True)
    return sel, time.perf_counter() - start

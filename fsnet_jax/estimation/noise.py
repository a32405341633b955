"""Noise adaptation: where the first estimate's inliers are far more precise than threshold_px,
the estimator runs again with its internal scales shrunk to the measured noise (`estimator`,
step 5). A robust noise scale of a model's support, and the decision."""

from __future__ import annotations

import math

import numpy as np

from fsnet_jax.estimation.options import RansacOptions
from fsnet_jax.estimation.problem import sampson_px
from fsnet_jax.estimation.result import TwoViewEstimate
from fsnet_jax.geometry.magsac import cheiral_scores
from fsnet_jax.geometry.refinement import homogeneous
from fsnet_jax.geometry.two_view import normalize_points

# A second estimate at the measured noise scale when it is below this share of threshold_px.
ADAPT_BELOW = 0.5


def noise_scale_px(x0: np.ndarray, x1: np.ndarray, F: np.ndarray, tau_px: float,
                   front: np.ndarray | None = None, dof: int = 0) -> tuple[float, int]:
    """A robust estimate of the inliers' noise, pixels, and the number of residuals it rests on.

    1.4826 * the median Sampson distance of the correspondences within tau_px of the pixel
    fundamental matrix F (and in `front`, an [M] bool mask, where given), times
    sqrt(n / (n - dof)) for a model of `dof` parameters fitted to those n residuals (a fitted
    model's residuals understate the noise: with 12 inliers of 1 px noise, F's median residual
    says about 0.3 px). nan with fewer than dof + 8 of them. x0, x1: [M, 2] pixels; F: [3, 3].
    For Gaussian noise of standard deviation sigma in each image coordinate the Sampson
    distance spreads by about sigma (BENCHMARKS.md, issue 10), so the estimate is about sigma.
    """
    r = sampson_px(F, homogeneous(x0), homogeneous(x1))
    keep = r < tau_px
    if front is not None:
        keep &= front
    n = int(keep.sum())
    if n < dof + 8:
        return float("nan"), n
    return float(1.4826 * np.median(r[keep]) * math.sqrt(n / (n - dof))), n


def adapted_scale(kind: str, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray | None,
                  K1: np.ndarray | None, first: TwoViewEstimate, threshold_px: float,
                  ransac: RansacOptions, min_loss_scale: float) -> float | None:
    """The share of threshold_px that the second estimate's internal scales shrink to, or None
    (no second estimate: the first failed, or its support is not clearly more precise).
    x0, x1: [M, 2] pixels; K0, K1: E's intrinsics; first: the first estimate."""
    if not first.success:
        return None
    thr = float(threshold_px)
    front = None
    if kind == "E" and ransac.cheirality:
        x0n = normalize_points(x0, K0)
        x1n = normalize_points(x1, K1)
        front = cheiral_scores(first.E[None], first.F[None], x0, x1, x0n, x1n,
                               ransac.tau_factor * thr, thr, front_px=0.0)[2][0]
    sigma, n = noise_scale_px(x0, x1, first.F, ransac.tau_factor * thr, front,
                              dof=5 if kind == "E" else 7)
    # Adapt only when even a high estimate of the noise (two standard errors of the median's
    # scale estimate, about 1.16 sigma / sqrt(n)) is below ADAPT_BELOW * threshold_px: where
    # inliers are few, a low estimate is often chance (measured on 1 px noise pairs,
    # BENCHMARKS.md).
    scale = sigma / thr
    if not (np.isfinite(scale) and scale * (1.0 + 2.32 / math.sqrt(n)) < ADAPT_BELOW):
        return None
    return max(scale, float(min_loss_scale))

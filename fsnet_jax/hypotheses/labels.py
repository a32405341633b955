"""Ground-truth labels of hypotheses: pose errors (`two_view.pose_errors_of_fundamentals`) and
RE1, the mean Sampson distance over dense ground-truth correspondences."""

from __future__ import annotations

import numpy as np

from fsnet_jax.geometry.dense_correspondences import dense_correspondences, mean_dense_residual
from fsnet_jax.geometry.residuals import sampson
from fsnet_jax.geometry.two_view import pose_errors_of_fundamentals

__all__ = ["dense_sampson_errors", "pose_errors_of_fundamentals"]


def dense_sampson_errors(fundamentals: np.ndarray, depth0: np.ndarray, K0: np.ndarray,
                         K1: np.ndarray, T_0to1: np.ndarray, depth1: np.ndarray | None = None,
                         step: int = 8, rel_depth_tol: float = 0.2) -> np.ndarray:
    """RE1 of each hypothesis: the mean Sampson distance over dense ground-truth correspondences.

    Args:
      fundamentals: [H, 3, 3] (pixels); depth0, depth1: [H, W] depth maps; K0, K1: [3, 3];
      T_0to1: [4, 4]; step, rel_depth_tol: see `dense_correspondences`.

    Returns:
      [H] float64 pixels; +inf when no dense correspondence survives or none is finite.
    """
    d0, d1 = dense_correspondences(depth0, K0, K1, T_0to1, depth1=depth1, step=step,
                                   rel_depth_tol=rel_depth_tol)
    return mean_dense_residual(sampson, fundamentals, d0, d1)

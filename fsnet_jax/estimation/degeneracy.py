"""Configurations where a two-view model is not determined by its correspondences.

- All points identical or exactly collinear in one image (checked before sampling).
- The model's inliers near one line in either image (within a few threshold_px): a line of
  points constrains neither E nor F beyond the line's own correspondence.
- F only: the inliers related by one homography (a plane, or a camera that only rotates), all but
  a few: F = [e1]x H leaves the epipole free, and the few off the plane (often chance matches)
  are all that fixes it. E is determined by a plane (up to the plane's two-fold ambiguity, which
  cheirality resolves), so calibrated estimation is the remedy.
"""

from __future__ import annotations

import cv2
import numpy as np

# Inliers whose root-mean-square distance to their principal line is below this many
# threshold_px lie on a line.
COLLINEAR_RMS = 2.0
# F's inliers are planar when a homography (RANSAC, within PLANE_TAU threshold_px) leaves fewer
# than max(PLANE_OFF_MIN, PLANE_OFF_SHARE of them) off the plane (5 threshold_px: the transfer
# error of 1 px noise in both images exceeds 3 px for 10 % of the points, 5 px for 0.2 %).
PLANE_TAU = 5.0
PLANE_OFF_MIN = 3
PLANE_OFF_SHARE = 0.1


def point_degeneracy(x: np.ndarray) -> str | None:
    """Why the points of one image ([M, 2] pixels) cannot support a model, or None."""
    c = x - x.mean(axis=0)
    ev = np.linalg.eigvalsh(c.T @ c / len(x))
    scale = max(1.0, float(np.abs(x).max()))
    if ev[1] <= (1e-9 * scale) ** 2:
        return "all points identical"
    if ev[0] <= 1e-12 * ev[1]:
        return "all points collinear"
    return None


def line_spread_px(x: np.ndarray) -> float:
    """Root-mean-square distance (pixels) of [K, 2] points to their least-squares line."""
    c = x - x.mean(axis=0)
    return float(np.sqrt(max(np.linalg.eigvalsh(c.T @ c / len(x))[0], 0.0)))


def inlier_degeneracy(kind: str, x0: np.ndarray, x1: np.ndarray,
                      threshold_px: float) -> str | None:
    """Why a model's inliers ([K, 2] pixels in each image) do not determine it, or None."""
    for view, x in ((0, x0), (1, x1)):
        if len(x) >= 2 and line_spread_px(x) < COLLINEAR_RMS * threshold_px:
            return (f"degenerate: the inliers lie on a line in image {view} (the model is not "
                    "determined)")
    if kind == "F" and len(x0) >= 8:
        H, mask = cv2.findHomography(x0.astype(np.float64), x1.astype(np.float64), cv2.RANSAC,
                                     PLANE_TAU * threshold_px, maxIters=2000, confidence=0.999)
        if H is not None and mask is not None:
            off = len(x0) - int(mask.sum())
            if off < max(PLANE_OFF_MIN, PLANE_OFF_SHARE * len(x0)):
                return (f"degenerate: the inliers fit one homography (a plane or a pure rotation; "
                        f"{off} of {len(x0)} off it): F is not determined (estimate E with "
                        "intrinsics instead)")
    return None

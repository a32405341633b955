"""What every analysis shares: its settings (`AnalysisConfig`), the pose errors of a selection
and of a pool, and the atomic PNG writer."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.atomic_io import atomic_path


@dataclasses.dataclass(frozen=True)
class AnalysisConfig:
    """Settings of the analyses.

    Attributes:
      good_deg: a model is good below this max(e_R, e_t), degrees (the paper: 10).
      homography_threshold_px: `cv2.findHomography` RANSAC reprojection threshold, pixels.
      degeneracy_ratio: a selection is degenerate when at least this fraction of its inliers are
        homography inliers (or when it has fewer than 5 inliers: 4 points fit any homography).
      dense_step: grid step of the dense ground-truth correspondences, pixels.
      rel_depth_tol: depth-consistency tolerance of the dense correspondences.
      sweep_ks: candidate-filter sizes; None = 1, 2, 3, 5, 10, 20, 50, 100, 200, 500 up to the
        pool size, and the pool size.
      top: how many MAGSAC++ hypotheses the top-k analysis looks at (the paper: 5).
      mode_spread_deg: multimodal when max - min pairwise distance exceeds this, degrees.
    """

    good_deg: float = 10.0
    homography_threshold_px: float = 3.0
    degeneracy_ratio: float = 0.8
    dense_step: int = 8
    rel_depth_tol: float = 0.2
    sweep_ks: tuple[int, ...] | None = None
    top: int = 5
    mode_spread_deg: float = 10.0


def selection_max_error(err_R: float | None, err_t: float | None) -> float | None:
    """max(e_R, e_t) of a selection, degrees; None when either is unknown (no ground truth)."""
    if err_R is None or err_t is None:
        return None
    return float(max(err_R, err_t))


def pool_max_errors(pool: dict[str, Any]) -> np.ndarray | None:
    """[H] max(e_R, e_t) of every hypothesis of a pool, degrees; None without ground truth."""
    if "err_R" not in pool or "err_t" not in pool:
        return None
    return np.maximum(np.asarray(pool["err_R"], float), np.asarray(pool["err_t"], float))


def save_plot(draw: Callable, path: str | Path, size: tuple[float, float]) -> None:
    """Calls `draw(fig, ax)` on a new figure of `size` inches and writes it to `path` as a PNG,
    atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=size)
    try:
        draw(fig, ax)
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=120, format="png")
    finally:
        plt.close(fig)


"""The failure analysis (paper Fig. 2): for each method, whether a pair's selection is good, a
pre-scoring failure, a degeneracy (one homography explains its inliers) or a scoring failure."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fsnet_jax.evaluation.analyses.common import (
    AnalysisConfig,
    pool_max_errors,
    save_plot,
    selection_max_error,
)
from fsnet_jax.evaluation.methods import PairContext
from fsnet_jax.evaluation.tables import display_name

FAILURE_CATEGORIES = ("selected_good", "pre_scoring_failure", "degeneracy", "scoring_failure")


def is_degenerate(kpts0: np.ndarray, kpts1: np.ndarray, inliers: np.ndarray,
                  threshold_px: float = 3.0, ratio: float = 0.8) -> bool:
    """Whether the inliers of a model are explained by a homography.

    Args:
      kpts0, kpts1: [M, 2] correspondences, pixels; inliers: [M] bool of the model's inliers.
      threshold_px: homography RANSAC threshold, pixels; ratio: fraction of inliers it must keep.
    """
    idx = np.flatnonzero(inliers)
    if len(idx) < 5:
        return True
    _, mask = cv2.findHomography(kpts0[idx].astype(np.float32), kpts1[idx].astype(np.float32),
                                 cv2.RANSAC, float(threshold_px), maxIters=2000, confidence=0.999)
    if mask is None:
        return False
    return float(mask.ravel().astype(bool).mean()) >= ratio


def failure_hook(config: AnalysisConfig) -> Callable:
    """Per pair: {method: failure category} (None without ground truth)."""

    def hook(ctx: PairContext, selections: dict, ref) -> dict | None:
        errors = pool_max_errors(ctx.pool)
        if errors is None:
            return None
        good_in_pool = bool(len(errors) and np.min(errors) < config.good_deg)
        kpts0 = np.asarray(ctx.pool["keypoints0"], float)
        kpts1 = np.asarray(ctx.pool["keypoints1"], float)
        out = {}
        for method, sel in selections.items():
            err = selection_max_error(sel.err_R, sel.err_t)
            if err is not None and err < config.good_deg:
                out[method] = "selected_good"
            elif not good_in_pool:
                out[method] = "pre_scoring_failure"
            elif is_degenerate(kpts0, kpts1, sel.inliers, config.homography_threshold_px,
                               config.degeneracy_ratio):
                out[method] = "degeneracy"
            else:
                out[method] = "scoring_failure"
        return out

    return hook


def summarise_failure(records: Sequence[dict], methods: Sequence[str]) -> dict[str, Any]:
    """{method: {category: {'pairs', 'percent'}}} over the pairs with ground truth."""
    out: dict[str, Any] = {}
    for m in methods:
        cats = [r["analyses"]["failure"][m] for r in records
                if m in r.get("analyses", {}).get("failure", {})]
        n = len(cats)
        out[m] = {c: {"pairs": cats.count(c), "percent": 100.0 * cats.count(c) / n if n else 0.0}
                  for c in FAILURE_CATEGORIES}
        out[m]["pairs"] = n
    return out


def plot_failure(summary: dict, path: str | Path, kind: str = "fundamental") -> None:
    """Stacked bars: the share of each failure category per method."""
    methods = list(summary)
    colours = {"selected_good": "#4c9a2a", "pre_scoring_failure": "#9e9e9e",
               "degeneracy": "#e0a526", "scoring_failure": "#c2452d"}

    def draw(fig, ax):
        left = np.zeros(len(methods))
        for c in FAILURE_CATEGORIES:
            v = np.array([summary[m][c]["percent"] for m in methods])
            ax.barh(range(len(methods)), v, left=left, color=colours[c],
                    label=c.replace("_", " "))
            left += v
        ax.set_yticks(range(len(methods)), [display_name(m, kind) for m in methods])
        ax.invert_yaxis()
        ax.set_xlim(0, 100)
        ax.set_xlabel("% of pairs")
        ax.set_title("Where wrong solutions come from")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=4, fontsize=8)

    save_plot(draw, path, (8, 1.8 + 0.5 * len(methods)))


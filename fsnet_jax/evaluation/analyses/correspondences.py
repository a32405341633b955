"""mAA against the number of correspondences (paper Fig. 3), per method."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.evaluation.analyses.common import save_plot
from fsnet_jax.evaluation.tables import display_name
from fsnet_jax.metrics import mean_average_accuracy

CORRESPONDENCE_BINS = (0, 25, 50, 75, 100, 150, 200, 300, 500, 1000)


def summarise_correspondences(records: Sequence[dict], methods: Sequence[str],
                              bins: Sequence[int] = CORRESPONDENCE_BINS) -> dict[str, Any]:
    """{'bins': [label], 'pairs': [count], 'methods': {m: {mAA_R, mAA_t, mAA_max: [per bin]}}};
    empty bins are left out. Bin [a, b) holds a <= M < b; the last is open-ended."""
    edges = list(bins) + [np.inf]
    labels, counts, masks = [], [], []
    m_all = np.array([r["num_correspondences"] for r in records], dtype=float)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        mask = (m_all >= lo) & (m_all < hi)
        if mask.any():
            labels.append(f"{lo}-{'inf' if np.isinf(hi) else int(hi) - 1}")
            counts.append(int(mask.sum()))
            masks.append(mask)
    out: dict[str, Any] = {"bins": labels, "pairs": counts, "methods": {}}
    for method in methods:
        eR = np.array([np.nan if r["methods"][method]["err_R"] is None
                       else r["methods"][method]["err_R"] for r in records], float)
        et = np.array([np.nan if r["methods"][method]["err_t"] is None
                       else r["methods"][method]["err_t"] for r in records], float)
        has_gt = np.isfinite(eR) | np.isfinite(et)
        series = {"mAA_R": [], "mAA_t": [], "mAA_max": []}
        for mask in masks:
            sel = mask & has_gt
            series["mAA_R"].append(mean_average_accuracy(eR[sel]))
            series["mAA_t"].append(mean_average_accuracy(et[sel]))
            series["mAA_max"].append(mean_average_accuracy(np.maximum(eR[sel], et[sel])))
        out["methods"][method] = series
    return out


def plot_correspondences(summary: dict, path: str | Path, kind: str = "fundamental") -> None:
    """Lines: mAA@10 of max(e_R, e_t) per correspondence bin and method; bars: pairs per bin."""

    def draw(fig, ax):
        x = np.arange(len(summary["bins"]))
        twin = ax.twinx()
        twin.bar(x, summary["pairs"], color="#dddddd", zorder=0)
        twin.set_ylabel("pairs")
        ax.set_zorder(twin.get_zorder() + 1)
        ax.patch.set_visible(False)
        for m, series in summary["methods"].items():
            ax.plot(x, series["mAA_max"], marker="o", label=display_name(m, kind))
        ax.set_xticks(x, summary["bins"], rotation=30)
        ax.set_xlabel("number of correspondences")
        ax.set_ylabel("mAA@10, max(R, t)")
        ax.set_ylim(0, 1)
        ax.set_title("mAA against the number of correspondences")
        ax.legend(fontsize=8)

    save_plot(draw, path, (7, 4))


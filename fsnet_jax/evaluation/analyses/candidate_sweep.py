"""The candidate-filter sweep (appendix figure): mAA as k goes from 1 (MAGSAC++) to the pool size
(FSNet alone)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.evaluation.analyses.common import AnalysisConfig, save_plot
from fsnet_jax.evaluation.methods import PairContext
from fsnet_jax.metrics import mean_average_accuracy


def sweep_sizes(pool_size: int, ks: Sequence[int] | None = None) -> list[int]:
    """The candidate-filter sizes k for a pool of `pool_size` hypotheses, ascending, from 1 to the
    pool size (explicit `ks` are clipped to it)."""
    if pool_size < 1:
        return []
    base = ks if ks is not None else (1, 2, 3, 5, 10, 20, 50, 100, 200, 500)
    sizes = {min(max(1, int(k)), pool_size) for k in base}
    if ks is None:
        sizes.add(pool_size)
    return sorted(sizes)


def candidate_sweep_hook(config: AnalysisConfig) -> Callable:
    """Per pair: {'k': [...], 'err_R': [...], 'err_t': [...]}; the largest k means the whole
    pool (FSNet alone)."""

    def hook(ctx: PairContext, selections: dict, ref) -> dict | None:
        if ctx.fsnet is None:
            return None
        if ctx.num_hypotheses == 0:
            # An empty pool fails for every k (k = 0 stands for "whatever k").
            sel = ctx.run("magsac")
            return {"k": [0], "err_R": [sel.err_R], "err_t": [sel.err_t], "full_pool": [True]}
        ks = sweep_sizes(ctx.num_hypotheses, config.sweep_ks)
        out = {"k": [], "err_R": [], "err_t": [], "full_pool": []}
        for k in ks:
            sel = ctx.select_scores(ctx.candidate_scores(k))
            out["k"].append(int(k))
            out["err_R"].append(sel.err_R)
            out["err_t"].append(sel.err_t)
            out["full_pool"].append(k == ctx.num_hypotheses)
        return out

    return hook


def summarise_candidate_sweep(records: Sequence[dict], config: AnalysisConfig
                              ) -> dict[str, Any]:
    """{'k': [...], 'mAA_R', 'mAA_t', 'mAA_max': [...], 'pairs': [...]}. A pool smaller than k
    counts with its whole pool (k clipped), so every k covers the same pairs."""
    rows = [r["analyses"]["candidate_sweep"] for r in records
            if "candidate_sweep" in r.get("analyses", {})]
    if not rows:
        return {}
    max_pool = max(max(row["k"]) for row in rows)
    ks = sweep_sizes(max_pool, config.sweep_ks)
    out: dict[str, Any] = {"k": ks, "mAA_R": [], "mAA_t": [], "mAA_max": [], "pairs": []}
    for k in ks:
        eR, et = [], []
        for row in rows:
            # The largest swept k not above this one (k beyond the pool = the whole pool).
            j = max(i for i, kk in enumerate(row["k"]) if kk <= k)
            eR.append(np.nan if row["err_R"][j] is None else row["err_R"][j])
            et.append(np.nan if row["err_t"][j] is None else row["err_t"][j])
        eR, et = np.array(eR, float), np.array(et, float)
        out["mAA_R"].append(mean_average_accuracy(eR))
        out["mAA_t"].append(mean_average_accuracy(et))
        out["mAA_max"].append(mean_average_accuracy(np.maximum(eR, et)))
        out["pairs"].append(len(rows))
    return out


def plot_candidate_sweep(summary: dict, path: str | Path,
                         reference: dict[str, dict] | None = None) -> None:
    """mAA against k (log axis); MAGSAC++ (x) and FSNet (triangle) as references when given."""

    def draw(fig, ax):
        ks = summary["k"]
        for key, label, colour in (("mAA_R", "R", "C0"), ("mAA_t", "t", "C1"),
                                   ("mAA_max", "max(R, t)", "C2")):
            ax.plot(ks, summary[key], marker=".", color=colour, label=f"candidate filter, {label}")
            if reference:
                if "magsac" in reference:
                    ax.scatter([ks[0]], [reference["magsac"][key]], marker="x", color=colour,
                               s=60, zorder=3)
                if "fsnet" in reference:
                    ax.scatter([ks[-1]], [reference["fsnet"][key]], marker="^", color=colour,
                               s=60, zorder=3)
        ax.set_xscale("log")
        ax.set_xlabel("k: MAGSAC++ candidates scored by FSNet")
        ax.set_ylabel("mAA@10")
        ax.set_title("Candidate filter: from MAGSAC++ (k = 1) to FSNet (whole pool)")
        ax.legend(fontsize=8)

    save_plot(draw, path, (7, 4))


"""The oracle analysis (paper Table 1): selecting by each ground-truth error criterion (the pose
error, and SED, RE1 and the epipolar distance over dense correspondences), next to MAGSAC++."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.data.pair import load_depth
from fsnet_jax.evaluation.analyses.common import AnalysisConfig, pool_max_errors, save_plot
from fsnet_jax.evaluation.methods import PairContext
from fsnet_jax.evaluation.tables import metrics_from_errors
from fsnet_jax.geometry.dense_correspondences import dense_correspondences, mean_dense_residual
from fsnet_jax.geometry.residuals import epipolar, sampson, symmetric_epipolar
from fsnet_jax.selection import FAILED_ERROR_DEG

ORACLE_CRITERIA = ("gt_pose", "sed", "re1", "epipolar", "magsac")
ORACLE_TITLES = {"gt_pose": "GT pose error", "sed": "SED", "re1": "RE1",
                 "epipolar": "Epi. distance", "magsac": "MAGSAC++"}


def dense_criteria(pool: dict[str, Any], record, step: int = 8,
                   rel_depth_tol: float = 0.2) -> dict[str, np.ndarray] | None:
    """Mean SED, Sampson (RE1) and epipolar distance of each hypothesis over dense GT points.

    Args:
      pool: the pair's pool (hypotheses `fundamentals`, pixels).
      record: its `PairRecord` with depth paths, K and T_0to1.

    Returns:
      {'sed', 're1', 'epipolar': [H] pixels (+inf where undefined)}, or None without depth or
      without a single dense correspondence.
    """
    if record is None or record.depth0_path is None:
        return None
    depth0 = load_depth(record.depth0_path)
    depth1 = load_depth(record.depth1_path) if record.depth1_path else None
    d0, d1 = dense_correspondences(depth0, record.K0, record.K1, record.T_0to1, depth1=depth1,
                                   step=step, rel_depth_tol=rel_depth_tol)
    fs = np.asarray(pool["fundamentals"], np.float32)
    if len(d0) == 0 or len(fs) == 0:
        return None
    return {name: mean_dense_residual(fn, fs, d0, d1)
            for name, fn in (("sed", symmetric_epipolar), ("re1", sampson), ("epipolar", epipolar))}


def oracle_hook(config: AnalysisConfig) -> Callable:
    """Per pair: {criterion: {'err_R', 'err_t'}} of the selection each criterion makes."""

    def hook(ctx: PairContext, selections: dict, ref) -> dict | None:
        pool = ctx.pool
        errors = pool_max_errors(pool)
        if errors is None:
            return None
        if ctx.num_hypotheses == 0:
            # Nothing to select: every criterion fails, as every method does on this pair.
            failed = {"err_R": FAILED_ERROR_DEG, "err_t": FAILED_ERROR_DEG, "index": -1}
            return {c: dict(failed) for c in ORACLE_CRITERIA}
        criteria = {"gt_pose": errors}
        dense = dense_criteria(pool, getattr(ref, "record", None), config.dense_step,
                               config.rel_depth_tol)
        if dense is not None:
            criteria.update(dense)
        elif "re1" in pool and np.isfinite(np.asarray(pool["re1"])).any():
            criteria["re1"] = np.asarray(pool["re1"], float)
        out = {}
        for name, values in criteria.items():
            sel = ctx.select_scores(-np.asarray(values, float))
            out[name] = {"err_R": sel.err_R, "err_t": sel.err_t, "index": sel.index}
        sel = ctx.select_scores(ctx.magsac_scores())
        out["magsac"] = {"err_R": sel.err_R, "err_t": sel.err_t, "index": sel.index}
        return out

    return hook


def summarise_oracle(records: Sequence[dict]) -> dict[str, Any]:
    """{criterion: {mAA_R, mAA_t, mAA_max, median_R, median_t, pairs}} over all pairs."""
    out = {}
    for c in ORACLE_CRITERIA:
        rows = [(r["analyses"]["oracle"][c]["err_R"], r["analyses"]["oracle"][c]["err_t"],
                 r["num_correspondences"]) for r in records
                if c in r.get("analyses", {}).get("oracle", {})]
        if rows:
            eR, et, m = (np.array(v, float) for v in zip(*rows, strict=True))
            out[c] = metrics_from_errors(eR, et, m)["all"]
    return out


def plot_oracle(summary: dict, path: str | Path) -> None:
    """Bars: mAA of R and t for each selection criterion."""
    names = list(summary)

    def draw(fig, ax):
        x = np.arange(len(names))
        for off, key, label in ((-0.2, "mAA_R", "R"), (0.2, "mAA_t", "t")):
            ax.bar(x + off, [summary[n][key] for n in names], width=0.4, label=label)
        ax.set_xticks(x, [ORACLE_TITLES.get(n, n) for n in names])
        ax.set_ylim(0, 1)
        ax.set_ylabel("mAA@10")
        ax.set_title("Selecting by each error criterion (oracles)")
        ax.legend()

    save_plot(draw, path, (7, 4))


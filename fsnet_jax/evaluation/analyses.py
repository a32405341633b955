"""The paper's analyses of hypothesis scoring, each a per-pair hook, a summary and a PNG plot.

- `failure` (paper Fig. 2): for each method, the pairs where it selected a good model (max(e_R,
  e_t) < 10 deg), a pre-scoring failure (no hypothesis of the pool under 10 deg), a degeneracy
  (most inliers of the selected model are explained by one homography, `cv2.findHomography`), or a
  scoring failure (a good hypothesis was in the pool but scored lower).
- `oracle` (paper Table 1): select by each error criterion computed with ground truth: the pose
  error itself, and SED, RE1 (Sampson) and the epipolar distance averaged over dense ground-truth
  correspondences (from depth), next to MAGSAC++; mAA of each.
- `correspondences` (paper Fig. 3): mAA per bin of the number of correspondences, per method.
- `candidate_sweep` (appendix Fig.): the candidate filter's mAA as k goes from 1 (MAGSAC++) to
  the pool size (FSNet alone).
- `top5` (appendix table): whether MAGSAC++'s top 5 hypotheses are unimodal or multimodal (the
  spread between the smallest and largest pairwise pose distance is at most / above 10 deg), and
  which of FSNet (choosing among the 5) and MAGSAC++ (its top 1) picks better.

A hook runs while the pair's pool is loaded: `hook(ctx, selections, ref) -> dict | None` (`None`
when the pair lacks what the analysis needs). `summarise(records, ...)` reduces the hooks'
results of all pairs; `plot(summary, path)` writes the PNG atomically.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fsnet_jax.atomic_io import atomic_path
from fsnet_jax.data.pair import load_depth
from fsnet_jax.evaluation.methods import PairContext, top_k
from fsnet_jax.evaluation.tables import display_name, metrics_from_errors
from fsnet_jax.geometry.dense_correspondences import dense_correspondences, mean_dense_residual
from fsnet_jax.geometry.residuals import epipolar, sampson, symmetric_epipolar
from fsnet_jax.geometry.two_view import (
    essential_from_fundamental,
    pose_from_essential_and_matches,
    rotation_error_deg,
    translation_error_deg,
)
from fsnet_jax.metrics import mean_average_accuracy
from fsnet_jax.selection import FAILED_ERROR_DEG

ANALYSIS_NAMES = ("failure", "oracle", "correspondences", "candidate_sweep", "top5")
NEEDS_FSNET = frozenset({"candidate_sweep", "top5"})
FAILURE_CATEGORIES = ("selected_good", "pre_scoring_failure", "degeneracy", "scoring_failure")
ORACLE_CRITERIA = ("gt_pose", "sed", "re1", "epipolar", "magsac")
ORACLE_TITLES = {"gt_pose": "GT pose error", "sed": "SED", "re1": "RE1",
                 "epipolar": "Epi. distance", "magsac": "MAGSAC++"}
CORRESPONDENCE_BINS = (0, 25, 50, 75, 100, 150, 200, 300, 500, 1000)
UNIMODAL = ("fsnet_better", "magsac_better", "same")
MULTIMODAL = ("fsnet_only_good", "magsac_only_good", "both_good", "both_bad")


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


def _pose_error(err_R, err_t) -> float | None:
    if err_R is None or err_t is None:
        return None
    return float(max(err_R, err_t))


def _pool_errors(pool: dict[str, Any]) -> np.ndarray | None:
    if "err_R" not in pool or "err_t" not in pool:
        return None
    return np.maximum(np.asarray(pool["err_R"], float), np.asarray(pool["err_t"], float))


# Failure analysis ------------------------------------------------------------------------------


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
        errors = _pool_errors(ctx.pool)
        if errors is None:
            return None
        good_in_pool = bool(len(errors) and np.min(errors) < config.good_deg)
        kpts0 = np.asarray(ctx.pool["keypoints0"], float)
        kpts1 = np.asarray(ctx.pool["keypoints1"], float)
        out = {}
        for method, sel in selections.items():
            err = _pose_error(sel.err_R, sel.err_t)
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

    _save_plot(draw, path, (8, 1.8 + 0.5 * len(methods)))


# Oracle error criteria -------------------------------------------------------------------------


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
        errors = _pool_errors(pool)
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

    _save_plot(draw, path, (7, 4))


# mAA against the number of correspondences -----------------------------------------------------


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

    _save_plot(draw, path, (7, 4))


# Candidate-filter sweep ------------------------------------------------------------------------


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

    _save_plot(draw, path, (7, 4))


# Top-5 unimodal / multimodal -------------------------------------------------------------------


def hypothesis_poses(pool: dict[str, Any], indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R [k, 3, 3], t [k, 3]) of pool hypotheses, decomposed with the cheirality test on the
    pair's correspondences (as the pool's errors were)."""
    K0, K1 = np.asarray(pool["K0"], float), np.asarray(pool["K1"], float)
    E = essential_from_fundamental(np.asarray(pool["fundamentals"], float)[indices], K0, K1)
    return pose_from_essential_and_matches(E, pool["keypoints0"], pool["keypoints1"], K0, K1)


def pairwise_pose_distances(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """max(rotation angle, translation angle) between every two poses, degrees, [k*(k-1)/2]."""

    i, j = np.triu_indices(len(R), k=1)
    return np.maximum(np.asarray(rotation_error_deg(R[i], R[j])),
                      np.asarray(translation_error_deg(t[i], t[j])))


def top5_hook(config: AnalysisConfig) -> Callable:
    """Per pair: {'mode': 'unimodal' | 'multimodal', 'category', 'spread_deg', 'fsnet_index',
    'magsac_index', 'fsnet_error', 'magsac_error'} (hypothesis errors, before refinement)."""

    def hook(ctx: PairContext, selections: dict, ref) -> dict | None:
        errors = _pool_errors(ctx.pool)
        if ctx.fsnet is None or errors is None or ctx.num_hypotheses < 2:
            return None
        top = top_k(ctx.magsac_scores(), min(config.top, ctx.num_hypotheses))
        R, t = hypothesis_poses(ctx.pool, top)
        d = pairwise_pose_distances(R, t)
        spread = float(d.max() - d.min())
        fsnet_scores = ctx.fsnet_scores(top)[top]
        fsnet_index = int(top[int(np.argmax(np.where(np.isfinite(fsnet_scores), fsnet_scores,
                                                       -np.inf)))])
        magsac_index = int(top[0])
        ef, em = float(errors[fsnet_index]), float(errors[magsac_index])
        if spread <= config.mode_spread_deg:
            mode = "unimodal"
            category = ("same" if fsnet_index == magsac_index or ef == em
                        else "fsnet_better" if ef < em else "magsac_better")
        else:
            mode = "multimodal"
            good_f, good_m = ef < config.good_deg, em < config.good_deg
            category = ("both_good" if good_f and good_m else "fsnet_only_good" if good_f
                        else "magsac_only_good" if good_m else "both_bad")
        return {"mode": mode, "category": category, "spread_deg": spread,
                "fsnet_index": fsnet_index, "magsac_index": magsac_index,
                "fsnet_error": ef, "magsac_error": em}

    return hook


def summarise_top5(records: Sequence[dict]) -> dict[str, Any]:
    """{'pairs', 'unimodal': {'percent', category: percent within unimodal}, 'multimodal': ...}."""
    rows = [r["analyses"]["top5"] for r in records if "top5" in r.get("analyses", {})]
    n = len(rows)
    out: dict[str, Any] = {"pairs": n}
    for mode, cats in (("unimodal", UNIMODAL), ("multimodal", MULTIMODAL)):
        in_mode = [row["category"] for row in rows if row["mode"] == mode]
        k = len(in_mode)
        out[mode] = {"pairs": k, "percent": 100.0 * k / n if n else 0.0}
        for c in cats:
            out[mode][c] = 100.0 * in_mode.count(c) / k if k else 0.0
    return out


def plot_top5(summary: dict, path: str | Path) -> None:
    """Two bar groups: who picks better among unimodal and multimodal top-5 sets."""

    def draw(fig, ax):
        labels, values, colours = [], [], []
        for mode, cats, colour in (("unimodal", UNIMODAL, "C0"), ("multimodal", MULTIMODAL,
                                                                    "C1")):
            for c in cats:
                labels.append(f"{mode[:3]}: {c.replace('_', ' ')}")
                values.append(summary[mode][c])
                colours.append(colour)
        ax.bar(range(len(values)), values, color=colours)
        ax.set_xticks(range(len(values)), labels, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel("% of pairs in the mode")
        ax.set_ylim(0, 100)
        ax.set_title(f"MAGSAC++ top 5: unimodal {summary['unimodal']['percent']:.1f}%, "
                     f"multimodal {summary['multimodal']['percent']:.1f}%")

    _save_plot(draw, path, (8, 4.5))


# Plumbing --------------------------------------------------------------------------------------


def _save_plot(draw: Callable, path: str | Path, size: tuple[float, float]) -> None:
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


def hooks_for(names: Sequence[str], config: AnalysisConfig) -> dict[str, Callable]:
    """The per-pair hooks of the requested analyses (`correspondences` needs none)."""
    factories = {"failure": failure_hook, "oracle": oracle_hook,
                 "candidate_sweep": candidate_sweep_hook, "top5": top5_hook}
    return {n: factories[n](config) for n in names if n in factories}


def run_summaries(names: Sequence[str], records: Sequence[dict], methods: Sequence[str],
                  method_summary: dict, config: AnalysisConfig, kind: str,
                  plot_prefix: str | Path | None) -> dict[str, Any]:
    """Summaries of the requested analyses and their plots `<plot_prefix>_<name>.png`.

    Returns:
      {name: summary dict with 'plot' (the PNG path, or None when there was nothing to plot)}.
    """
    out: dict[str, Any] = {}
    for name in names:
        if name == "failure":
            summary = summarise_failure(records, methods)
            plotter = functools.partial(plot_failure, kind=kind)
        elif name == "oracle":
            summary = summarise_oracle(records)
            plotter = plot_oracle
        elif name == "correspondences":
            summary = summarise_correspondences(records, methods)
            plotter = functools.partial(plot_correspondences, kind=kind)
        elif name == "candidate_sweep":
            summary = summarise_candidate_sweep(records, config)
            reference = {m: method_summary[m]["all"] for m in ("magsac", "fsnet")
                         if m in method_summary}
            plotter = functools.partial(plot_candidate_sweep, reference=reference)
        else:
            summary = summarise_top5(records)
            plotter = plot_top5
        has_data = bool(summary) and not (name == "top5" and summary["pairs"] == 0) and not (
            name == "correspondences" and not summary["bins"]) and not (
            name == "failure" and all(v["pairs"] == 0 for v in summary.values()))
        path = None
        if plot_prefix is not None and has_data:
            path = f"{plot_prefix}_{name}.png"
            plotter(summary, path)
        out[name] = dict(summary, plot=path) if isinstance(summary, dict) else summary
    return out


def format_summaries(analyses: dict[str, Any], kind: str = "fundamental") -> str:
    """A few lines per analysis for the terminal."""
    lines = []
    for name, s in analyses.items():
        if name == "failure":
            lines.append("Failure analysis (% of pairs: good / pre-scoring / degeneracy / "
                         "scoring):")
            for m, v in s.items():
                if m == "plot":
                    continue
                lines.append(f"  {display_name(m, kind):22s} " + " / ".join(
                    f"{v[c]['percent']:5.1f}" for c in FAILURE_CATEGORIES))
        elif name == "oracle":
            lines.append("Oracle error criteria (mAA@10 R / t / max):")
            for c, v in s.items():
                if c != "plot":
                    lines.append(f"  {ORACLE_TITLES.get(c, c):22s} {v['mAA_R']:.2f} / "
                                 f"{v['mAA_t']:.2f} / {v['mAA_max']:.2f}  ({v['pairs']} pairs)")
        elif name == "correspondences":
            lines.append("mAA@10 max(R, t) per number of correspondences:")
            lines.append("  " + " " * 22 + " ".join(f"{b:>8s}" for b in s["bins"]))
            lines.append("  " + "pairs".ljust(22) + " ".join(f"{c:8d}" for c in s["pairs"]))
            for m, series in s["methods"].items():
                lines.append(f"  {display_name(m, kind):22s}" + " ".join(
                    f"{v:8.2f}" for v in series["mAA_max"]))
        elif name == "candidate_sweep" and s.get("k"):
            lines.append("Candidate-filter sweep (k: mAA@10 max(R, t)):")
            lines.append("  " + ", ".join(f"{k}: {v:.2f}" for k, v in zip(s["k"], s["mAA_max"],
                                                                          strict=True)))
        elif name == "top5" and s.get("pairs"):
            u, mm = s["unimodal"], s["multimodal"]
            lines.append(f"Top-5 MAGSAC++ hypotheses: unimodal {u['percent']:.1f}% (FSNet better "
                         f"{u['fsnet_better']:.1f}%, MAGSAC++ better {u['magsac_better']:.1f}%, "
                         f"same {u['same']:.1f}%)")
            lines.append(f"  multimodal {mm['percent']:.1f}% (only FSNet good "
                         f"{mm['fsnet_only_good']:.1f}%, only MAGSAC++ good "
                         f"{mm['magsac_only_good']:.1f}%, both good {mm['both_good']:.1f}%, "
                         f"both bad {mm['both_bad']:.1f}%)")
        else:
            lines.append(f"{name}: nothing to report (needs FSNet and ground truth)")
        if s.get("plot"):
            lines.append(f"  plot: {s['plot']}")
    return "\n".join(lines)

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
results of all pairs; `plot(summary, path)` writes the PNG atomically. One module per analysis;
this one runs them by name (`hooks_for`, `run_summaries`, `format_summaries`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from fsnet_jax.evaluation.analyses.candidate_sweep import (
    candidate_sweep_hook,
    plot_candidate_sweep,
    summarise_candidate_sweep,
    sweep_sizes,
)
from fsnet_jax.evaluation.analyses.common import AnalysisConfig
from fsnet_jax.evaluation.analyses.correspondences import (
    CORRESPONDENCE_BINS,
    plot_correspondences,
    summarise_correspondences,
)
from fsnet_jax.evaluation.analyses.failure import (
    FAILURE_CATEGORIES,
    failure_hook,
    is_degenerate,
    plot_failure,
    summarise_failure,
)
from fsnet_jax.evaluation.analyses.oracle import (
    ORACLE_CRITERIA,
    ORACLE_TITLES,
    dense_criteria,
    oracle_hook,
    plot_oracle,
    summarise_oracle,
)
from fsnet_jax.evaluation.analyses.top5 import (
    MULTIMODAL,
    UNIMODAL,
    hypothesis_poses,
    pairwise_pose_distances,
    plot_top5,
    summarise_top5,
    top5_hook,
)
from fsnet_jax.evaluation.tables import display_name

__all__ = [
    "ANALYSIS_NAMES", "CORRESPONDENCE_BINS", "FAILURE_CATEGORIES", "MULTIMODAL", "NEEDS_FSNET",
    "ORACLE_CRITERIA", "ORACLE_TITLES", "UNIMODAL", "AnalysisConfig", "candidate_sweep_hook",
    "dense_criteria", "failure_hook", "format_summaries", "hooks_for", "hypothesis_poses",
    "is_degenerate", "oracle_hook", "pairwise_pose_distances", "plot_candidate_sweep",
    "plot_correspondences", "plot_failure", "plot_oracle", "plot_top5", "run_summaries",
    "summarise_candidate_sweep", "summarise_correspondences", "summarise_failure",
    "summarise_oracle", "summarise_top5", "sweep_sizes", "top5_hook",
]

ANALYSIS_NAMES = ("failure", "oracle", "correspondences", "candidate_sweep", "top5")
NEEDS_FSNET = frozenset({"candidate_sweep", "top5"})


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

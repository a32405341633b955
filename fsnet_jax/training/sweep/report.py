"""The sweep's report: each run's held-out errors (`heldout_errors`), the per-cell metrics and
paired differences to the baseline (`build_report`), and report.{json,md,png}."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.atomic_io import write_json, write_npz
from fsnet_jax.errors import InputError
from fsnet_jax.metrics import (
    FAILURE_ERROR_DEG,
    SPLIT_METRICS,
    correspondence_splits,
    paired_difference,
    spearman,
    split_masks,
    split_metric,
)
from fsnet_jax.training.report import reported_pools
from fsnet_jax.training.sweep.plan import Run

# The paper's splits, and 0-25 first: where scoring without correspondences should win.
SPLITS = ("0-25", "0-100", "100-inf", "all")
METRICS = SPLIT_METRICS
HELDOUT_NAME = "heldout_errors.npz"


# ----------------------------------------------------------------------------------------------
# Held-out errors of one run.

def _rank_corr_hook(ctx, selections, ref) -> dict[str, float] | None:
    """Analysis hook: Spearman correlation of FSNet's selection cost and max(e_R, e_t) over the
    pair's hypotheses (the cost is -`PairContext.fsnet_scores`, the loss's selection cost)."""
    if "err_R" not in ctx.pool or not ctx.num_hypotheses:
        return None
    true_err = np.maximum(np.asarray(ctx.pool["err_R"], np.float64),
                          np.asarray(ctx.pool["err_t"], np.float64))
    return {"rank_corr": spearman(-ctx.fsnet_scores(), true_err)}


def heldout_errors(workdir: str | os.PathLike, chunk_size: int = 100,
                   scorer_cache: dict | None = None) -> dict[str, np.ndarray]:
    """Per held-out pair: the errors of the hypothesis the run's final model prefers.

    Reads WORKDIR/config.json (the held-out pools, the loss) and WORKDIR/model_last, and scores
    every pair of the run's test pools, or of its val pools where it has none
    (`config.data.max_val_pairs` limits only the validation during training), with
    `training.validation.held_out_errors`: the `fsnet` method of the evaluation runner,
    unrefined, ranking hypotheses with the loss's selection cost, as validation does.
    Cached in WORKDIR/heldout_errors.npz (recomputed when model_last is newer).

    Returns:
      {"pair": [P] pool file names, "err_R", "err_t": [P] degrees (180 for a pair the runner
       skipped: unreadable pool or image), "num_correspondences": [P], "rank_corr": [P] Spearman
       correlation of the selection cost and max(e_R, e_t) over the pool's hypotheses (NaN when
       undefined)}.
    """
    from fsnet_jax.checkpoint.io import load_checkpoint
    from fsnet_jax.scoring import FSNetScorer
    from fsnet_jax.training.input_pipeline import list_pools
    from fsnet_jax.training.losses import resolve_loss
    from fsnet_jax.training.validation import held_out_errors

    workdir = Path(workdir)
    cache = workdir / HELDOUT_NAME
    model = workdir / "model_last"
    if not model.exists():
        raise InputError(f"{workdir}: no model_last (the run has not finished)")
    if cache.is_file() and cache.stat().st_mtime >= max(p.stat().st_mtime
                                                       for p in model.rglob("*")):
        with np.load(cache) as z:
            return {k: z[k] for k in z.files}
    run = json.loads((workdir / "config.json").read_text())
    folders, split = reported_pools(run["data"])
    if not folders:
        raise InputError(f"{workdir}: the run has no config.data.test_pools or val_pools to "
                         "report on")
    spec = resolve_loss(run)
    model_config, variables = load_checkpoint(model)
    key = json.dumps(run["model"], sort_keys=True, default=str)
    if scorer_cache is not None and key in scorer_cache:
        scorer = scorer_cache[key]
        scorer.variables = variables
    else:
        scorer = FSNetScorer(model_config, variables, chunk_size=chunk_size)
        if scorer_cache is not None:
            scorer_cache[key] = scorer
    entries, _ = list_pools(folders, 1,
                            run["data"].get("image_root") or None)
    held = held_out_errors(scorer, entries, ("fsnet",), spec, refine=False,
                           hooks={"rank_corr": _rank_corr_hook})
    fsnet = held["errors"]["fsnet"]
    if len(fsnet["err_R"]) != len(held["pairs"]):
        raise InputError(f"{workdir}: some of the {split} have no ground-truth errors "
                         "(err_R / err_t); the sweep's report needs them on every pair")
    # Every run reports on the same pairs: one the runner skipped counts as a failed pair.
    row = {name: i for i, name in enumerate(held["pairs"])}
    eR = np.full(len(entries), FAILURE_ERROR_DEG)
    et = np.full(len(entries), FAILURE_ERROR_DEG)
    corr = np.full(len(entries), np.nan)
    for j, entry in enumerate(entries):
        i = row.get(str(entry.pool_file))
        if i is None:
            continue
        eR[j], et[j] = fsnet["err_R"][i], fsnet["err_t"][i]
        corr[j] = held["analyses"][i].get("rank_corr", {}).get("rank_corr", np.nan)
    # Real paths: the runs link one shared data folder, so their pairs compare equal.
    out = {"pair": np.asarray([os.path.realpath(e.pool_file) for e in entries]),
           "err_R": eR, "err_t": et,
           "num_correspondences": np.asarray([e.num_correspondences for e in entries], np.int64),
           "rank_corr": corr}
    write_npz(cache, **out)
    return out


def _stats(values: Sequence[float]) -> dict[str, Any]:
    v = np.asarray(values, np.float64)
    ok = v[np.isfinite(v)]
    return {"per_seed": [float(x) for x in v], "mean": float(ok.mean()) if ok.size else None,
            "std": float(ok.std(ddof=1)) if ok.size > 1 else None,
            "min": float(ok.min()) if ok.size else None,
            "max": float(ok.max()) if ok.size else None}


def build_report(runs: Sequence[Run], errors: dict[str, dict[str, np.ndarray]],
                 resamples: int = 2000) -> dict[str, Any]:
    """The sweep's report from each run's held-out errors (`heldout_errors`).

    Returns:
      {"baseline": the first cell's name,
       "cells": {cell: {"overrides", "runs": [{"name", "seed", "workdir"}],
                        "metrics": {split: {metric: {"per_seed", "mean", "std" (sample, over
                        seeds), "min", "max"}, "num_pairs"}},
                        "rank_corr": {"per_seed", "mean", ...} (mean over pairs of the
                        per-pair Spearman correlation of selection cost and true error)}},
       "paired": {cell: {split: {metric: paired_difference(...)}}} for every non-baseline cell,
       "splits", "metrics", "resamples"}. Metrics in [0, 1].
    """
    cells: dict[str, list[Run]] = {}
    for run in runs:
        cells.setdefault(run.cell, []).append(run)
    pairs = None
    for run in runs:
        names = [os.path.realpath(str(n)) for n in errors[run.name]["pair"]]
        if pairs is None:
            pairs = names
        elif names != pairs:
            raise InputError(f"{run.workdir}: its held-out pairs differ from "
                             f"{runs[0].workdir}'s; a sweep compares runs on the same pairs")
    first = errors[runs[0].name]
    masks = {"0-25": correspondence_splits(first["num_correspondences"])["0-25"],
             **split_masks(first["num_correspondences"])}

    def max_err(run: Run) -> np.ndarray:
        e = errors[run.name]
        return np.maximum(e["err_R"], e["err_t"])

    out_cells = {}
    for cell, cell_runs in cells.items():
        metrics = {}
        for split in SPLITS:
            m = masks[split]
            metrics[split] = {"num_pairs": int(m.sum())}
            for metric in METRICS:
                metrics[split][metric] = _stats([split_metric(metric, max_err(r)[m])
                                                 for r in cell_runs])
        corr = [float(np.nanmean(errors[r.name]["rank_corr"]))
                if np.isfinite(errors[r.name]["rank_corr"]).any() else float("nan")
                for r in cell_runs]
        out_cells[cell] = {"overrides": dict(cell_runs[0].cell_overrides),
                           "runs": [{"name": r.name, "seed": r.seed, "workdir": str(r.workdir)}
                                    for r in cell_runs],
                           "metrics": metrics, "rank_corr": _stats(corr)}
    baseline = runs[0].cell
    base_runs = {r.seed: r for r in cells[baseline]}
    paired = {}
    for cell, cell_runs in cells.items():
        if cell == baseline:
            continue
        common = [r for r in cell_runs if r.seed in base_runs]
        paired[cell] = {"seeds": [r.seed for r in common]}
        for split in SPLITS:
            m = masks[split]
            a = np.stack([max_err(r)[m] for r in common])
            b = np.stack([max_err(base_runs[r.seed])[m] for r in common])
            paired[cell][split] = {metric: paired_difference(a, b, metric, resamples)
                                   for metric in METRICS}
    return {"baseline": baseline, "splits": list(SPLITS), "metrics": list(METRICS),
            "resamples": int(resamples), "cells": out_cells, "paired": paired}


def _fmt(stats: dict[str, Any], scale: float = 100.0, digits: int = 1) -> str:
    if stats["mean"] is None:
        return "-"
    sd = f" ± {scale * stats['std']:.{digits}f}" if stats["std"] is not None else ""
    return f"{scale * stats['mean']:.{digits}f}{sd}"


def report_markdown(report: dict[str, Any]) -> str:
    """report.md: one table of cells (mean ± sd over seeds, in %), one of paired differences."""
    head = ["cell", "seeds"] + [f"{m} {s}" for s in SPLITS for m in METRICS] + ["rank corr"]
    unfinished = report.get("unfinished_runs")
    lines = ["# Sweep report", "",
             *([f"Partial: not finished (left out): {', '.join(unfinished)}.", ""]
               if unfinished else []),
             "Held-out mAA@10 and AUC@10 (LoFTR's definition) of max(e_R, e_t), in %, mean ± "
             f"sample sd over seeds; baseline `{report['baseline']}`. Rank corr: mean over pairs "
             "of the Spearman correlation of the selection cost with the true error.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for cell, c in report["cells"].items():
        row = [f"`{cell}`", str(len(c["runs"]))]
        row += [_fmt(c["metrics"][s][m]) for s in SPLITS for m in METRICS]
        row.append(_fmt(c["rank_corr"], 1.0, 2))
        lines.append("| " + " | ".join(row) + " |")
    counts = {s: next(iter(report["cells"].values()))["metrics"][s]["num_pairs"] for s in SPLITS}
    lines += ["", "Pairs per split: " + ", ".join(f"{s}: {n}" for s, n in counts.items()), ""]
    if report["paired"]:
        lines += [f"Paired difference to the baseline (points of %), 95 % paired-bootstrap "
                  f"interval ({report['resamples']} resamples of seeds and pairs together):", "",
                  "| cell | " + " | ".join(f"Δ{m} {s}" for s in SPLITS for m in METRICS) + " |",
                  "|" + "---|" * (1 + len(SPLITS) * len(METRICS))]
        for cell, p in report["paired"].items():
            row = [f"`{cell}`"]
            for s in SPLITS:
                for m in METRICS:
                    d = p[s][m]
                    row.append("-" if not np.isfinite(d["diff"]) else
                               f"{100 * d['diff']:+.1f} [{100 * d['lo']:+.1f}, "
                               f"{100 * d['hi']:+.1f}]")
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def plot_report(runs: Sequence[Run], out: Path) -> None:
    """report.png: validation mAA@10 against training steps, one line per run, a colour per
    cell, a line style per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fsnet_jax.atomic_io import atomic_path
    from fsnet_jax.training.metrics_log import read_metrics

    fig, ax = plt.subplots(figsize=(7, 4.5))
    cells = list(dict.fromkeys(r.cell for r in runs))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ["-", "--", ":", "-."]
    seeds = list(dict.fromkeys(r.seed for r in runs))
    for run in runs:
        rows = [r for r in read_metrics(run.workdir) if "val_maa" in r]
        if not rows:
            continue
        ax.plot([r["step"] for r in rows], [100 * r["val_maa"] for r in rows], marker=".",
                color=colours[cells.index(run.cell) % len(colours)],
                linestyle=styles[seeds.index(run.seed) % len(styles)],
                label=f"{run.cell} seed {run.seed}")
    ax.set_xlabel("training step")
    ax.set_ylabel("validation mAA@10 (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def write_report(root: Path, runs: Sequence[Run], resamples: int = 2000,
                 chunk_size: int = 100, unfinished: Sequence[str] = ()) -> dict[str, Any]:
    """Scores every run's held-out pairs and writes DIR/report.{json,md,png}; returns the
    report (with "unfinished_runs" when some runs of the sweep were left out)."""
    from fsnet_jax.atomic_io import atomic_path
    from fsnet_jax.training.metrics_log import jsonable

    scorers: dict = {}
    errors = {r.name: heldout_errors(r.workdir, chunk_size, scorers) for r in runs}
    report = build_report(runs, errors, resamples)
    if unfinished:
        report["unfinished_runs"] = list(unfinished)
    write_json(root / "report.json", jsonable(report))
    with atomic_path(root / "report.md") as tmp:
        Path(tmp).write_text(report_markdown(report))
    plot_report(runs, root / "report.png")
    return report


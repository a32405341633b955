"""The held-out selection report of a trained model: what a researcher needs to see whether FSNet
learned, and where it beats the correspondence-based scorers.

Per split of the test pairs by correspondence count (`REPORT_SPLITS`: 0-25, 26-100, 100-inf,
all) and per method (`REPORT_METHODS`), the mAA@10 and AUC@10 (LoFTR) of max(e_R, e_t) of the
hypothesis each method picks from the pair's pool (selection alone by default; `refine=True`
refines every method's pick on its inliers, the paper's protocol, and the report says
`refined`):
- `fsnet`, `fsnet_candidate_filter` (FSNet among MAGSAC++'s top k), `magsac`, `ransac`, `oracle`
  through the shared evaluation methods (`evaluation.methods`);
- `fsnet_corresp_filter`: FSNet on pairs with at most T correspondences, MAGSAC++ elsewhere, T
  chosen on the VALIDATION pairs among `CORRESP_THRESHOLDS` (never on the test pairs it is
  reported on);
- `random`: the expected value of a uniformly random pick (mAA exactly; AUC over
  `RANDOM_DRAWS` seeded draws, since AUC is not linear in the picks).
Beside them: the ceiling ladder (`ceiling_ladder`: a perfect "< X degrees" classifier picking
at random among a pool's hypotheses under X, X in `LADDER_DEG`; how good a scorer must be to
reach a score), the paired bootstrap of FSNet minus MAGSAC++ (and the correspondence filter
minus MAGSAC++) per split, the rank correlation of FSNet's selection cost with the true error
over each pool (mean over the split's pairs: does it rank, or only reject gross errors?) and
with RE1 (the mean Sampson error of the dense depth-derived matches, what the epipolar
attention can observe), the pick of smallest RE1 (`re1_oracle`: how far a scorer reading
lines perfectly would get; null where a pool has no RE1), and the model config's line
coverage.

JSON: {"splits": {split: {method: {"mAA_max", "auc10", "pairs"}}}, "paired": {split:
{"fsnet_minus_magsac": {"mean", "low", "high", "p_le_0"}, "fsnet_corresp_filter_minus_magsac":
...}}, "ceiling_ladder": {split: {"<10": {"mAA_max", "auc10"}, ...}}, "rank_correlation":
{split: mean Spearman}, "rank_correlation_re1": {split: mean Spearman of the cost with RE1},
"re1_oracle": {split: {"mAA_max", "auc10", "pairs"} or null}, "corresp_threshold":
{"value", "candidates", "val_mAA_max"}, "line_coverage": share or null, "refined": bool,
"test_pairs", "val_pairs", "skipped"}.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fsnet_jax.metrics import (
    FAILURE_ERROR_DEG,
    correspondence_splits,
    paired_difference,
    spearman,
    split_metric,
)

REPORT_SPLITS = ("0-25", "26-100", "100-inf", "all")
REPORT_METHODS = ("fsnet", "fsnet_corresp_filter", "fsnet_candidate_filter", "magsac", "ransac",
                  "random", "oracle")
# Methods run through `evaluation` on the test pairs (the others are derived from them).
EVALUATED_METHODS = ("fsnet", "fsnet_candidate_filter", "magsac", "ransac", "oracle")
LADDER_DEG = (10.0, 20.0, 40.0)
# Correspondence counts the correspondence filter's threshold is chosen among (inclusive).
CORRESP_THRESHOLDS = (0, 10, 25, 50, 100, 200, 500, 10**9)
RANDOM_DRAWS = 256
POOL_ERRORS_HOOK = "pool_max_errors"


def reported_pools(data: dict[str, Any]) -> tuple[list[str], str]:
    """The pool folders a run is reported on, and which split they are: the run's test pools
    (`config.data.test_pools`), else its val pools, which also chose its checkpoints and the
    correspondence filter's threshold.

    Args:
      data: the run's `config.data` (as in WORKDIR/config.json).

    Returns:
      (folders, "test_pools" | "val_pools"); ([], "val_pools") when the run has neither.
    """
    split = "test_pools" if data.get("test_pools") else "val_pools"
    return list(data.get(split) or ()), split


def pool_ranking(err_R: np.ndarray, err_t: np.ndarray, re1: np.ndarray | None = None,
                 cost: np.ndarray | None = None) -> dict[str, Any]:
    """How a scorer's cost ranks one pool, and what RE1 would pick there.

    Args:
      err_R, err_t: [H] the hypotheses' true errors, degrees (NaN: failed).
      re1: [H] their RE1 (mean Sampson error of the dense depth-derived matches, pixels; NaN:
        unknown, ranked last), or None.
      cost: [H] the scorer's selection cost (lower preferred; NaN ranked last), or None.
    Returns:
      {"max_err": [H] max(e_R, e_t) (FAILURE_ERROR_DEG where not finite), "rank_corr":
      Spearman of the cost with it (NaN without a cost or with fewer than 2 hypotheses)}; where
      RE1 is known for some hypothesis also "re1_pick" (the error of the smallest-RE1 one,
      degrees) and "rank_corr_re1" (Spearman of the cost with RE1).
    """
    e = np.maximum(np.asarray(err_R, np.float64), np.asarray(err_t, np.float64))
    e = np.where(np.isfinite(e), e, FAILURE_ERROR_DEG)
    ranked = cost is not None and e.size >= 2
    # Huge finite stand-ins keep the ranks defined with NaN ranked last.
    cost = np.nan_to_num(np.asarray(cost, np.float64), nan=1e12, posinf=1e12) if ranked else None
    out = {"max_err": e, "rank_corr": spearman(cost, e) if ranked else float("nan")}
    re1 = np.zeros(0) if re1 is None else np.asarray(re1, np.float64)
    if re1.size == e.size and np.isfinite(re1).any():
        re1 = np.where(np.isfinite(re1), re1, 1e12)
        out["re1_pick"] = float(e[np.argmin(re1)])
        out["rank_corr_re1"] = spearman(cost, re1) if ranked else float("nan")
    return out


def _pool_errors_hook(ctx, selections, ref) -> dict[str, Any] | None:
    """Analysis hook: `pool_ranking` of the pool by FSNet's selection cost (None without
    ground truth)."""
    if "err_R" not in ctx.pool:
        return None
    cost = -ctx.fsnet_scores() if ctx.fsnet is not None and ctx.num_hypotheses >= 2 else None
    return pool_ranking(ctx.pool["err_R"], ctx.pool["err_t"], ctx.pool.get("re1"), cost)


def _max_errors(held_out: dict[str, Any], method: str) -> np.ndarray:
    e = held_out["errors"][method]
    return np.maximum(np.asarray(e["err_R"], np.float64), np.asarray(e["err_t"], np.float64))


def corresp_filter_errors(num_correspondences: np.ndarray, fsnet_err: np.ndarray,
                          magsac_err: np.ndarray, threshold: int) -> np.ndarray:
    """[P] errors of the correspondence filter: FSNet's pick on pairs with at most `threshold`
    correspondences, MAGSAC++'s elsewhere (degrees)."""
    return np.where(np.asarray(num_correspondences) <= threshold, fsnet_err, magsac_err)


def choose_corresp_threshold(num_correspondences: np.ndarray, fsnet_err: np.ndarray,
                             magsac_err: np.ndarray,
                             candidates: Sequence[int] = CORRESP_THRESHOLDS
                             ) -> tuple[int, dict[str, float]]:
    """The candidate threshold with the best mAA@10 of `corresp_filter_errors` on these pairs
    (the validation pairs); ties go to the smaller threshold.

    Returns:
      (threshold, {str(candidate): its mAA@10}).
    """
    scores = {int(c): split_metric("maa@10", corresp_filter_errors(
        num_correspondences, fsnet_err, magsac_err, int(c))) for c in candidates}
    best = max(scores, key=lambda c: (scores[c], -c))
    return best, {str(c): v for c, v in scores.items()}


def expected_pick_metrics(pool_errors: Sequence[np.ndarray], below_deg: float | None = None,
                          draws: int = RANDOM_DRAWS, seed: int = 0) -> dict[str, float]:
    """mAA@10 and AUC@10 of a pick made uniformly at random from each pool, or (with
    `below_deg`) from its hypotheses under that error when it has any (a perfect "< X"
    classifier); mAA as its exact expectation, AUC as the mean over `draws` seeded draws.

    Args:
      pool_errors: per pair, [H] max(e_R, e_t) of its hypotheses, degrees.
    """
    if not pool_errors:
        return {"mAA_max": float("nan"), "auc10": float("nan")}
    eligible = []
    for e in pool_errors:
        e = np.asarray(e, np.float64)
        if e.size == 0:
            e = np.array([FAILURE_ERROR_DEG])
        if below_deg is not None and np.any(e < below_deg):
            e = e[e < below_deg]
        eligible.append(e)
    thr = np.arange(1, 11)
    maa = float(np.mean([(e[:, None] < thr).mean() for e in eligible]))
    rng = np.random.default_rng(seed)
    picks = np.stack([[e[rng.integers(len(e))] for e in eligible] for _ in range(int(draws))])
    auc = float(np.mean([split_metric("auc@10", row) for row in picks]))
    return {"mAA_max": maa, "auc10": auc}


def _finite_mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def _method_row(max_err: np.ndarray) -> dict[str, Any]:
    return {"mAA_max": split_metric("maa@10", max_err), "auc10": split_metric("auc@10", max_err),
            "pairs": int(max_err.size)}


def _paired(a: np.ndarray, b: np.ndarray, seed: int) -> dict[str, float]:
    d = paired_difference(a[None], b[None], "maa@10", seed=seed)
    return {"mean": d["diff"], "low": d["lo"], "high": d["hi"], "p_le_0": d["p_le_0"]}


def build_report(test: dict[str, Any], val: dict[str, Any] | None,
                 line_coverage: float | None = None, seed: int = 0,
                 refined: bool = False) -> dict[str, Any]:
    """The report (module docstring) from per-pair held-out errors.

    Args:
      test: `validation.held_out_errors` of the test pairs with `EVALUATED_METHODS` and the
        `POOL_ERRORS_HOOK` analysis.
      val: the same of the validation pairs with at least fsnet and magsac (the
        correspondence filter's threshold is chosen there); None: the paper's 100.
      line_coverage: the model config's line coverage, if measured.
      refined: whether `test` and `val` hold refined selections (recorded as `refined`).
    """
    ncorr = np.asarray(test["num_correspondences"])
    errors = {m: _max_errors(test, m) for m in EVALUATED_METHODS}
    if val is not None and len(val["pairs"]):
        threshold, val_scores = choose_corresp_threshold(
            np.asarray(val["num_correspondences"]), _max_errors(val, "fsnet"),
            _max_errors(val, "magsac"))
    else:
        threshold, val_scores = 100, {}
    errors["fsnet_corresp_filter"] = corresp_filter_errors(ncorr, errors["fsnet"],
                                                           errors["magsac"], threshold)
    hooked = [(a or {}).get(POOL_ERRORS_HOOK) or {} for a in test["analyses"]]
    pools = [h.get("max_err", np.zeros(0)) for h in hooked]
    corr = np.array([h.get("rank_corr", np.nan) for h in hooked], np.float64)
    corr_re1 = np.array([h.get("rank_corr_re1", np.nan) for h in hooked], np.float64)
    re1_pick = np.array([h.get("re1_pick", np.nan) for h in hooked], np.float64)
    masks = correspondence_splits(ncorr)
    splits, paired, ladder, rank, rank_re1, re1_oracle = {}, {}, {}, {}, {}, {}
    for split in REPORT_SPLITS:
        mask = masks[split]
        idx = np.flatnonzero(mask)
        rows = {m: _method_row(errors[m][mask]) for m in REPORT_METHODS if m in errors}
        split_pools = [pools[i] for i in idx]
        rows["random"] = {**expected_pick_metrics(split_pools, seed=seed), "pairs": int(mask.sum())}
        splits[split] = {m: rows[m] for m in REPORT_METHODS}
        ladder[split] = {f"<{x:g}": expected_pick_metrics(split_pools, x, seed=seed)
                         for x in LADDER_DEG}
        rank[split], rank_re1[split] = (_finite_mean(c[mask]) for c in (corr, corr_re1))
        picks = re1_pick[mask]
        re1_oracle[split] = (_method_row(picks) if picks.size and np.isfinite(picks).all()
                             else None)
        paired[split] = {
            "fsnet_minus_magsac": _paired(errors["fsnet"][mask], errors["magsac"][mask], seed),
            "fsnet_corresp_filter_minus_magsac": _paired(errors["fsnet_corresp_filter"][mask],
                                                         errors["magsac"][mask], seed),
        }
    return {"splits": splits, "paired": paired, "ceiling_ladder": ladder,
            "rank_correlation": rank, "rank_correlation_re1": rank_re1,
            "re1_oracle": re1_oracle,
            "corresp_threshold": {"value": int(threshold), "chosen_on": "val",
                                  "candidates": list(CORRESP_THRESHOLDS),
                                  "val_mAA_max": val_scores},
            "line_coverage": None if line_coverage is None else float(line_coverage),
            "refined": bool(refined),
            "test_pairs": int(len(ncorr)),
            "val_pairs": 0 if val is None else int(len(val["pairs"])),
            "skipped": {"test": len(test.get("skipped", {})),
                        "val": 0 if val is None else len(val.get("skipped", {}))}}


def selection_report(scorer: Any, test_entries: Sequence[Any], val_entries: Sequence[Any],
                     loss: Any, line_coverage: float | None = None,
                     progress: bool = False, refine: bool = False) -> dict[str, Any]:
    """Runs the evaluation on the validation pairs (FSNet, MAGSAC++: the correspondence
    filter's threshold) and the test pairs (`EVALUATED_METHODS`), then `build_report`.

    Args:
      scorer: an `FSNetScorer` with the weights to report on.
      test_entries, val_entries: `input_pipeline.PoolEntry` lists (pools with ground truth).
      loss: the training loss (`losses.LossSpec` or a built-in name): how outputs rank.
      refine: refine every method's selection on its inliers, on both splits (the paper's
        protocol); False: the pools' own errors of the picks. Random, the ceiling ladder and
        smallest RE1 are the pools' own errors either way.
    """
    from fsnet_jax.training.validation import held_out_errors

    val = held_out_errors(scorer, val_entries, ("fsnet", "magsac"), loss, refine=refine,
                          progress=progress) if val_entries else None
    test = held_out_errors(scorer, test_entries, EVALUATED_METHODS, loss, refine=refine,
                           progress=progress, hooks={POOL_ERRORS_HOOK: _pool_errors_hook})
    return build_report(test, val, line_coverage, refined=refine)


def format_report(report: dict[str, Any]) -> str:
    """A Markdown table of `report` (mAA@10 / AUC@10 per split and method, the paired
    differences, the ladder), for logs and READMEs."""
    head = "| method | " + " | ".join(f"{s} ({report['splits'][s]['fsnet']['pairs']})"
                                       for s in REPORT_SPLITS) + " |"
    picked = "refined pick" if report.get("refined") else "picked hypothesis"
    lines = [f"mAA@10 / AUC@10 of the {picked} per split (pairs), test pairs:", "",
             head, "|" + " --- |" * (len(REPORT_SPLITS) + 1)]
    for m in REPORT_METHODS:
        cells = [f"{report['splits'][s][m]['mAA_max']:.3f} / {report['splits'][s][m]['auc10']:.3f}"
                 for s in REPORT_SPLITS]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    for x in LADDER_DEG:
        cells = [f"{report['ceiling_ladder'][s][f'<{x:g}']['mAA_max']:.3f} / "
                 f"{report['ceiling_ladder'][s][f'<{x:g}']['auc10']:.3f}" for s in REPORT_SPLITS]
        lines.append(f"| perfect <{x:g} deg | " + " | ".join(cells) + " |")
    for key in ("fsnet_minus_magsac", "fsnet_corresp_filter_minus_magsac"):
        cells = []
        for s in REPORT_SPLITS:
            p = report["paired"][s][key]
            cells.append(f"{p['mean']:+.3f} [{p['low']:+.3f}, {p['high']:+.3f}]")
        lines.append(f"| {key} (mAA@10, 95 % CI) | " + " | ".join(cells) + " |")
    oracle = report.get("re1_oracle") or {}
    if all(oracle.get(s) for s in REPORT_SPLITS):
        lines.append("| smallest RE1 (dense ground truth) | " + " | ".join(
            f"{oracle[s]['mAA_max']:.3f} / {oracle[s]['auc10']:.3f}" for s in REPORT_SPLITS)
            + " |")
    lines.append("| FSNet cost vs true error (Spearman, mean over pairs) | " + " | ".join(
        f"{report['rank_correlation'][s]:.2f}" for s in REPORT_SPLITS) + " |")
    if "rank_correlation_re1" in report:
        lines.append("| FSNet cost vs RE1 (Spearman, mean over pairs) | " + " | ".join(
            f"{report['rank_correlation_re1'][s]:.2f}" for s in REPORT_SPLITS) + " |")
    cov = report.get("line_coverage")
    lines += ["", f"Correspondence filter threshold (chosen on {report['val_pairs']} validation "
                  f"pairs): {report['corresp_threshold']['value']}; line coverage: "
                  + ("n/a" if cov is None else f"{cov:.1%}")]
    return "\n".join(lines)

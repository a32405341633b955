"""Validation on held-out pools: a thin client of `fsnet_jax.evaluation`.

The evaluators a run validates with are listed in its config, big_vision style:
`config.evals.validation` names the methods of every validation (`methods`, default FSNet and the
`random` / `oracle` references), those added at the end of training (`final_methods`, default
RANSAC and MAGSAC++) and whether selections are refined (`refine`, default False: validation is
about selection alone, so an unrefined pick reports exactly its pool errors). Every pair runs
through `evaluation.runner.evaluate_pairs` (the `PairContext` methods of `evaluate.py`) and the
metrics come from `evaluation.tables.summarise`, so validation's mAA@10 and AUC and evaluate.py's
are the same function of the same selections.

Beside the per-method metrics, `val_maa_random` is the *expected* mAA@10 of a uniformly random
pick (the mean over each pool's hypotheses) and `val_maa_gain` FSNet's gain over it with a paired
bootstrap interval. Pairs with a documented input failure (unreadable pool, missing or
undecodable image) are skipped and counted by reason; anything else raises.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import ml_collections
import numpy as np

from fsnet_jax.atomic_io import check_output_file, write_json
from fsnet_jax.errors import InputError, run_reporting_errors
from fsnet_jax.evaluation.methods import FSNET_METHODS, FSNetPoolPredictor, MethodConfig
from fsnet_jax.evaluation.runner import evaluate_pairs
from fsnet_jax.evaluation.sources import PoolRef
from fsnet_jax.evaluation.tables import AUC_KEYS, method_errors, summarise
from fsnet_jax.metrics import FAILURE_ERROR_DEG, accuracies
from fsnet_jax.training.defaults import (
    DEFAULT_FINAL_METHODS,
    DEFAULT_VALIDATION_METHODS,
    evals_config,
)
from fsnet_jax.training.input_pipeline import PoolEntry
from fsnet_jax.training.losses import LossSpec, resolve_loss

log = logging.getLogger(__name__)
THRESHOLDS = np.arange(1, 11)
RANDOM_HOOK = "random_expectation"


def expected_random_maa(err_R: np.ndarray, err_t: np.ndarray) -> float:
    """mAA@10 of one pair under a uniformly random pick (mean of the per-hypothesis mAA)."""
    e = np.maximum(err_R, err_t)
    return float(accuracies(e, THRESHOLDS).mean()) if e.size else 0.0


def gain_over_random(chosen_max_err: np.ndarray, random_maa: np.ndarray,
                     resamples: int = 2000, seed: int = 0) -> dict[str, float]:
    """The model's mAA@10 minus random selection's, with a paired bootstrap over pairs.

    Args:
      chosen_max_err: [P] max(e_R, e_t) of the hypothesis the model picked per pair, degrees.
      random_maa: [P] expected mAA@10 of a random pick per pair (`expected_random_maa`).
      resamples: bootstrap resamples (pairs drawn with replacement, both methods together).

    Returns:
      {"gain": mean difference, "gain_lo" / "gain_hi": its 95 % percentile interval,
       "p_gain_le_0": share of resamples without a gain}; zeros when P = 0.
    """
    e = np.asarray(chosen_max_err, np.float64).reshape(-1)
    r = np.asarray(random_maa, np.float64).reshape(-1)
    if e.size == 0:
        return {"gain": 0.0, "gain_lo": 0.0, "gain_hi": 0.0, "p_gain_le_0": 1.0}
    e = np.where(np.isfinite(e), e, FAILURE_ERROR_DEG)
    diff = (e[:, None] < THRESHOLDS[None, :]).mean(axis=1) - r
    idx = np.random.default_rng(seed).integers(0, e.size, (int(resamples), e.size))
    boot = diff[idx].mean(axis=1)
    return {"gain": float(diff.mean()), "gain_lo": float(np.percentile(boot, 2.5)),
            "gain_hi": float(np.percentile(boot, 97.5)),
            "p_gain_le_0": float(np.mean(boot <= 0))}


def _random_expectation_hook(ctx, selections, ref) -> dict[str, float] | None:
    """Analysis hook: the pair's expected mAA@10 under a random pick (needs ground truth)."""
    if "err_R" not in ctx.pool:
        return None
    return {"maa": expected_random_maa(np.asarray(ctx.pool["err_R"], np.float64),
                                       np.asarray(ctx.pool["err_t"], np.float64))}


def pool_refs(entries: Sequence[PoolEntry]) -> list[PoolRef]:
    """The evaluation's pair references of validation entries (their images as resolved)."""
    return [PoolRef(str(e.pool_file), Path(e.pool_file), images=(str(e.image0), str(e.image1)))
            for e in entries]


def evaluate_entries(scorer: Any, entries: Sequence[PoolEntry], methods: Sequence[str],
                     loss: str | LossSpec = "soft_l1", refine: bool = False, seed: int = 0,
                     progress: bool = False, hooks: dict[str, Any] | None = None,
                     ) -> tuple[list[dict[str, Any]], dict[str, dict[str, str]]]:
    """Every method on every validation pair, through `evaluation.runner.evaluate_pairs`.

    Args:
      scorer: an `fsnet_jax.scoring.FSNetScorer` (None when no FSNet method is asked for).
      entries: validation pairs (`training.input_pipeline.list_pools`).
      methods: names from `evaluation.methods` (METHOD_NAMES and REFERENCE_METHODS).
      loss: the loss the weights were trained with (how FSNet's outputs rank hypotheses).
      refine: refine selections (False: the pool's own errors of the picked hypothesis).
      seed: seed of the `random` reference.
      hooks: extra per-pair analysis hooks (see `runner.evaluate_pair`).

    Returns:
      (per-pair records as `evaluate.py` writes them, {pair: {'reason', 'detail'}} skipped).
    """
    methods = tuple(methods)
    fsnet = None
    if FSNET_METHODS.intersection(methods):
        if scorer is None:
            raise InputError(f"validation methods {methods}: FSNet methods need a scorer")
        # A fresh pool scorer per call: its cached encodings belong to these weights only.
        fsnet = FSNetPoolPredictor(scorer)
    config = MethodConfig(refine=bool(refine), loss=loss, seed=int(seed))
    return evaluate_pairs(pool_refs(entries), methods, config, fsnet, hooks or {},
                          progress=progress)


def held_out_errors(scorer: Any, entries: Sequence[PoolEntry], methods: Sequence[str],
                    loss: str | LossSpec = "soft_l1", refine: bool = False, progress: bool = False,
                    hooks: dict[str, Any] | None = None) -> dict[str, Any]:
    """Per-pair held-out pose errors of each method's selection (for sweeps and ablations).

    Args: as `evaluate_entries`.

    Returns:
      {"pairs": [P] pair names (pool files), "num_correspondences": [P] int,
       "errors": {method: {"err_R": [P], "err_t": [P]}} in degrees (180 for a failed pair),
       "analyses": [P] {hook name: its result} per pair (`hooks`),
       "skipped": {pair: {'reason', 'detail'}}}; the P pairs are the same for every method.
    """
    records, skipped = evaluate_entries(scorer, entries, methods, loss, refine,
                                        progress=progress, hooks=hooks)
    errors = {}
    for m in methods:
        eR, et, _ = method_errors(records, m)
        errors[m] = {"err_R": eR, "err_t": et}
    return {"pairs": [r["name"] for r in records],
            "num_correspondences": np.array([r["num_correspondences"] for r in records],
                                            np.int64),
            "errors": errors, "analyses": [r["analyses"] for r in records], "skipped": skipped}


def _float(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def validate(scorer: Any, entries: Sequence[PoolEntry], loss: str | LossSpec,
             baselines: Sequence[str] = (), progress: bool = False,
             methods: Sequence[str] = DEFAULT_VALIDATION_METHODS,
             refine: bool = False) -> dict[str, Any]:
    """Selection metrics of the model (and optional baselines) on held-out pools.

    Args:
      scorer: an `fsnet_jax.scoring.FSNetScorer` holding the weights to validate.
      entries: validation pairs (pools with err_R / err_t).
      loss: the training loss (decides how outputs rank hypotheses).
      baselines: more methods (e.g. "ransac", "magsac"), appended to `methods`.
      progress: tqdm bar over pairs.
      methods: the evaluator's methods (`config.evals.validation.methods`); must hold "fsnet".
      refine: refine selections (`config.evals.validation.refine`).

    Returns:
      {"val_maa", "val_maa_R", "val_maa_t", "val_auc@5", "val_auc@10", "val_auc@20",
       "val_median_R", "val_median_t" (FSNet, all pairs; NaN without pairs),
       "val_maa_random" (expected mAA of a random pick), "val_maa_oracle", "val_maa_gain" (FSNet
       minus random, paired over pairs) with its bootstrap 95 % interval "val_maa_gain_lo" /
       "val_maa_gain_hi" and "val_p_gain_le_0", "val_pairs", "val_skipped",
       "val_skipped_reasons": {reason: count},
       "splits": {method: evaluation.tables.summarise(...)[method]}} (mAA and AUC in [0, 1],
      medians in degrees).
    """
    methods = tuple(dict.fromkeys([*methods, *baselines]))
    if "fsnet" not in methods:
        raise InputError(f"validation methods {methods}: expected 'fsnet' among them")
    records, skipped = evaluate_entries(scorer, entries, methods, loss, refine,
                                        progress=progress,
                                        hooks={RANDOM_HOOK: _random_expectation_hook})
    splits = summarise(records, methods)
    fs = splits["fsnet"]["all"]
    eR, et, _ = method_errors(records, "fsnet")
    random_maa = [r["analyses"][RANDOM_HOOK]["maa"] for r in records
                  if RANDOM_HOOK in r["analyses"]]
    gain = gain_over_random(np.maximum(eR, et), np.asarray(random_maa))
    out = {
        "val_maa": _float(fs["mAA_max"]), "val_maa_R": _float(fs["mAA_R"]),
        "val_maa_t": _float(fs["mAA_t"]),
        **{f"val_{k.lower()}": _float(fs[k]) for k in AUC_KEYS},
        "val_median_R": _float(fs["median_R"]), "val_median_t": _float(fs["median_t"]),
        "val_maa_random": float(np.mean(random_maa)) if random_maa else math.nan,
        "val_maa_gain": gain["gain"], "val_maa_gain_lo": gain["gain_lo"],
        "val_maa_gain_hi": gain["gain_hi"], "val_p_gain_le_0": gain["p_gain_le_0"],
        "val_pairs": len(records), "val_skipped": len(skipped),
        "val_skipped_reasons": dict(collections.Counter(v["reason"] for v in skipped.values())),
        "splits": splits,
    }
    if "oracle" in splits:
        out["val_maa_oracle"] = _float(splits["oracle"]["all"]["mAA_max"])
    return out


def run_evals(scorer: Any, entries: Sequence[PoolEntry], config: ml_collections.ConfigDict,
              final: bool = False, progress: bool = False,
              loss: str | LossSpec | None = None) -> dict[str, Any]:
    """`validate` with the evaluator listed in a training config (`config.evals.validation`;
    `final_methods` are added at the end of training). `loss`: the resolved training loss
    (default `config.loss`, a built-in name)."""
    evals = config.get("evals") or evals_config()
    ev = evals.validation
    return validate(scorer, entries, config.loss if loss is None else loss,
                    baselines=tuple(ev.final_methods) if final else (), progress=progress,
                    methods=tuple(ev.methods), refine=bool(ev.refine))


def main(argv: Sequence[str] | None = None,
         prog: str = "python -m fsnet_jax.training.validation") -> int:
    """`fsnet-jax validate --workdir DIR` (or `python -m fsnet_jax.training.validation`):
    selection metrics of a trained run's exported model on its validation pools (or others),
    next to random, oracle, RANSAC and MAGSAC++; writes DIR/validation.json and prints it. With
    `--out FILE`: the held-out selection report (`training.report`) on the run's test pools, the
    correspondence filter's threshold chosen on its validation pools, written to FILE and
    printed as a table."""
    p = argparse.ArgumentParser(prog=prog, description=main.__doc__)
    p.add_argument("--workdir", required=True, help="training workdir (holds config.json)")
    p.add_argument("--weights", help="exported model folder (default WORKDIR/model_best)")
    p.add_argument("--pools", nargs="+", help="pool folders (default: the run's val_pools)")
    p.add_argument("--baselines", nargs="*", default=None, choices=["ransac", "magsac"],
                   help="also select with these (default: both; the report of --out always "
                   "has both)")
    p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None,
                   help="refine the selections on their inliers, the paper's protocol, or not "
                   "(the picks' own pool errors); default: as the run's config "
                   "(evals.report.refine for --out, normally yes; evals.validation.refine "
                   "otherwise, normally not)")
    p.add_argument("--chunk-size", type=int, default=100, help="hypotheses per scoring call")
    p.add_argument("--out", help="write the held-out selection report (per split and method, "
                   "paired bootstrap against MAGSAC++, ceiling ladder, line coverage) to this "
                   "JSON file instead of the validation metrics")
    p.add_argument("--test-pools", nargs="+",
                   help="with --out: the pools reported on (default: the run's test_pools, "
                   "else its val_pools)")
    args = p.parse_args(argv)
    return run_reporting_errors(prog, lambda: _validate_command(args))


def _validate_command(args: argparse.Namespace) -> int:
    from fsnet_jax.checkpoint.io import load_checkpoint
    from fsnet_jax.scoring import FSNetScorer
    from fsnet_jax.training.input_pipeline import list_pools

    if args.chunk_size < 1:
        raise InputError(f"--chunk-size: expected >= 1, got {args.chunk_size}")
    # Given but unusable: refused rather than ignored (the report's pairs are --test-pools and
    # its methods fixed).
    if args.out and args.pools:
        raise InputError("--pools: not used with --out (the report's pairs are --test-pools; "
                         "the correspondence filter's threshold is chosen on the run's "
                         "val_pools)")
    if args.out and args.baselines is not None:
        raise InputError("--baselines: not used with --out (the report always has ransac and "
                         "magsac)")
    if not args.out and args.test_pools:
        raise InputError("--test-pools: only with --out (the validation metrics read --pools)")
    workdir = Path(args.workdir)
    if not (workdir / "config.json").is_file():
        raise InputError(f"--workdir {workdir}: not a training run (no config.json)")
    if args.out:
        check_output_file(args.out, "--out")
    else:
        check_output_file(workdir / "validation.json", "--workdir")
    try:
        run = json.loads((workdir / "config.json").read_text())
    except ValueError as err:
        raise InputError(f"{workdir / 'config.json'}: not valid JSON ({err})") from err
    config, variables = load_checkpoint(Path(args.weights or workdir / "model_best"))
    if args.out:
        return _write_report(args, run, config, variables, Path(args.out))
    entries, _ = list_pools(args.pools or run["data"]["val_pools"], 1,
                            run["data"].get("image_root") or None)
    ev = (run.get("evals") or {}).get("validation") or evals_config().validation.to_dict()
    result = validate(FSNetScorer(config, variables, chunk_size=args.chunk_size), entries,
                      resolve_loss(run),
                      list(DEFAULT_FINAL_METHODS) if args.baselines is None else args.baselines,
                      progress=True,
                      methods=tuple(ev["methods"]),
                      refine=bool(ev["refine"]) if args.refine is None else args.refine)
    write_json(workdir / "validation.json", result)
    print(json.dumps({m: v["all"] for m, v in result["splits"].items()}, indent=2))
    print(f"FSNet mAA@10 {result['val_maa']:.4f} against random {result['val_maa_random']:.4f}: "
          f"gain {result['val_maa_gain']:+.4f} (95 % bootstrap interval "
          f"[{result['val_maa_gain_lo']:+.4f}, {result['val_maa_gain_hi']:+.4f}]) on "
          f"{result['val_pairs']} pairs ({result['val_skipped']} skipped: "
          f"{result['val_skipped_reasons']})")
    return 0


def _write_report(args: argparse.Namespace, run: dict[str, Any],
                  config: ml_collections.ConfigDict, variables: dict[str, Any],
                  out: Path) -> int:
    """`main --out`: the held-out selection report of the exported model."""
    from fsnet_jax.scoring import FSNetScorer
    from fsnet_jax.training.input_pipeline import list_pools
    from fsnet_jax.training.line_coverage import entries_line_coverage
    from fsnet_jax.training.report import format_report, reported_pools, selection_report

    image_root = run["data"].get("image_root") or None
    val_entries, _ = list_pools(run["data"]["val_pools"], 1, image_root)
    if args.test_pools:
        test_pools, split = list(args.test_pools), "test_pools"
    else:
        test_pools, split = reported_pools(run["data"])
    if split == "val_pools":
        log.warning("the run has no test pools: reporting on its validation pools, on which "
                    "the correspondence filter's threshold is also chosen (pass --test-pools)")
    test_entries, _ = list_pools(test_pools, 1, image_root)
    coverage = entries_line_coverage(config, test_entries)
    # A run configured before `evals.report` existed reported unrefined picks.
    configured = bool(((run.get("evals") or {}).get("report") or {}).get("refine", False))
    report = selection_report(FSNetScorer(config, variables, chunk_size=args.chunk_size),
                              test_entries, val_entries, resolve_loss(run),
                              None if coverage is None else coverage["coverage"], progress=True,
                              refine=configured if args.refine is None else args.refine)
    write_json(out, report)
    print(format_report(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

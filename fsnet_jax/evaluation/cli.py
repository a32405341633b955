"""The command line of `evaluate.py`: pools from any source, every method, tables and analyses.

With no arguments it evaluates the embedded synthetic benchmark (generated and cached on first
use) with RANSAC and MAGSAC++, and with the FSNet methods too when `--weights` is given or a
`synthetic_cpu` training run exists under `--train-workdir`.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

from fsnet_jax.data.arguments import (
    add_dataset_arguments,
    check_dataset_arguments,
    chosen_dataset,
    dataset_records,
    given_dataset_flags,
)
from fsnet_jax.errors import InputError, check_at_least, run_reporting_errors
from fsnet_jax.evaluation.analyses import ANALYSIS_NAMES, NEEDS_FSNET
from fsnet_jax.evaluation.methods import FSNET_METHODS, METHOD_NAMES, POOL_METHOD_NAMES
from fsnet_jax.evaluation.sources import (
    BENCHMARK_NUM_HYPOTHESES,
    BENCHMARK_PAIRS_PER_SCENE,
    BENCHMARK_SCENES,
)
from fsnet_jax.metrics import LOW_CORRESPONDENCE_MAX

# Where `train.py --config configs/synthetic_cpu.py` keeps its run unless told otherwise.
DEFAULT_TRAIN_WORKDIR = "runs/synthetic_cpu"
# Defaults of --workers and --seed, filled in after `_check_args` (which refuses them with
# --pools, so it must see whether they were given).
DEFAULT_WORKERS = 2
DEFAULT_SEED = 0
# Exports of a training workdir (`fsnet_jax.training.trainer`), best first: converted-format
# checkpoints (config.json + variables/).
_EXPORT_CANDIDATES = ("model_best", "model_last", "")


def build_parser(prog: str = "evaluate.py") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Relative-pose evaluation of hypothesis scoring (RANSAC, MAGSAC++, FSNet and "
        "its MAGSAC++ combinations) on shared hypothesis pools: the paper's table (mAA@10 and "
        "median errors on the 0-100 / 100-inf / all correspondence splits) in the terminal, "
        "JSON, Markdown and LaTeX, plus the paper's analyses with PNG plots. Without a dataset "
        "argument it runs the embedded synthetic benchmark.",
    )
    src = p.add_argument_group("data (default: the embedded synthetic benchmark)")
    add_dataset_arguments(src, required=False)
    src.add_argument("--pools", help="evaluate pools built earlier (a build-pools --out folder "
                     "or one kind's folder with pools.json)")
    src.add_argument("--num", type=int, help="hypotheses per pool (default 500; "
                     f"{BENCHMARK_NUM_HYPOTHESES} for the embedded benchmark)")
    src.add_argument("--kind", choices=("fundamental", "essential"), default=None,
                     help="estimate F (7-point, pixels) or E (5-point, calibrated) "
                     "(default fundamental; with --pools, the kind the pools hold)")
    src.add_argument("--synthetic-scenes", type=int, default=BENCHMARK_SCENES,
                     help=f"embedded benchmark: scenes (default {BENCHMARK_SCENES})")
    src.add_argument("--synthetic-pairs-per-scene", type=int, default=BENCHMARK_PAIRS_PER_SCENE,
                     help=f"embedded benchmark: pairs per scene "
                     f"(default {BENCHMARK_PAIRS_PER_SCENE})")
    src.add_argument("--cache", help="where generated data and built pools are kept "
                     "(default $FSNET_JAX_CACHE or ~/.cache/fsnet_jax)")
    src.add_argument("--workers", type=int,
                     help="processes for data generation and pool building "
                     f"(default {DEFAULT_WORKERS})")

    m = p.add_argument_group("methods")
    m.add_argument("--methods", nargs="+", metavar="METHOD",
                   help=f"any of {', '.join(METHOD_NAMES)} (default: the pool-based ones with "
                   "FSNet weights, else ransac magsac; estimator_* run the two-view estimator "
                   "on the same correspondences)")
    m.add_argument("--weights", help="FSNet weights: an official .pth or a converted folder")
    m.add_argument("--train-workdir", default=DEFAULT_TRAIN_WORKDIR,
                   help="a training run (train.py --workdir) whose exported model_best "
                   "(else model_last) is used when --weights is not given "
                   f"(default {DEFAULT_TRAIN_WORKDIR})")
    m.add_argument("--candidate-k", type=int, help="candidate filter: MAGSAC++ top k scored by "
                   "FSNet (default 10 for F, 20 for E)")
    m.add_argument("--corresp-threshold", type=int, default=LOW_CORRESPONDENCE_MAX,
                   help="correspondence filter: FSNet for pairs with at most this many "
                   f"correspondences (default {LOW_CORRESPONDENCE_MAX}, the paper's 0-100 split)")
    m.add_argument("--ransac-threshold", type=float, default=1.0,
                   help="RANSAC inlier threshold, pixels (default 1)")
    m.add_argument("--magsac-tau", type=float, default=3.0,
                   help="MAGSAC++ largest threshold tau_max, pixels (default 3)")
    m.add_argument("--inlier-threshold", type=float, default=1.0,
                   help="inlier threshold of the refinement, pixels (default 1)")
    m.add_argument("--no-refine", action="store_true", help="do not refine selected models")
    m.add_argument("--chunk-size", type=int, default=16,
                   help="FSNet hypotheses per compiled call (default 16)")

    a = p.add_argument_group("analyses")
    a.add_argument("--analysis", action="append", default=[], metavar="NAME",
                   choices=ANALYSIS_NAMES + ("all",),
                   help=f"run an analysis (repeatable): {', '.join(ANALYSIS_NAMES)}, or all")
    a.add_argument("--sweep-ks", type=int, nargs="+", metavar="K",
                   help="candidate_sweep: the k values (default 1 2 3 5 10 20 50 100 200 500 "
                   "and the pool size)")
    a.add_argument("--dense-step", type=int, default=8,
                   help="oracle: grid step of the dense ground truth, pixels (default 8)")

    o = p.add_argument_group("output")
    o.add_argument("--out", help="results JSON; Markdown, LaTeX and plots go beside it "
                   "(default CACHE/results/<source>/results.json)")
    o.add_argument("--seed", type=int, help="seed of data generation and hypothesis "
                   f"sampling (default {DEFAULT_SEED})")
    o.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def find_training_export(workdir: str | os.PathLike) -> Path | None:
    """The exported model of a training workdir: `model_best`, else `model_last` (or the folder
    itself when it is a converted checkpoint); None when there is none."""
    root = Path(workdir)
    if not root.is_dir():
        return None
    for sub in _EXPORT_CANDIDATES:
        cand = root / sub if sub else root
        if (cand / "config.json").is_file() and (cand / "variables").is_dir():
            return cand
    return None


def _weights(args: argparse.Namespace) -> tuple[str | None, str]:
    """(weights path or None, where it came from)."""
    if args.weights:
        return args.weights, "--weights"
    export = find_training_export(args.train_workdir)
    if export is not None:
        return str(export), f"training run {args.train_workdir}"
    return None, ""


def _check_args(args: argparse.Namespace) -> None:
    dataset = chosen_dataset(args)
    if dataset and args.pools:
        raise InputError(f"--dataset {dataset} and --pools: give at most one data source")
    if args.pools:
        # The pools are evaluated as they were built: what builds or generates data is unused.
        building = {"--num": args.num, "--seed": args.seed, "--workers": args.workers}
        unused = [*given_dataset_flags(args), *(f for f, v in building.items() if v is not None)]
        if unused:
            raise InputError(f"{' / '.join(unused)}: not used with --pools (the pools are "
                             "evaluated as they were built)")
    check_dataset_arguments(args)
    for flag, value, low in (("--num", args.num, 1), ("--workers", args.workers, 1),
                             ("--candidate-k", args.candidate_k, 1),
                             ("--chunk-size", args.chunk_size, 1),
                             ("--dense-step", args.dense_step, 1),
                             ("--synthetic-scenes", args.synthetic_scenes, 1),
                             ("--synthetic-pairs-per-scene", args.synthetic_pairs_per_scene, 1)):
        check_at_least(flag, value, low)


def _source(args: argparse.Namespace, cache: Path):
    from fsnet_jax.evaluation import sources

    progress = not args.no_progress
    num = args.num or 500
    if args.pools:
        src = sources.from_pools_dir(args.pools, args.kind)
        args.kind = src.description["kind"]
        if args.limit is not None:
            src.pairs = src.pairs[: args.limit]
        return src, "pools"
    if args.kind is None:
        args.kind = "fundamental"
    tag = chosen_dataset(args)
    if tag is not None:
        records, desc = dataset_records(args)
    else:
        num = args.num or BENCHMARK_NUM_HYPOTHESES
        src = sources.synthetic_benchmark(cache, args.kind, num, args.seed, args.synthetic_scenes,
                                          args.synthetic_pairs_per_scene, args.workers, progress)
        if args.limit is not None:
            src.pairs = src.pairs[: args.limit]
        return src, "synthetic_benchmark"
    key = dict(desc, kind=args.kind, num=num, seed=args.seed,
               matches=str(Path(args.matches).resolve()) if args.matches else None,
               limit=args.limit)
    out = sources.build_dir(cache, key)
    return sources.from_records(records, out, args.kind, num, args.seed, args.matches,
                                args.workers, progress, desc), tag


def _fsnet(weights: str, chunk_size: int):
    from fsnet_jax import load_checkpoint
    from fsnet_jax.config import config_to_dict
    from fsnet_jax.evaluation.methods import FSNetPoolPredictor
    from fsnet_jax.scoring import FSNetScorer

    config, variables = load_checkpoint(weights)
    scorer = FSNetScorer(config, variables, chunk_size=chunk_size)
    return FSNetPoolPredictor(scorer), config_to_dict(config)


def run(args: argparse.Namespace) -> int:
    """Runs one evaluation (see the module docstring); returns the exit code."""
    from fsnet_jax.atomic_io import atomic_path, check_output_dir, check_output_file, write_json
    from fsnet_jax.evaluation import analyses as an
    from fsnet_jax.evaluation import runner, tables
    from fsnet_jax.evaluation.methods import MethodConfig, check_methods
    from fsnet_jax.evaluation.sources import default_cache_dir

    start = time.perf_counter()
    _check_args(args)
    args.workers = DEFAULT_WORKERS if args.workers is None else args.workers
    args.seed = DEFAULT_SEED if args.seed is None else args.seed
    weights, weights_from = _weights(args)
    if args.methods:
        methods = check_methods(args.methods)
    else:
        methods = POOL_METHOD_NAMES if weights else ("ransac", "magsac")
    names = list(ANALYSIS_NAMES) if "all" in args.analysis else list(
        dict.fromkeys(args.analysis))
    needs_fsnet = bool(FSNET_METHODS.intersection(methods))
    if needs_fsnet and weights is None:
        raise InputError(f"--methods {' '.join(m for m in methods if m in FSNET_METHODS)}: "
                         f"FSNet needs --weights (or an exported model in --train-workdir "
                         f"{args.train_workdir})")
    if weights is None:
        skipped_analyses = [n for n in names if n in NEEDS_FSNET]
        if skipped_analyses:
            print(f"{getattr(args, 'prog', 'evaluate.py')}: note: "
                  f"{', '.join(skipped_analyses)} need FSNet weights; "
                  "skipped", file=sys.stderr)
        names = [n for n in names if n not in NEEDS_FSNET]

    cache = Path(args.cache) if args.cache else default_cache_dir()
    # Every output is checked before the work: the results, their Markdown / LaTeX / plots
    # beside them, and the cache (generated data, built pools, the default results folder).
    if args.out:
        out = Path(args.out)
        for path in (out, out.with_suffix(".md"), out.with_suffix(".tex")):
            check_output_file(path, "--out")
    check_output_dir(cache, "--cache" if args.cache else "cache folder ($FSNET_JAX_CACHE)")
    config = MethodConfig(
        ransac_threshold_px=args.ransac_threshold, magsac_tau_max_px=args.magsac_tau,
        inlier_threshold_px=args.inlier_threshold, refine=not args.no_refine,
        corresp_threshold=args.corresp_threshold, candidate_k=args.candidate_k,
    )
    analysis_config = an.AnalysisConfig(
        dense_step=args.dense_step,
        sweep_ks=tuple(args.sweep_ks) if args.sweep_ks else None,
    )
    fsnet, model_config = (None, None)
    if weights is not None and (needs_fsnet or NEEDS_FSNET.intersection(names)):
        fsnet, model_config = _fsnet(weights, args.chunk_size)
        print(f"FSNet weights: {weights} ({weights_from}); compiling ...", file=sys.stderr)
        fsnet.warmup()

    source, tag = _source(args, cache)
    if not source.pairs:
        raise InputError("no pairs with a pool to evaluate (see the skipped pairs: "
                         f"{source.skipped})")
    eval_start = time.perf_counter()
    records, skipped = runner.evaluate_pairs(
        source.pairs, methods, config, fsnet, an.hooks_for(names, analysis_config),
        progress=not args.no_progress)
    eval_seconds = time.perf_counter() - eval_start
    all_skipped = dict(source.skipped)
    all_skipped.update(skipped)

    summary = tables.summarise(records, methods)
    out = Path(args.out) if args.out else (cache / "results" / f"{tag}_{args.kind}"
                                           / "results.json")
    stem = out.with_suffix("")
    analyses = an.run_summaries(names, records, methods, summary, analysis_config, args.kind,
                                stem)
    timing = runner.timing_summary(records, methods)
    timing["evaluation_seconds"] = round(eval_seconds, 3)
    timing["wall_seconds"] = round(time.perf_counter() - start, 3)

    result: dict[str, Any] = {
        "format_version": 1,
        "metadata": {
            "git": tables.git_commit(),
            "command": [*getattr(args, "prog", "evaluate.py").split(),
                        *getattr(args, "argv", sys.argv[1:])],
            "seed": args.seed,
            "kind": args.kind,
            "methods": list(methods),
            "method_config": dataclasses.asdict(config),
            "candidate_k": config.k_for(args.kind),
            "analysis_config": dataclasses.asdict(analysis_config),
            "source": source.description,
            "weights": weights if fsnet is not None else None,
            "weights_from": (weights_from or None) if fsnet is not None else None,
            "model_config": model_config,
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
        "methods": summary,
        "pairs_evaluated": len(records),
        "pairs_without_ground_truth": sum(
            1 for r in records if all(v["err_R"] is None for v in r["methods"].values())),
        "skipped": all_skipped,
        "timing": timing,
        "analyses": analyses,
        "pairs": records,
    }
    write_json(out, result)
    text = {
        ".md": tables.format_markdown(summary, methods, args.kind),
        ".tex": tables.format_latex(summary, methods, args.kind),
    }
    for suffix, body in text.items():
        with atomic_path(stem.with_suffix(suffix)) as tmp:
            tmp.write_text(body + "\n")

    print()
    print(tables.format_terminal(summary, methods, args.kind))
    if all_skipped:
        print(f"\nSkipped {len(all_skipped)} pair(s):")
        for name, why in list(all_skipped.items())[:20]:
            print(f"  {name}: {why['reason']} ({why['detail']})")
        if len(all_skipped) > 20:
            print(f"  ... and {len(all_skipped) - 20} more (see the JSON)")
    print("\nTiming (per pair, median): " + ", ".join(
        f"{k} {v['per_pair_median_s'] * 1e3:.1f} ms" for k, v in timing["components"].items()
        if v["total_s"] > 0))
    if timing["fsnet_per_hypothesis_ms"] is not None:
        print(f"  FSNet scoring {timing['fsnet_per_hypothesis_ms']:.2f} ms per hypothesis")
    print("  per method (mean s/pair): " + ", ".join(
        f"{m} {v['per_pair_mean_s']:.3f}" for m, v in timing["methods"].items()
        if v["per_pair_mean_s"] is not None))
    if analyses:
        print()
        print(an.format_summaries(analyses, args.kind))
    print(f"\n{len(records)} pairs evaluated in {timing['wall_seconds']:.1f} s; wrote {out}, "
          f"{stem.with_suffix('.md')}, {stem.with_suffix('.tex')}")
    return 0


def main(argv: list[str] | None = None, prog: str = "evaluate.py") -> int:
    """Entry point of `evaluate.py` and `fsnet-jax evaluate`; the exit codes of
    `fsnet_jax.errors` (an InputError or OSError: a message on stderr and exit status 2)."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = build_parser(prog)
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    args = parser.parse_args(argv)
    args.argv, args.prog = argv, prog
    return run_reporting_errors(prog, lambda: run(args))

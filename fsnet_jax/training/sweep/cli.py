"""Sweeps of training runs with paired statistics: the loss ablation as one command.

    python -m fsnet_jax.training.sweep --config configs/synthetic_cpu.py:ablation \\
        --workdir runs/loss_ablation --sweep loss=soft_l1,l1,ce,re1 --seeds 0,1 \\
        [--sweep learning_rate=1e-4,3e-4 ...] [--config.key=value ...] [--report] [--parallel N]

Every `--sweep key=v1,v2,...` is one axis of a grid (any config key, dotted for nested ones,
values parsed as `--config.key=value` would be); a cell is one point of the grid, run once per
seed (`config.seed` and `config.data.seed` both set to it). The first cell is the baseline.
Each run is an ordinary `train.py` workdir, `DIR/runs/<cell>__seed<k>/`, trained by `train.py` in
a subprocess with the same flags a user would type (`DIR/runs/*/command.txt`); rerunning the
command resumes unfinished runs from their checkpoints and skips finished ones. Synthetic data
(`config.data.synthetic.enabled`) is generated once, in `DIR/data/<key>/data` (or in the
`--config.data.synthetic.data_dir` given, then shared by every run), and linked into every run
(a sweep over `data.synthetic.*` keys gets one data set per distinct setting).

Runs go one at a time on one CPU host. With several GPUs (`--parallel`, default the number of
GPUs that `CUDA_VISIBLE_DEVICES` / `nvidia-smi -L` shows) each run gets one GPU; with several
hosts sharing DIR, `--shard i/n` on host i runs every n-th run (the report is written by the
invocation that sees every run finished, or by `--report`).

At the end (or with `--report`) the final model of every run (`model_last`, not `model_best`,
which the val pools chose) picks one hypothesis per held-out pair (the test pools, else the val
pools) with its loss's selection cost; the per-pair errors are cached in
`DIR/runs/*/heldout_errors.npz` and summarised in `DIR/report.json`, `DIR/report.md` and
`DIR/report.png` (`build_report` says what they hold).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fsnet_jax.atomic_io import check_output_dir, write_json
from fsnet_jax.errors import EXIT_BAD_INPUT, InputError
from fsnet_jax.training.sweep.plan import Run, is_finished, parse_seeds, plan_sweep, train_command
from fsnet_jax.training.sweep.report import report_markdown, write_report
from fsnet_jax.training.sweep.run import prepare_data, run_all, visible_gpus

log = logging.getLogger(__name__)

SPEC_NAME = "sweep.json"
_SHARD_DONE = -1  # this shard's runs are done, others are not: no report yet
# Defaults of --seeds and --shard, filled in after `_check_args` (which must see whether they
# were given: --report refuses them).
DEFAULT_SEEDS = "0"
DEFAULT_SHARD = "0/1"


def _parse_args(argv: Sequence[str], prog: str):
    p = argparse.ArgumentParser(
        prog=prog, description=__doc__.split("\n\n")[0],
        epilog="Any --config.KEY=VALUE is passed to every run (as to train.py).")
    p.add_argument("--config", help="config file, as for train.py (configs/X.py[:arg]); "
                   "default: the one recorded in WORKDIR/sweep.json")
    p.add_argument("--workdir", required=True, help="sweep folder DIR (runs under DIR/runs)")
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="one grid axis; repeat for a grid")
    p.add_argument("--seeds", help="comma-separated seeds per cell "
                   f"(default {DEFAULT_SEEDS})")
    p.add_argument("--report", action="store_true",
                   help="only (re)write the report of the runs in an existing DIR")
    p.add_argument("--parallel", type=int,
                   help="runs at a time (default: one per visible GPU, else 1)")
    p.add_argument("--shard", metavar="I/N",
                   help="on host I of N sharing DIR, run every N-th run from the I-th")
    p.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    p.add_argument("--chunk_size", type=int, default=100, help="hypotheses per scoring call")
    args, rest = p.parse_known_args(list(argv))
    overrides = []
    for a in rest:
        if not a.startswith("--config."):
            p.error(f"unrecognized argument {a!r} (overrides are --config.KEY=VALUE)")
        overrides.append(a)
    args.overrides, args.prog = overrides, prog
    return args, p


def _check_args(args: argparse.Namespace) -> None:
    """InputError naming a flag given with --report that it would ignore: --report trains
    nothing, and alone (no --config or --sweep) it reports the runs DIR/sweep.json plans."""
    if not args.report:
        return
    for flag, value in (("--parallel", args.parallel), ("--shard", args.shard)):
        if value is not None:
            raise InputError(f"{flag}: not used with --report (it trains nothing)")
    if args.config or args.sweep:
        return
    given = [*(["--seeds"] if args.seeds is not None else []),
             *(a.partition("=")[0] for a in args.overrides)]
    if given:
        raise InputError(f"{given[0]}: not used with --report alone (the runs, seeds and "
                         "overrides are read from WORKDIR/sweep.json; give --config too to "
                         "plan them from the flags)")


def main(argv: Sequence[str] | None = None,
         prog: str = "python -m fsnet_jax.training.sweep") -> int:
    """Runs (or resumes) the sweep, then writes its report; see the module docstring. While it
    runs, SIGTERM unwinds like Ctrl-C, so that no training run is orphaned (`fsnet-jax sweep`
    and `python -m fsnet_jax.training.sweep` alike; the previous handler is restored)."""
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM,
                                 lambda signum, frame: sys.exit(128 + signum))
    try:
        return _main(argv, prog)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None, prog: str) -> int:
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # children use the GPUs
    logging.basicConfig(level=logging.INFO, format="%(asctime)s sweep: %(message)s",
                        datefmt="%H:%M:%S")
    from absl import logging as absl_logging

    absl_logging.set_verbosity(absl_logging.WARNING)
    args, parser = _parse_args(sys.argv[1:] if argv is None else [str(a) for a in argv], prog)
    root = Path(args.workdir)
    try:
        _check_args(args)
        check_output_dir(root, "--workdir")
    except InputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    import jax

    xla_before = _use_xla_cache(root / "xla_cache")
    try:
        spec_file = root / SPEC_NAME
        if args.report and not args.config and not args.sweep:
            if not spec_file.is_file():
                raise InputError(f"--workdir: {root} has no {SPEC_NAME} (not a sweep folder)")
            spec = json.loads(spec_file.read_text())
        else:
            if not args.config:
                parser.error("--config is required (except with --report on an existing DIR)")
            spec = {"config": args.config, "sweep": args.sweep,
                    "seeds": parse_seeds(DEFAULT_SEEDS if args.seeds is None else args.seeds),
                    "overrides": args.overrides}
        runs, configs = plan_sweep(spec["config"], root, spec["sweep"], spec["seeds"],
                                   spec["overrides"])
        if not args.report:
            if spec_file.is_file():
                old = json.loads(spec_file.read_text())
                if old != spec:
                    log.warning("%s differs from this command (was %s); runs already in DIR "
                                "with the same names are resumed as they are", spec_file, old)
            write_json(spec_file, spec)
            code = _run(root, runs, configs, spec, args)
            if code == _SHARD_DONE:
                return 0
            if code:
                return code
        missing = [r.name for r in runs if not is_finished(r, configs[r.name])]
        done = [r for r in runs if r.name not in missing]
        if missing and (not args.report or not done or done[0].cell != runs[0].cell):
            raise InputError(f"runs not finished: {', '.join(missing)} (rerun the sweep command "
                             "without --report to finish them; --report alone reports the "
                             "finished runs once the baseline cell has one)")
        if missing:
            log.warning("reporting %d finished runs; not finished: %s", len(done),
                        ", ".join(missing))
        report = write_report(root, done, args.resamples, args.chunk_size, missing)
    except InputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        for name, value in xla_before.items():
            jax.config.update(name, value)
    print(report_markdown(report))
    print(f"wrote {root / 'report.json'}, {root / 'report.md'}, {root / 'report.png'}")
    return 0


def _use_xla_cache(folder: Path) -> dict[str, Any]:
    """The report scores with the programs the runs' validation compiled: reuse them. Returns
    the settings to restore."""
    import jax

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {n: getattr(jax.config, n) for n in names}
    if not before["jax_compilation_cache_dir"]:
        jax.config.update(names[0], str(folder))
        jax.config.update(names[1], 1.0)
    return before


def _run(root: Path, runs: list[Run], configs: dict, spec: dict, args) -> int:
    shard = DEFAULT_SHARD if args.shard is None else args.shard
    try:
        i, n = (int(x) for x in shard.split("/"))
        if not 0 <= i < n:
            raise ValueError
    except ValueError as err:
        raise InputError(f"--shard: expected I/N with 0 <= I < N, got {shard!r}") from err
    mine = runs[i::n]
    todo = [r for r in mine if not is_finished(r, configs[r.name])]
    for r in mine:
        if r not in todo:
            log.info("skip %s (finished)", r.name)
    prepare_data(root, todo, configs)
    gpus = visible_gpus()
    parallel = args.parallel or max(len(gpus), 1)
    commands = {r.name: train_command(spec["config"], r, spec["overrides"]) for r in todo}
    t0 = time.perf_counter()
    codes = run_all(todo, commands, parallel, gpus) if todo else {}
    failed = [name for name, rc in codes.items() if rc != 0]
    log.info("%d runs trained in %.0f s, %d skipped, %d failed", len(todo) - len(failed),
             time.perf_counter() - t0, len(mine) - len(todo), len(failed))
    if failed:
        print(f"{args.prog}: error: runs failed: {', '.join(failed)} (see RUN/train.log; rerunning "
              "the command resumes them)", file=sys.stderr)
        return 1
    if n > 1 and not all(is_finished(r, configs[r.name]) for r in runs):
        log.info("shard %d/%d done; the report waits for the other shards (or --report)", i, n)
        return _SHARD_DONE
    return 0


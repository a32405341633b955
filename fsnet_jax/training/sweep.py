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
(`config.data.synthetic.enabled`) is generated once, in `DIR/data/<key>/data`, and linked into
every run (a sweep over `data.synthetic.*` keys gets one data set per distinct setting).

Runs go one at a time on one CPU host. With several GPUs (`--parallel`, default the number of
GPUs that `CUDA_VISIBLE_DEVICES` / `nvidia-smi -L` shows) each run gets one GPU; with several
hosts sharing DIR, `--shard i/n` on host i runs every n-th run (the report is written by the
invocation that sees every run finished, or by `--report`).

At the end (or with `--report`) the final model of every run (`model_last`, not `model_best`:
the best checkpoint was chosen on these same held-out pools) picks one hypothesis per held-out
pair with its loss's selection cost; the per-pair errors are cached in
`DIR/runs/*/heldout_errors.npz` and summarised in `DIR/report.json`, `DIR/report.md` and
`DIR/report.png` (`build_report` says what they hold).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import ml_collections
import numpy as np

from fsnet_jax.atomic_io import write_json, write_npz
from fsnet_jax.errors import InputError
from fsnet_jax.metrics import FAILURE_ERROR_DEG, mean_average_accuracy, pose_auc, split_masks

log = logging.getLogger(__name__)
SPLITS = ("0-100", "100-inf", "all")
METRICS = ("maa@10", "auc@10")
HELDOUT_NAME = "heldout_errors.npz"
SUMMARY_NAME = "train_summary.json"
REPO = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------------------------
# The plan: cells, seeds, runs.

@dataclass(frozen=True)
class Run:
    """One training run of the sweep.

    Attributes:
      cell: the cell's name ("loss=ce,learning_rate=0.0003"), also its key in the report.
      cell_overrides: ((key, value string), ...) of the cell.
      seed: `config.seed` and `config.data.seed` of the run.
      workdir: the run's train.py workdir.
      data_key: folder name under DIR/data of its synthetic data ('' when not synthetic).
    """

    cell: str
    cell_overrides: tuple[tuple[str, str], ...]
    seed: int
    workdir: Path
    data_key: str

    @property
    def name(self) -> str:
        return self.workdir.name


def parse_sweep(specs: Sequence[str]) -> list[tuple[str, list[str]]]:
    """['loss=soft_l1,l1', 'learning_rate=1e-4,3e-4'] -> [(key, [value strings]), ...].

    Commas inside brackets stay in one value (`data.bin_edges=(0,5,10),(0,10)`).

    Raises:
      InputError: naming the flag when it is not KEY=V1,V2,... or a key repeats.
    """
    axes, seen = [], set()
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip().removeprefix("config.")
        if not sep or not key or not values:
            raise InputError(f"--sweep: expected KEY=V1,V2,..., got {spec!r}")
        if key in seen:
            raise InputError(f"--sweep: key {key!r} given twice")
        if key in ("seed", "data.seed"):
            raise InputError(f"--sweep: {key!r} is set per run by --seeds")
        seen.add(key)
        parts, depth, cur = [], 0, ""
        for ch in values:
            depth += ch in "([{"
            depth -= ch in ")]}"
            if ch == "," and depth == 0:
                parts.append(cur)
                cur = ""
            else:
                cur += ch
        parts.append(cur)
        parts = [p.strip() for p in parts]
        if any(not p for p in parts) or len(set(parts)) != len(parts):
            raise InputError(f"--sweep {key}: empty or repeated value in {values!r}")
        axes.append((key, parts))
    return axes


def parse_seeds(text: str) -> list[int]:
    """'0,1,2' -> [0, 1, 2]; InputError naming --seeds otherwise."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError as err:
        raise InputError(f"--seeds: expected comma-separated integers, got {text!r}") from err
    if not seeds or len(set(seeds)) != len(seeds):
        raise InputError(f"--seeds: expected distinct integers, got {text!r}")
    return seeds


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text)[:80]


def load_config(config_arg: str, overrides: Sequence[str]) -> ml_collections.ConfigDict:
    """The config `train.py --config=config_arg *overrides` would train with.

    Raises:
      InputError: the config file or an override is bad (absl's message, naming the flag).
    """
    from absl import flags
    from ml_collections import config_flags

    argv = ["sweep", f"--config={config_arg}", *overrides]
    fv = flags.FlagValues()
    # sys_argv: the --config.KEY flags to define are read from it (not from sys.argv).
    config_flags.DEFINE_config_file("config", None, "", flag_values=fv, lock_config=True,
                                    sys_argv=argv)
    try:
        fv(argv)
    except (flags.Error, KeyError, AttributeError, ValueError, TypeError) as err:
        raise InputError(f"--config {config_arg} {' '.join(overrides)}: {err}") from err
    return fv.config


def _data_key(config: ml_collections.ConfigDict) -> str:
    s = config.data.synthetic
    if not s.get("enabled", False):
        return ""
    text = json.dumps(s.to_dict(), sort_keys=True, default=str)
    return "synthetic_" + hashlib.sha256(text.encode()).hexdigest()[:10]


def plan_sweep(config_arg: str, workdir: str | os.PathLike, sweeps: Sequence[str],
               seeds: Sequence[int], overrides: Sequence[str] = ()
               ) -> tuple[list[Run], dict[str, ml_collections.ConfigDict]]:
    """Every run of the grid, in order (cells in grid order, seeds inner), and its config.

    Args:
      config_arg: `--config` (a configs/*.py file, optionally `:arg`).
      workdir: the sweep folder DIR.
      sweeps: `--sweep` values (`parse_sweep`).
      seeds: the seeds.
      overrides: `--config.key=value` flags shared by every run.

    Returns:
      (runs, {run name: its config}); every run's loss is resolved (`losses.resolve_loss`) so a
      bad loss path fails here, before any data is generated.
    """
    from fsnet_jax.training.losses import resolve_loss

    root = Path(workdir)
    axes = parse_sweep(sweeps)
    runs, configs = [], {}
    grid = itertools.product(*[[(k, v) for v in values] for k, values in axes]) if axes else [()]
    for cell_overrides in grid:
        cell = ",".join(f"{k}={v}" for k, v in cell_overrides) or "base"
        for seed in seeds:
            flags_ = [*overrides, *(f"--config.{k}={v}" for k, v in cell_overrides),
                      f"--config.seed={seed}", f"--config.data.seed={seed}"]
            config = load_config(config_arg, flags_)
            resolve_loss(config)
            run = Run(cell, tuple(cell_overrides), int(seed),
                      root / "runs" / f"{_safe(cell)}__seed{seed}", _data_key(config))
            runs.append(run)
            configs[run.name] = config
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise InputError("--sweep: two cells map to the same run folder name; use values that "
                         "differ in letters or digits")
    return runs, configs


def train_command(config_arg: str, run: Run, overrides: Sequence[str]) -> list[str]:
    """The `train.py` command line of one run (what a user would type to train it alone)."""
    train_py = REPO / "train.py"
    if not train_py.is_file():
        raise InputError(f"train.py not found at {train_py} (run the sweep from a clone of the "
                         "repository)")
    return [sys.executable, str(train_py), f"--config={config_arg}", f"--workdir={run.workdir}",
            *overrides, *(f"--config.{k}={v}" for k, v in run.cell_overrides),
            f"--config.seed={run.seed}", f"--config.data.seed={run.seed}"]


def is_finished(run: Run, config: ml_collections.ConfigDict) -> bool:
    """Whether the run's train_summary.json says it reached `config.total_steps`."""
    path = run.workdir / SUMMARY_NAME
    if not path.is_file():
        return False
    summary = json.loads(path.read_text())
    return int(summary.get("step", -1)) >= int(config.total_steps)


# ----------------------------------------------------------------------------------------------
# Running.

def prepare_data(root: Path, runs: Sequence[Run], configs: dict[str, ml_collections.ConfigDict],
                 ) -> None:
    """Generates each distinct synthetic data set once under DIR/data/<key>/data (a file lock
    keeps concurrent shards from generating it twice) and links it into every run's workdir."""
    import fcntl

    from fsnet_jax.training.trainer import ensure_synthetic_data

    done: set[str] = set()
    for run in runs:
        if not run.data_key:
            continue
        shared = root / "data" / run.data_key
        if run.data_key not in done:
            shared.mkdir(parents=True, exist_ok=True)
            with open(shared / ".lock", "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                ensure_synthetic_data(ml_collections.ConfigDict(configs[run.name].to_dict()),
                                      shared)
            done.add(run.data_key)
        run.workdir.mkdir(parents=True, exist_ok=True)
        link = run.workdir / "data"
        if not link.exists():
            link.symlink_to(os.path.relpath(shared / "data", run.workdir),
                            target_is_directory=True)


def visible_gpus() -> list[str]:
    """GPU ids a run can be pinned to: CUDA_VISIBLE_DEVICES, else `nvidia-smi -L`, else []."""
    env = os.environ.get("CUDA_VISIBLE_DEVICES")
    if env is not None:
        return [g for g in env.split(",") if g.strip()]
    if shutil.which("nvidia-smi") is None:
        return []
    try:
        out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError):
        return []
    return [str(i) for i, line in enumerate(out.stdout.splitlines()) if line.startswith("GPU")]


def last_trained_step(workdir: Path) -> int:
    """The largest step with a training record in WORKDIR/metrics.jsonl; -1 when there is none
    yet (or a line is being written). The file itself appears, empty, before the first step."""
    from fsnet_jax.training.metrics_log import read_metrics

    try:
        rows = read_metrics(workdir)
    except (OSError, ValueError):
        return -1
    return max((int(r["step"]) for r in rows if "loss" in r), default=-1)


def run_all(runs: Sequence[Run], commands: dict[str, list[str]], parallel: int,
            gpus: Sequence[str]) -> dict[str, int]:
    """Runs the commands, `parallel` at a time (each pinned to one of `gpus` when given).

    Each run's stdout/stderr go to RUN/train.log. A failed run is reported and the others go
    on. On Ctrl-C / SIGTERM the running children are terminated and waited for.

    Returns:
      {run name: return code}.
    """
    pending = list(runs)
    active: dict[str, tuple[subprocess.Popen, Any, str, Run]] = {}
    free = list(gpus[:parallel]) if gpus else [""] * parallel
    codes: dict[str, int] = {}
    env0 = dict(os.environ)
    # Runs of one sweep compile the same programs: share an XLA cache between them.
    env0.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(runs[0].workdir).parents[1]
                                                     / "xla_cache") if runs else "")
    env0.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    first: tuple[Run, int] | None = None  # the first run, its last trained step at start

    try:
        while pending or active:
            # The first run starts alone until it has logged a trained step (or ended): the
            # others then find its compiled programs in the shared XLA cache instead of
            # compiling the same ones side by side.
            warming = (first is not None and first[0].name in active
                       and last_trained_step(first[0].workdir) <= first[1])
            while pending and free and not warming:
                run, slot = pending.pop(0), free.pop(0)
                if first is None:
                    first = (run, last_trained_step(run.workdir))
                    warming = parallel > 1
                run.workdir.mkdir(parents=True, exist_ok=True)
                (run.workdir / "command.txt").write_text(
                    " ".join(_quote(a) for a in commands[run.name]) + "\n")
                env = dict(env0)
                if slot:
                    env["CUDA_VISIBLE_DEVICES"] = slot
                logf = open(run.workdir / "train.log", "a")
                log.info("start %s%s", run.name, f" on GPU {slot}" if slot else "")
                proc = subprocess.Popen(commands[run.name], stdout=logf,
                                        stderr=subprocess.STDOUT, env=env, cwd=Path.cwd())
                active[run.name] = (proc, logf, slot, run)
            time.sleep(0.5)
            for name, (proc, logf, slot, run) in list(active.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                logf.close()
                codes[name] = rc
                free.append(slot)
                del active[name]
                if rc == 0:
                    log.info("finished %s", name)
                else:
                    log.error("run %s failed (exit %d): see %s", name, rc,
                              run.workdir / "train.log")
    finally:
        for proc, _, _, _ in active.values():
            proc.terminate()
        for proc, logf, _, _ in active.values():
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            logf.close()
    return codes


def _quote(arg: str) -> str:
    import shlex

    return shlex.quote(arg)


# ----------------------------------------------------------------------------------------------
# Held-out errors of one run.

def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two [N] arrays (average ranks for ties); NaN if N < 2 or
    either is constant."""
    from scipy.stats import rankdata

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.size < 2:
        return float("nan")
    ra, rb = rankdata(a), rankdata(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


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

    Reads WORKDIR/config.json (the val pools, the loss) and WORKDIR/model_last, and scores every
    pair of the val pools (`config.data.max_val_pairs` limits only the validation during
    training) with `training.validation.held_out_errors`: the `fsnet` method of the evaluation
    runner, unrefined, ranking hypotheses with the loss's selection cost, as validation does.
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
    if not run["data"].get("val_pools"):
        raise InputError(f"{workdir}: the run has no config.data.val_pools to report on")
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
    entries, _ = list_pools(list(run["data"]["val_pools"]), 1,
                            run["data"].get("image_root") or None)
    held = held_out_errors(scorer, entries, ("fsnet",), spec, refine=False,
                           hooks={"rank_corr": _rank_corr_hook})
    fsnet = held["errors"]["fsnet"]
    if len(fsnet["err_R"]) != len(held["pairs"]):
        raise InputError(f"{workdir}: some val pools have no ground-truth errors (err_R / "
                         "err_t); the sweep's report needs them on every pair")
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


# ----------------------------------------------------------------------------------------------
# Statistics.

def split_metric(metric: str, max_err: np.ndarray) -> float:
    """mAA@10 or AUC@10 (LoFTR) of [P] per-pair max(e_R, e_t), degrees; NaN when P = 0."""
    if max_err.size == 0:
        return float("nan")
    if metric == "maa@10":
        return mean_average_accuracy(max_err, 10)
    if metric == "auc@10":
        return float(pose_auc(max_err, (10.0,))[0])
    raise ValueError(f"metric: expected one of {METRICS}, got {metric!r}")


def _metric_rows(metric: str, max_err: np.ndarray) -> np.ndarray:
    """The metric of every row of [R, P] errors (vectorised mAA; AUC row by row)."""
    if metric == "maa@10":
        thr = np.arange(1, 11)
        return (max_err[..., None] < thr).mean(axis=(-1, -2))
    return np.array([split_metric(metric, row) for row in max_err])


def paired_difference(cell_err: np.ndarray, base_err: np.ndarray, metric: str,
                      resamples: int = 2000, seed: int = 0) -> dict[str, float]:
    """Cell minus baseline, seeds paired by index, with a paired bootstrap over seeds and pairs.

    The difference is mean over seeds s of metric(cell[s]) - metric(base[s]). Each bootstrap
    resample draws S seeds and P pairs with replacement, jointly for both sides (the same seeds
    and the same pairs for cell and baseline), and recomputes that difference.

    Args:
      cell_err, base_err: [S, P] per-pair max(e_R, e_t) (degrees) of each seed's run, the same
        pairs in the same order.
      metric: 'maa@10' or 'auc@10'.
      resamples: bootstrap resamples.
      seed: the resampling RNG seed.

    Returns:
      {"diff", "lo", "hi" (95 % percentile interval), "p_le_0" (share of resamples without a
       gain), "num_pairs", "num_seeds"}; NaNs when P = 0.
    """
    a, b = np.asarray(cell_err, np.float64), np.asarray(base_err, np.float64)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"cell_err {a.shape} and base_err {b.shape}: expected equal [S, P]")
    s, p = a.shape
    if p == 0:
        nan = float("nan")
        return {"diff": nan, "lo": nan, "hi": nan, "p_le_0": nan, "num_pairs": 0,
                "num_seeds": s}
    diff = float(np.mean([split_metric(metric, a[i]) - split_metric(metric, b[i])
                          for i in range(s)]))
    rng = np.random.default_rng(seed)
    boot = np.empty(int(resamples))
    for r in range(int(resamples)):
        si = rng.integers(0, s, s)
        pi = rng.integers(0, p, p)
        boot[r] = np.mean(_metric_rows(metric, a[si][:, pi]) - _metric_rows(metric, b[si][:, pi]))
    return {"diff": diff, "lo": float(np.percentile(boot, 2.5)),
            "hi": float(np.percentile(boot, 97.5)), "p_le_0": float(np.mean(boot <= 0)),
            "num_pairs": p, "num_seeds": s}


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
    masks = split_masks(first["num_correspondences"])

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
             f"Held-out mAA@10 / AUC@10 (LoFTR) of max(e_R, e_t), in %, mean ± sample sd over "
             f"seeds; baseline `{report['baseline']}`. Rank corr: mean over pairs of the "
             "Spearman correlation of the selection cost with the true error.", "",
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


# ----------------------------------------------------------------------------------------------
# Command line.

SPEC_NAME = "sweep.json"
_SHARD_DONE = -1  # this shard's runs are done, others are not: no report yet


def _parse_args(argv: Sequence[str]):
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m fsnet_jax.training.sweep", description=__doc__.split("\n\n")[0],
        epilog="Any --config.KEY=VALUE is passed to every run (as to train.py).")
    p.add_argument("--config", help="config file, as for train.py (configs/X.py[:arg]); "
                   "default: the one recorded in WORKDIR/sweep.json")
    p.add_argument("--workdir", required=True, help="sweep folder DIR (runs under DIR/runs)")
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="one grid axis; repeat for a grid")
    p.add_argument("--seeds", default="0", help="comma-separated seeds per cell (default 0)")
    p.add_argument("--report", action="store_true",
                   help="only (re)write the report of the runs in an existing DIR")
    p.add_argument("--parallel", type=int, default=0,
                   help="runs at a time (default: one per visible GPU, else 1)")
    p.add_argument("--shard", default="0/1", metavar="I/N",
                   help="on host I of N sharing DIR, run every N-th run from the I-th")
    p.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    p.add_argument("--chunk_size", type=int, default=100, help="hypotheses per scoring call")
    args, rest = p.parse_known_args(list(argv))
    overrides = []
    for a in rest:
        if not a.startswith("--config."):
            p.error(f"unrecognized argument {a!r} (overrides are --config.KEY=VALUE)")
        overrides.append(a)
    args.overrides = overrides
    return args, p


def main(argv: Sequence[str] | None = None) -> int:
    """Runs (or resumes) the sweep, then writes its report; see the module docstring."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # children use the GPUs
    logging.basicConfig(level=logging.INFO, format="%(asctime)s sweep: %(message)s",
                        datefmt="%H:%M:%S")
    from absl import logging as absl_logging

    absl_logging.set_verbosity(absl_logging.WARNING)
    args, parser = _parse_args(sys.argv[1:] if argv is None else argv)
    if argv is None:  # the command line: SIGTERM unwinds like Ctrl-C, so no run is orphaned
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    root = Path(args.workdir)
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
                    "seeds": parse_seeds(args.seeds), "overrides": args.overrides}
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
        print(f"sweep: error: {err}", file=sys.stderr)
        return 2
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
    try:
        i, n = (int(x) for x in args.shard.split("/"))
        if not 0 <= i < n:
            raise ValueError
    except ValueError as err:
        raise InputError(f"--shard: expected I/N with 0 <= I < N, got {args.shard!r}") from err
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
        print(f"sweep: error: runs failed: {', '.join(failed)} (see RUN/train.log; rerunning "
              "the command resumes them)", file=sys.stderr)
        return 1
    if n > 1 and not all(is_finished(r, configs[r.name]) for r in runs):
        log.info("shard %d/%d done; the report waits for the other shards (or --report)", i, n)
        return _SHARD_DONE
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

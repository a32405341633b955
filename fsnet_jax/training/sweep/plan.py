"""The sweep's plan: the grid of cells and seeds, each run's config, workdir and train.py
command, and whether a run has finished."""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import ml_collections

from fsnet_jax.errors import InputError

SUMMARY_NAME = "train_summary.json"
# The config keys every run sets from --seeds (after any --config.KEY override, which they win).
SEED_KEYS = ("seed", "data.seed")
REPO = Path(__file__).resolve().parents[3]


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
        if key in SEED_KEYS:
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


def override_key(flag: str) -> str:
    """The config key of a `--config.KEY=VALUE` flag ('data.seed' for '--config.data.seed=3')."""
    return flag.removeprefix("--config.").partition("=")[0]


def check_seed_overrides(overrides: Sequence[str]) -> None:
    """InputError naming a `--config.seed` / `--config.data.seed` override: each run's seeds
    come from --seeds and are set after the overrides, which they would silently replace."""
    for flag in overrides:
        if override_key(flag) in SEED_KEYS:
            raise InputError(f"--config.{override_key(flag)}: set per run by --seeds; use "
                             "--seeds")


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
      overrides: `--config.key=value` flags shared by every run (InputError for a seed or a
        swept key, which every run sets after them).

    Returns:
      (runs, {run name: its config}); every run's loss is resolved (`losses.resolve_loss`) so a
      bad loss path fails here, before any data is generated.
    """
    from fsnet_jax.training.losses import resolve_loss

    root = Path(workdir)
    axes = parse_sweep(sweeps)
    # A cell's value follows the shared overrides on every run's command line, so an override
    # of a swept key would be dropped: refused instead.
    check_seed_overrides(overrides)
    swept = {key for key, _ in axes}
    for flag in overrides:
        if override_key(flag) in swept:
            raise InputError(f"--config.{override_key(flag)}: set per cell by --sweep "
                             f"{override_key(flag)}=...; give its values there")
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

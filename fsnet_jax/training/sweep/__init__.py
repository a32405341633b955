"""Sweeps of training runs with paired statistics (`python -m fsnet_jax.training.sweep`).

- `plan`: the grid of cells and seeds, each run's config, workdir and train.py command.
- `run`: the shared synthetic data and the training subprocesses.
- `report`: held-out errors per run, per-cell metrics, paired differences, report.{json,md,png}
  (the statistics themselves: `fsnet_jax.metrics`).
- `cli`: the command line (`main`), described in its module docstring.
"""

from fsnet_jax.training.sweep.cli import main

__all__ = ["main"]

"""The training loop behind `train.py`: data parallel, resumable, validated, logged.

`train(config, workdir)`:
1. (multi-host) `jax.distributed.initialize()` when the environment asks for it;
2. (synthetic configs) generates and caches the data in `workdir/data` if it is not there;
3. builds the model, optimizer and loss, a `Mesh` over every device with the batch sharded along
   'data' and the state replicated, and jit-compiles `train_step` / `eval_step` with them;
4. resumes from the newest checkpoint in `workdir` if there is one (state and data order), else
   starts fresh (optionally from `config.init_from`);
5. trains to `config.total_steps` with a progress bar, logging, checkpoints, validation (the best
   checkpoint kept apart and exported as `workdir/model_best`), and stops with `TrainingDiverged`
   on a non-finite loss or gradient before anything non-finite is saved; on SIGTERM / SIGINT it
   saves at a step every process agrees on and returns (`PreemptionRequest`).

In code: `setup_data` (steps 2 and the pool lists), `setup_state` (3-4), then the loop in `train`
with a `TrainLog` for the per-window metrics.

The pieces live in `distributed` (process start-up, barriers, `PreemptionRequest`),
`data_setup` (`setup_data`, `ensure_synthetic_data`) and `state_setup` (`setup_state`,
`load_init_variables`).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np
from tqdm import tqdm

from fsnet_jax.atomic_io import write_json
from fsnet_jax.checkpoint.io import save_checkpoint
from fsnet_jax.config import config_to_dict
from fsnet_jax.errors import InputError
from fsnet_jax.runtime.device_memory import peak_device_memory_mib
from fsnet_jax.scoring import FSNetScorer
from fsnet_jax.training.data_setup import setup_data
from fsnet_jax.training.distributed import PreemptionRequest, maybe_initialize_distributed
from fsnet_jax.training.input_pipeline import BatchIterator
from fsnet_jax.training.line_coverage import (
    COVERAGE_RADIUS,
    entries_line_coverage,
    warn_if_low,
)
from fsnet_jax.training.loss_terms import needs_matches, resolve_loss_terms
from fsnet_jax.training.losses import resolve_loss
from fsnet_jax.training.metrics_log import MetricsWriter, jsonable, plot_curves
from fsnet_jax.training.report import format_report, selection_report
from fsnet_jax.training.state_setup import ema_decay_of, setup_state
from fsnet_jax.training.validation import run_evals

log = logging.getLogger(__name__)
CONFIG_NAME = "config.json"
SUMMARY_NAME = "train_summary.json"
REPORT_NAME = "report.json"  # the held-out selection report (training.report), test split


class TrainingDiverged(RuntimeError):
    """The loss or the gradients became NaN/inf; the last checkpoint on disk is a good one."""


def _host_variables(state) -> dict[str, Any]:
    # Replicated arrays: every process holds a full copy on each local device.
    return jax.tree.map(lambda x: np.asarray(x.addressable_data(0)), state.variables())


def _export(workdir: Path, name: str, model_config, variables) -> None:

    save_checkpoint(workdir / name, model_config, variables, overwrite=True)


class TrainLog:
    """Per-window training metrics: kept on device until a log step, then checked for
    non-finite values, averaged and written with the window's speed and input-wait share.

    Args:
      writer: the run's MetricsWriter.
      batch_size: pairs per global batch (for pairs/s).
    """

    def __init__(self, writer, batch_size: int):
        self.writer = writer
        self.batch_size = int(batch_size)
        self.pending: list[tuple[int, dict]] = []
        self.input_wait_s = 0.0  # the whole run's
        self.restart_window()

    def restart_window(self) -> None:
        """Starts a new timing window (after validation: its time is not training time)."""
        self.window_start, self.window_steps, self.window_wait = time.perf_counter(), 0, 0.0

    def step(self, step: int, metrics: dict, input_wait_s: float) -> None:
        """Records a finished step's (device) metrics and how long it waited for its batch."""
        self.pending.append((step, metrics))
        self.window_steps += 1
        self.window_wait += input_wait_s
        self.input_wait_s += input_wait_s

    def flush(self, step: int, skipped_pairs: int, last_good_step: int | None,
              ckpt_dir: Path) -> float | None:
        """Writes the window's mean metrics at `step`; returns the mean loss (None when empty).

        Raises:
          TrainingDiverged: a pending step had a non-finite loss or gradient.
        """
        if not self.pending:
            return None
        fetched = jax.device_get([m for _, m in self.pending])
        for (s, _), m in zip(self.pending, fetched, strict=True):
            if not m["finite"] > 0:
                self.writer.flush()
                raise TrainingDiverged(
                    f"non-finite loss or gradient at step {s} (loss={float(m['loss'])}, "
                    f"grad_norm={float(m['grad_norm'])}): stopping. The last good checkpoint is "
                    f"step {last_good_step} in {ckpt_dir}; lower config.learning_rate or set "
                    "config.grad_clip_norm and run again.")
        now = time.perf_counter()
        elapsed = max(now - self.window_start, 1e-9)
        # Every metric of the step but its finiteness flag: the loss, its parts (pose loss and
        # auxiliary terms), the gradient norm and the mean predictions.
        mean = {k: float(np.mean([m[k] for m in fetched])) for k in fetched[0] if k != "finite"}
        self.writer.write(step, **mean, steps_per_s=self.window_steps / elapsed,
                          pairs_per_s=self.window_steps * self.batch_size / elapsed,
                          input_wait_share=self.window_wait / elapsed,
                          skipped_pairs=skipped_pairs)
        self.writer.flush()
        self.pending = []
        self.window_start, self.window_steps, self.window_wait = now, 0, 0.0
        return mean["loss"]


def train(config: ml_collections.ConfigDict, workdir: str | os.PathLike,
          after_step: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Trains (or resumes) the run in `workdir`; returns the final summary (also written to
    `workdir/train_summary.json` when the run completes).

    On SIGTERM or SIGINT the current step finishes, a checkpoint is saved at a step every process
    agrees on, and the summary comes back with `preempted: True` (nothing exported); running
    the same command again resumes from there.

    Args:
      config: the training config (`configs/*.py`).
      workdir: the run's folder.
      after_step: called with the step number after each step's logging, checkpoint and
        validation (tests use it to kill or signal the process at a known step).

    Raises:
      InputError: bad config or data (the message names the field).
      TrainingDiverged: non-finite loss or gradients.
    """


    maybe_initialize_distributed()
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    chief = jax.process_index() == 0
    config = ml_collections.ConfigDict(config.to_dict())  # a private, unlocked copy
    # A bad loss, loss term or moving-average decay fails here, before any data is made or read.
    loss = resolve_loss(config)
    terms = resolve_loss_terms(config)
    ema_decay_of(config)
    if int(config.get("matching_warmup_steps", 0)) > 0 and not terms:
        raise InputError("config.matching_warmup_steps: a warm-up on the loss terms alone "
                         "needs at least one config.loss_terms entry with a weight above 0")
    data = setup_data(config, workdir)
    coverage = entries_line_coverage(config.model, data.val_entries or data.train_entries)
    if chief and coverage is not None:
        log.info("line coverage %.1f %% (%d of %d co-visible ground-truth matches of %d pairs "
                 "have an epipolar sample within %g map pixel)", 100 * coverage["coverage"],
                 coverage["covered"], coverage["matches"], coverage["pairs"], COVERAGE_RADIUS)
        warn_if_low(coverage, "config.model")
    elif chief:
        log.info("line coverage not measured: the pools record no depth maps (pools built from "
                 "pairs with depth record them)")
    if chief:
        write_json(workdir / CONFIG_NAME, _config_json(config))
    # From here on a SIGTERM / SIGINT is recorded, not fatal: one that arrives while the state
    # is restored or the step compiled stops the run after its first step (with several
    # processes it would otherwise be swallowed by JAX's own SIGTERM handler).
    with PreemptionRequest() as preemption:
        run = setup_state(config, workdir, loss, terms)
        preemption.any_process = run.any_process
        ckpt, start = run.ckpt, run.start
        d = config.data
        common = dict(global_batch_size=int(config.batch_size),
                      image_size=int(config.model.image_size), loss=config.loss,
                      bin_edges=tuple(d.bin_edges),
                      hypotheses_per_pair=int(d.get("hypotheses_per_pair", 1)),
                      resize=str(config.model.get("resize", "bilinear")))
        val_batches = []
        if data.val_entries and int(d.val_loss_batches) > 0:
            val_data = BatchIterator(data.val_entries, seed=int(d.seed) + 1, workers=0, **common)
            val_batches = [val_data.dataset[i] for i in range(int(d.val_loss_batches))]
            for b in val_batches:
                b.pop("skip_messages")
        perturbation = (float(d.get("perturbed_fraction", 0.0)),
                        float(d.get("perturbed_max_rotation", 0.0)),
                        float(d.get("perturbed_max_translation", 0.0)))
        batches = BatchIterator(data.train_entries, seed=int(d.seed), workers=int(d.workers),
                                prefetch=int(d.prefetch),
                                start_batch=int(run.data_state["next_batch"]),
                                perturbation=perturbation, matches=needs_matches(terms),
                                flip_prob=float(d.get("flip_prob", 0.0)), **common)
        scorer = None
        if data.val_entries:
            scorer = FSNetScorer(config.model, _host_variables(run.state),
                                 chunk_size=int(d.val_chunk_size))
        writer = MetricsWriter(workdir, resume_step=start, tensorboard=bool(config.tensorboard),
                               enabled=chief)
        logger = TrainLog(writer, int(config.batch_size))
        if chief:
            log.info("training %d pairs (%d left out: < %d hypotheses), %d val pairs, %d "
                     "devices, %d processes, from step %d", len(data.train_entries),
                     data.left_out, d.min_hypotheses, len(data.val_entries),
                     run.mesh.devices.size, jax.process_count(), start)

        def run_validation(state, final: bool) -> dict[str, Any]:
            out: dict[str, Any] = {}
            if val_batches:
                losses = [np.asarray(jax.device_get(
                    run.eval_step(state, run.to_global(b))["loss"])) for b in val_batches]
                out["val_loss"] = float(np.mean(np.concatenate(losses)))
            if scorer is not None:
                scorer.variables = _host_variables(state)
                out.update(run_evals(scorer, data.val_entries, config, final=final, loss=loss,
                                     progress=bool(config.progress) and chief))
            return out

        def flush_log(step: int) -> None:
            loss = logger.flush(step, batches.skipped, ckpt.latest_step(),
                                workdir / "checkpoints")
            if loss is not None:
                bar.set_postfix(loss=f"{loss:.4f}", refresh=False)

        total = int(config.total_steps)
        bar = tqdm(total=total, initial=start, desc="train", unit="step", dynamic_ncols=True,
                   disable=not (config.progress and chief), smoothing=0.05)
        best_value = ckpt.best_value()
        state, step, last_val, preempted = run.state, start, {}, False
        try:
            while step < total:
                t0 = time.perf_counter()
                batch = next(batches)
                wait = time.perf_counter() - t0
                global_batch = run.to_global(batch)
                if step == start:
                    run.compile(state, global_batch)
                state, metrics = run.train_step(state, global_batch, run.learning_rate)
                step += 1
                logger.step(step, metrics, wait)
                bar.update()
                is_ckpt = step % int(config.checkpoint_every) == 0 or step == total
                is_eval = bool(data.val_entries) and (step % int(config.eval_every) == 0
                                                      or step == total)
                if step % int(config.log_every) == 0 or is_ckpt or is_eval:
                    flush_log(step)  # before any save: nothing non-finite reaches the disk
                if is_ckpt:
                    ckpt.save(state, batches.state())
                if is_eval:
                    last_val = run_validation(state, final=step == total)
                    writer.write(step, **{k: v for k, v in last_val.items() if k != "splits"})
                    writer.flush()
                    if "val_maa" in last_val and (best_value is None
                                                   or last_val["val_maa"] > best_value):
                        if ckpt.save_best(state, batches.state(), last_val["val_maa"]) and chief:
                            _export(workdir, "model_best", config.model, _host_variables(state))
                        best_value = last_val["val_maa"]
                    logger.restart_window()
                if after_step is not None:
                    after_step(step)
                if step < total and preemption.agreed():
                    flush_log(step)
                    ckpt.save(state, batches.state())
                    preempted = True
                    if chief:
                        log.warning("preempted at step %d; rerun the same command to resume",
                                    step)
                    break
            flush_log(step)
        finally:
            bar.close()
            batches.close()
            writer.close()
            ckpt.close()

    summary = {"step": step, "total_steps": total, "train_pairs": len(data.train_entries),
               "val_pairs": len(data.val_entries), "devices": int(run.mesh.devices.size),
               "processes": jax.process_count(), "input_wait_s": round(logger.input_wait_s, 3),
               "skipped_pairs": batches.skipped, "best_val_maa": best_value,
               "peak_device_memory_mib": peak_device_memory_mib(jax.local_devices()),
               "tensorboard": writer.tensorboard_backend, "preempted": preempted,
               "line_coverage": None if coverage is None else {
                   k: coverage[k] for k in ("coverage", "covered", "matches", "pairs")}}
    if preempted:
        return summary
    if last_val:
        summary["final_validation"] = last_val
    if chief and data.test_entries:
        # The held-out report on the test split (the validation split chose checkpoints and
        # chooses the correspondence filter's threshold): the final weights, as exported.
        if scorer is None:
            scorer = FSNetScorer(config.model, _host_variables(state),
                                 chunk_size=int(config.data.val_chunk_size))
        scorer.variables = _host_variables(state)
        report = selection_report(scorer, data.test_entries, data.val_entries, loss,
                                  None if coverage is None else coverage["coverage"],
                                  progress=bool(config.progress),
                                  refine=bool(config.evals.report.refine))
        write_json(workdir / REPORT_NAME, report)
        log.info("held-out report (%s):\n%s", workdir / REPORT_NAME, format_report(report))
        summary["report"] = {split: {m: report["splits"][split][m]["mAA_max"]
                                     for m in ("fsnet", "fsnet_corresp_filter", "magsac")}
                             for split in ("0-25", "all")}
    if chief:
        _export(workdir, "model_last", config.model, _host_variables(state))
        write_json(workdir / SUMMARY_NAME, jsonable(summary))
        plot_curves(workdir)
    return summary


def _config_json(config: ml_collections.ConfigDict) -> dict[str, Any]:
    d = jsonable(config.to_dict())
    d["model"] = config_to_dict(config.model)
    return d

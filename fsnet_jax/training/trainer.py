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
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np
import orbax.checkpoint as ocp
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm import tqdm

from fsnet_jax.atomic_io import write_json
from fsnet_jax.checkpoint.io import load_checkpoint, save_checkpoint
from fsnet_jax.config import config_to_dict
from fsnet_jax.data.build_pools import BuildConfig, build_pools
from fsnet_jax.data.layouts import write_synthetic
from fsnet_jax.data.readers import read_pairs_file
from fsnet_jax.data.synthetic import SynthConfig
from fsnet_jax.errors import InputError
from fsnet_jax.models.fsnet import FSNet
from fsnet_jax.scoring import FSNetScorer
from fsnet_jax.training.checkpointing import Checkpointer
from fsnet_jax.training.input_pipeline import BatchIterator, list_pools
from fsnet_jax.training.losses import BUILTIN_PARAMS, resolve_loss
from fsnet_jax.training.metrics_log import MetricsWriter, jsonable, plot_curves
from fsnet_jax.training.steps import make_eval_step, make_train_step
from fsnet_jax.training.train_state import (
    create_train_state,
    initial_variables,
    make_optimizer,
)
from fsnet_jax.training.validation import run_evals
from fsnet_jax.xla_options import CPU_FAST_COMPILE_OPTIONS

log = logging.getLogger(__name__)
CONFIG_NAME = "config.json"
SUMMARY_NAME = "train_summary.json"


class TrainingDiverged(RuntimeError):
    """The loss or the gradients became NaN/inf; the last checkpoint on disk is a good one."""


def maybe_initialize_distributed() -> bool:
    """Calls `jax.distributed.initialize` when the environment describes a multi-process job.

    Triggered by JAX_COORDINATOR_ADDRESS (with JAX_NUM_PROCESSES and JAX_PROCESS_ID) or by
    FSNET_DISTRIBUTED=1 (auto-detection on TPU pods, SLURM, ...). Returns whether it initialised.
    """
    # Not jax.process_count(): it would start the XLA backend, after which initialize() fails.
    if jax.distributed.is_initialized():
        return False
    address = os.environ.get("JAX_COORDINATOR_ADDRESS")
    if address:
        jax.distributed.initialize(
            coordinator_address=address,
            num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
            process_id=int(os.environ["JAX_PROCESS_ID"]))
        return True
    if os.environ.get("FSNET_DISTRIBUTED") == "1":
        jax.distributed.initialize()
        return True
    return False


# A process of a multi-process job may wait this long for the others at a barrier, seconds: the
# chief may be generating the synthetic data set meanwhile.
BARRIER_TIMEOUT_S = 24 * 3600


def wait_for_every_process(name: str, timeout_s: float = BARRIER_TIMEOUT_S) -> None:
    """Blocks until every process of the job has called this with the same (unique) `name`; a
    no-op in a single-process run.

    A barrier of the coordination service (`jax.distributed`'s client), not a device
    collective: the first collective between a set of devices waits only 30 s for every process
    to join it (gloo's rendezvous on the CPU), so a collective must never be the first thing
    one process reaches after the others did something long (compiling, generating data).
    """
    if jax.process_count() > 1:
        ocp.multihost.get_barrier_sync_fn()(key=f"fsnet_jax:{name}",
                                            timeout_ms=int(timeout_s * 1000))


# ----------------------------------------------------------------------------------------------
# Data.

def ensure_synthetic_data(config: ml_collections.ConfigDict, workdir: Path) -> None:
    """Generates synthetic scenes and their pools under `workdir/data` unless already complete.

    Fills `config.data.train_pools` / `val_pools` with the generated folders. Train and val
    scenes come from different seeds, so no scene is in both. Interrupted generation resumes
    (pool building skips finished pairs; scene rendering is redone).
    """

    s = config.data.synthetic
    root = workdir / "data"
    ready = root / "READY.json"
    kinds = tuple(s.kinds)
    splits = {"train": (s.train_scenes, s.seed, True), "val": (s.val_scenes, s.seed + 10_000,
                                                                False)}
    if not ready.is_file() and jax.process_index() == 0:
        defaults = SynthConfig()
        synth = SynthConfig(image_size=tuple(s.image_size), overlap_range=tuple(s.overlap_range),
                            rotation_range=tuple(s.rotation_range),
                            baseline_range=tuple(s.get("baseline_range",
                                                       defaults.baseline_range)),
                            untextured_prob=float(s.untextured_prob), noise=float(s.noise))
        summaries = {}
        for split, (scenes, seed, add_gt) in splits.items():
            raw = (root / f"{split}_raw").absolute()
            if not (raw / "synth_config.json").is_file():
                write_synthetic(raw, "pairs", int(scenes), int(s.pairs_per_scene), synth,
                                seed=int(seed), workers=int(s.workers), overwrite=True,
                                progress=bool(config.progress))
            records = read_pairs_file(raw / "pairs_with_gt.txt", raw / "images", raw / "depth")
            build = BuildConfig(kinds=kinds, num=int(s.num_hypotheses), seed=int(seed),
                                add_ground_truth=add_gt)
            summaries[split] = build_pools(records, root / f"{split}_pools", build,
                                           workers=int(s.workers),
                                           progress=bool(config.progress))
        write_json(ready, summaries)
    wait_for_every_process("synthetic data ready")
    config.data.train_pools = tuple(str(root / "train_pools" / k) for k in kinds)
    config.data.val_pools = tuple(str(root / "val_pools" / k) for k in kinds)


def _pool_folders(value: Any, name: str) -> list[str]:
    folders = [value] if isinstance(value, str) else list(value)
    for f in folders:
        if not (Path(f) / "pools.json").is_file():
            raise InputError(f"{name}: {f} has no pools.json (build pools with `fsnet-jax "
                             f"build-pools`, then point {name} at OUT/<kind>)")
    return folders


# ----------------------------------------------------------------------------------------------
# Model state.

def load_init_variables(path: str, model_config: ml_collections.ConfigDict) -> dict[str, Any]:
    """{'params', 'batch_stats'} to fine-tune from: an official `.pth`, a converted checkpoint
    folder, or an earlier training workdir (its best checkpoint if any, else its latest)."""

    p = Path(path)
    if (p / "checkpoints").is_dir():

        for sub in ("best", "checkpoints"):
            mngr = ocp.CheckpointManager((p / sub).absolute(), item_names=("state", "data"))
            step = mngr.latest_step()
            if step is not None:
                restored = mngr.restore(step, args=ocp.args.Composite(
                    state=ocp.args.StandardRestore()))["state"]
                mngr.close()
                return {"params": restored["params"], "batch_stats": restored["batch_stats"]}
            mngr.close()
        raise InputError(f"config.init_from: {p} is a training workdir without checkpoints")
    if not p.exists():
        raise InputError(f"config.init_from: {p} does not exist (expected an official .pth, a "
                         "converted checkpoint folder or a training workdir)")
    _, variables = load_checkpoint(p, model_config)
    return variables


def _host_variables(state) -> dict[str, Any]:
    # Replicated arrays: every process holds a full copy on each local device.
    return jax.tree.map(lambda x: np.asarray(x.addressable_data(0)), state.variables())


def _export(workdir: Path, name: str, model_config, variables) -> None:

    save_checkpoint(workdir / name, model_config, variables, overwrite=True)


# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class DataSetup:
    """The pairs a run trains and validates on."""

    train_entries: list  # [PoolEntry] training pairs
    val_entries: list  # [PoolEntry] validation pairs (at most config.data.max_val_pairs)
    left_out: int  # training pairs left out for too few hypotheses


def setup_data(config: ml_collections.ConfigDict, workdir: Path) -> DataSetup:
    """Generates synthetic data if the config asks for it, then lists the pool folders."""

    if config.data.synthetic.get("enabled", False):
        ensure_synthetic_data(config, workdir)
    image_root = config.data.image_root or None
    train_entries, left_out = list_pools(_pool_folders(config.data.train_pools,
                                                       "config.data.train_pools"),
                                         int(config.data.min_hypotheses), image_root)
    val_entries: list = []
    if config.data.val_pools:
        val_entries, _ = list_pools(_pool_folders(config.data.val_pools, "config.data.val_pools"),
                                    1, image_root)
        val_entries = val_entries[: int(config.data.max_val_pairs)]
    return DataSetup(train_entries, val_entries, left_out)


@dataclasses.dataclass
class StateSetup:
    """Everything about the model a run carries: devices, state, compiled steps, checkpoints."""

    mesh: Mesh
    replicated: NamedSharding  # the state: a full copy on every device
    sharded: NamedSharding  # batches: split along the mesh's 'data' axis
    state: Any  # TrainState, replicated (restored from the newest checkpoint if any)
    data_state: dict[str, int]  # the input pipeline's state that goes with `state`
    start: int  # the step `state` is at
    train_step: Callable  # jit: (state, global batch, learning_rate) -> (state, metrics)
    eval_step: Callable  # jit: (state, global batch) -> metrics
    ckpt: Any  # Checkpointer
    learning_rate: jax.Array  # [] float32, replicated: train_step's third argument
    _any_flag: Callable | None = None  # compiled by `compile` (several processes)

    def to_global(self, batch: dict[str, np.ndarray]) -> dict[str, jax.Array]:
        """This process' slice of a batch -> the global batch, sharded along 'data'."""
        return {k: jax.make_array_from_process_local_data(self.sharded, v)
                for k, v in batch.items()}

    def compile(self, state, global_batch: dict[str, jax.Array]) -> None:
        """Compiles `train_step` (and the stop-flag reduction) for these shapes on every process,
        then waits for all of them, so that no process reaches the first step's collectives
        while another is still compiling (a skew of minutes under load)."""
        self.train_step = self.train_step.lower(state, global_batch,
                                                self.learning_rate).compile()
        if jax.process_count() > 1:
            flags = jax.ShapeDtypeStruct((self.mesh.devices.size,), np.int32,
                                         sharding=self.sharded)
            self._any_flag = jax.jit(lambda f: f.max(), out_shardings=self.replicated).lower(
                flags).compile()
        wait_for_every_process("train step compiled")

    def any_process(self, flag: bool) -> bool:
        """Whether `flag` is True on any process (a collective over every device when there
        are several processes: each process contributes it on each of its devices)."""
        if jax.process_count() == 1:
            return bool(flag)
        local = np.full(len(self.mesh.local_devices), int(flag), np.int32)
        out = self._any_flag(jax.make_array_from_process_local_data(self.sharded, local))
        return bool(np.asarray(out.addressable_data(0)))


# train() calls in one process whose steps are the same program (a notebook's reruns, a resumed
# run, the test suite) share one pair of jitted steps: tracing the model's forward and backward
# pass takes seconds to minutes per call, even when XLA's persistent cache holds the compiled
# program. Keyed on everything the steps' programs depend on; the oldest pairs are dropped.
_JITTED_STEPS: collections.OrderedDict[tuple, tuple[Callable, Callable]] = \
    collections.OrderedDict()
_JITTED_STEPS_KEPT = 4
# The optimizer's settings that its program depends on; not the learning rate, which is the
# train step's argument.
_OPTIMIZER_KEYS = ("lr_schedule", "lr_final_fraction", "warmup_steps", "grad_clip_norm",
                   "adam_b1", "adam_b2", "adam_eps")


def _optimizer_settings(config: ml_collections.ConfigDict) -> dict[str, Any]:
    """The `_OPTIMIZER_KEYS` of `config`, and total_steps for the cosine schedule (its length)."""
    optimizer = {k: config.get(k) for k in _OPTIMIZER_KEYS}
    if optimizer["lr_schedule"] == "cosine":
        optimizer["total_steps"] = config.total_steps
    return optimizer


def _step_compiler_options(config: ml_collections.ConfigDict) -> dict[str, Any] | None:
    """XLA options of the training and evaluation steps: `config.cpu_fast_compile` on the CPU
    gives `xla_options.CPU_FAST_COMPILE_OPTIONS` (faster to compile, slower to run); else
    defaults."""
    if config.get("cpu_fast_compile") and jax.default_backend() == "cpu":
        return dict(CPU_FAST_COMPILE_OPTIONS)
    return None


def _steps_key(config: ml_collections.ConfigDict, loss: Any, model: FSNet, mesh: Mesh) -> tuple:
    """What `make_train_step` / `make_eval_step`'s programs depend on: the model (a hashable
    Flax module), the optimizer's settings (total_steps only for the cosine schedule; not the
    learning rate, an argument of the step), the loss and its parameters, the mesh."""
    optimizer = _optimizer_settings(config)
    loss_settings = {"loss": loss.name, "loss_params": dict(config.get("loss_params") or {}),
                     **{k: config.get(k) for k in BUILTIN_PARAMS.get(loss.name, ())}}
    return (model, json.dumps(optimizer, sort_keys=True, default=str),
            json.dumps(loss_settings, sort_keys=True, default=str), mesh,
            json.dumps(_step_compiler_options(config), sort_keys=True))


def setup_state(config: ml_collections.ConfigDict, workdir: Path, loss: Any) -> StateSetup:
    """Mesh over every device, model, optimizer, loss, compiled steps; resumes from the newest
    checkpoint in `workdir` (else starts fresh, from `config.init_from` if set)."""

    devices = np.array(jax.devices())
    if config.batch_size % devices.size:
        raise InputError(f"config.batch_size ({config.batch_size}) must be divisible by the "
                         f"number of devices ({devices.size})")
    mesh = Mesh(devices, ("data",))
    replicated = NamedSharding(mesh, PartitionSpec())
    sharded = NamedSharding(mesh, PartitionSpec("data"))

    model = FSNet.from_config(config.model, score_maps=False)
    tx = make_optimizer(config)
    loss_fn = loss.fn  # the resolved training loss (training.losses.LossSpec)
    # Creating the checkpoint managers is the first collective (orbax's barrier): every process
    # must reach it within gloo's rendezvous time, whatever they did before at their own pace.
    wait_for_every_process("setup")
    ckpt = Checkpointer(workdir, int(config.keep_checkpoints))
    resume_step = ckpt.latest_step()
    init_vars = None
    if resume_step is None and config.init_from:
        init_vars = load_init_variables(config.init_from, config.model)
    # The state is made in place, replicated, by one program: made op by op and then placed,
    # it takes a small program per leaf shape (~70), compiled by each process. The random
    # initialisation (the large part to compile) is a program of its own in a plain run,
    # shared by every device layout; in a `jax.distributed` job it is part of the replicated
    # program (a single-device program is a different one on every process: it names its
    # device), so that jobs of any number of processes run the same initialisation (up to a
    # few float32 ulps: the plain run's program is compiled without LLVM optimisation).
    make_state = jax.jit(functools.partial(create_train_state, model, tx, int(config.seed)),
                         in_shardings=replicated, out_shardings=replicated)
    if resume_step is None:
        variables = init_vars
        if variables is None and not jax.distributed.is_initialized():
            variables = initial_variables(model, int(config.seed))
        state, data_state = make_state(variables), {"next_batch": 0}
    else:  # only the shapes: nothing to compute
        abstract = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=replicated),
            jax.eval_shape(make_state, None))
        state, data_state = ckpt.restore(abstract)
    key = _steps_key(config, loss, model, mesh)
    options = _step_compiler_options(config)
    if key not in _JITTED_STEPS:
        _JITTED_STEPS[key] = (
            # The step's optimizer from a copy of the settings in its key (not from `config`,
            # which a later run sharing these steps may change).
            jax.jit(make_train_step(model, functools.partial(
                        make_optimizer, ml_collections.ConfigDict(
                            {k: v for k, v in _optimizer_settings(config).items()
                             if v is not None})),
                        loss_fn),
                    in_shardings=(replicated, sharded, replicated),
                    out_shardings=(replicated, replicated), donate_argnums=0,
                    compiler_options=options),
            jax.jit(make_eval_step(model, loss_fn), in_shardings=(replicated, sharded),
                    out_shardings=replicated, compiler_options=options))
        while len(_JITTED_STEPS) > _JITTED_STEPS_KEPT:
            _JITTED_STEPS.popitem(last=False)
    _JITTED_STEPS.move_to_end(key)
    train_step, eval_step = _JITTED_STEPS[key]
    learning_rate = jax.make_array_from_callback(
        (), replicated, lambda _: np.asarray(config.learning_rate, np.float32))
    return StateSetup(mesh, replicated, sharded, state, data_state,
                      int(jax.device_get(state.step)), train_step, eval_step, ckpt, learning_rate)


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
        mean = {k: float(np.mean([m[k] for m in fetched])) for k in ("loss", "grad_norm",
                                                                     "pred_t", "pred_R")}
        self.writer.write(step, **mean, steps_per_s=self.window_steps / elapsed,
                          pairs_per_s=self.window_steps * self.batch_size / elapsed,
                          input_wait_share=self.window_wait / elapsed,
                          skipped_pairs=skipped_pairs)
        self.writer.flush()
        self.pending = []
        self.window_start, self.window_steps, self.window_wait = now, 0, 0.0
        return mean["loss"]


class PreemptionRequest:
    """SIGTERM / SIGINT during training -> stop at a step boundary every process agrees on.

    Within the `with` block the first SIGTERM or SIGINT only sets a flag (the current step
    finishes); a second one stops at once (KeyboardInterrupt, or death by SIGTERM) for a user who
    does not want to wait. `agreed()` is True on every process at the same step once any
    process has been signalled before it: one process alone reads its flag; several reduce
    their flags with `any_process` (`StateSetup.any_process`: one compiled max over every
    device, called by every process after every step).

    The handler only records the signal, whatever the main thread is doing (waiting in a
    collective, compiling, writing a checkpoint): the decision is taken at the next
    `agreed()`, so every process reaches the same collectives in the same order.
    JAX's own `multihost_utils.reached_preemption_sync_point` listens for SIGTERM in C++ (a
    handler that `jax.distributed.initialize` installs and this one replaces while active) and
    knows nothing of SIGINT or of a Python handler, so the flag is reduced here instead.

    Args:
      any_process: flag -> whether any process' flag is set (a collective); default: this
        process' flag alone.
    """

    def __init__(self, any_process: Callable[[bool], bool] = bool):
        self.signal: str | None = None
        self.any_process = any_process
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> PreemptionRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handle(self, signum, frame) -> None:
        if self.signal is not None:  # the second one: stop now (grain's workers follow)
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
        self.signal = signal.Signals(signum).name
        log.warning("%s received: finishing the current step, then saving a checkpoint",
                    self.signal)

    def agreed(self) -> bool:
        """Whether every process stops now (a collective when there are several)."""
        return self.any_process(self.signal is not None)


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
    loss = resolve_loss(config)  # a bad loss path fails here, before any data is made or read
    data = setup_data(config, workdir)
    if chief:
        write_json(workdir / CONFIG_NAME, _config_json(config))
    # From here on a SIGTERM / SIGINT is recorded, not fatal: one that arrives while the state
    # is restored or the step compiled stops the run after its first step (with several
    # processes it would otherwise be swallowed by JAX's own SIGTERM handler).
    with PreemptionRequest() as preemption:
        run = setup_state(config, workdir, loss)
        preemption.any_process = run.any_process
        ckpt, start = run.ckpt, run.start
        d = config.data
        common = dict(global_batch_size=int(config.batch_size),
                      image_size=int(config.model.image_size), loss=config.loss,
                      bin_edges=tuple(d.bin_edges),
                      hypotheses_per_pair=int(d.get("hypotheses_per_pair", 1)))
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
                                perturbation=perturbation, **common)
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
               "tensorboard": writer.tensorboard_backend, "preempted": preempted}
    if preempted:
        return summary
    if last_val:
        summary["final_validation"] = last_val
    if chief:
        _export(workdir, "model_last", config.model, _host_variables(state))
        write_json(workdir / SUMMARY_NAME, jsonable(summary))
        plot_curves(workdir)
    return summary


def _config_json(config: ml_collections.ConfigDict) -> dict[str, Any]:
    d = jsonable(config.to_dict())
    d["model"] = config_to_dict(config.model)
    return d

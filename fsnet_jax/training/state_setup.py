"""The model side of a training run (`setup_state`): the device mesh and shardings, the
replicated train state (fresh, fine-tuned from `config.init_from`, or restored from the newest
checkpoint), and the jitted train / eval steps, shared by runs of one process."""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import ml_collections
import numpy as np
import orbax.checkpoint as ocp
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from fsnet_jax.checkpoint.io import load_checkpoint
from fsnet_jax.errors import InputError
from fsnet_jax.models.fsnet import FSNet
from fsnet_jax.runtime.xla_options import CPU_FAST_COMPILE_OPTIONS
from fsnet_jax.training.checkpointing import Checkpointer
from fsnet_jax.training.distributed import wait_for_every_process
from fsnet_jax.training.losses import BUILTIN_PARAMS
from fsnet_jax.training.steps import make_eval_step, make_train_step
from fsnet_jax.training.train_state import (
    create_train_state,
    initial_variables,
    make_optimizer,
)


def load_init_variables(path: str, model_config: ml_collections.ConfigDict) -> dict[str, Any]:
    """{'params', 'batch_stats'} to fine-tune from: an official `.pth`, a converted checkpoint
    folder, or an earlier training workdir (its best checkpoint if any, else its latest; the
    moving average of its parameters if it kept one)."""

    p = Path(path)
    if (p / "checkpoints").is_dir():

        for sub in ("best", "checkpoints"):
            mngr = ocp.CheckpointManager((p / sub).absolute(), item_names=("state", "data"))
            step = mngr.latest_step()
            if step is not None:
                restored = mngr.restore(step, args=ocp.args.Composite(
                    state=ocp.args.StandardRestore()))["state"]
                mngr.close()
                # The weights that run validated and exported: its moving average if it kept one.
                params = restored.get("ema_params") or restored["params"]
                return {"params": params, "batch_stats": restored["batch_stats"]}
            mngr.close()
        raise InputError(f"config.init_from: {p} is a training workdir without checkpoints")
    if not p.exists():
        raise InputError(f"config.init_from: {p} does not exist (expected an official .pth, a "
                         "converted checkpoint folder or a training workdir)")
    _, variables = load_checkpoint(p, model_config)
    return variables



def _restore_matching(ckpt: Checkpointer, abstract: Any, step: int, workdir: Path,
                      ema_decay: float) -> tuple[Any, dict[str, int]]:
    """`ckpt.restore(abstract)`; a checkpoint whose state has another structure than this
    config's (a moving average kept or not, weight decay switched on or off, another model) is
    refused with an InputError naming the option, not orbax's tree difference alone."""
    try:
        return ckpt.restore(abstract)
    except ValueError as e:
        if "do not match" not in str(e):
            raise
        if "ema_params" in str(e):
            kept = "without" if ema_decay > 0 else "with"
            raise InputError(
                f"{workdir}: its checkpoint of step {step} was written {kept} a moving average "
                f"of the parameters, and config.ema_decay is {ema_decay:g}: resume with the "
                "run's own setting, or train into another --workdir") from e
        raise InputError(
            f"{workdir}: its checkpoint of step {step} holds a train state of another "
            "structure than this config makes (were config.model, config.weight_decay or "
            "config.ema_decay changed since it was written?): resume with the run's own "
            f"settings, or train into another --workdir. Orbax: {e}") from e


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
                   "adam_b1", "adam_b2", "adam_eps", "weight_decay")


def _optimizer_settings(config: ml_collections.ConfigDict) -> dict[str, Any]:
    """The `_OPTIMIZER_KEYS` of `config`, and total_steps for the cosine schedule (its length)."""
    optimizer = {k: config.get(k) for k in _OPTIMIZER_KEYS}
    if optimizer["lr_schedule"] == "cosine":
        optimizer["total_steps"] = config.total_steps
    return optimizer


def ema_decay_of(config: ml_collections.ConfigDict) -> float:
    """`config.ema_decay` (0 or absent: no moving average of the parameters), checked."""
    decay = float(config.get("ema_decay", 0.0))
    if not 0.0 <= decay < 1.0:
        raise InputError(f"config.ema_decay: expected 0 (none) or a decay in (0, 1), got {decay}")
    return decay


def _step_compiler_options(config: ml_collections.ConfigDict) -> dict[str, Any] | None:
    """XLA options of the training and evaluation steps: `config.cpu_fast_compile` on the CPU
    gives `xla_options.CPU_FAST_COMPILE_OPTIONS` (faster to compile, slower to run); else
    defaults."""
    if config.get("cpu_fast_compile") and jax.default_backend() == "cpu":
        return dict(CPU_FAST_COMPILE_OPTIONS)
    return None


def _steps_key(config: ml_collections.ConfigDict, loss: Any, model: FSNet, mesh: Mesh,
               terms: tuple = ()) -> tuple:
    """What `make_train_step` / `make_eval_step`'s programs depend on: the model (a hashable
    Flax module), the optimizer's settings (total_steps only for the cosine schedule; not the
    learning rate, an argument of the step), the loss and its parameters, the auxiliary terms
    and their weights, the moving average's decay, the mesh."""
    optimizer = _optimizer_settings(config)
    loss_settings = {"loss": loss.name, "loss_params": dict(config.get("loss_params") or {}),
                     **{k: config.get(k) for k in BUILTIN_PARAMS.get(loss.name, ())},
                     "loss_terms": [(t.name, t.weight) for t in terms],
                     "matching_warmup_steps": int(config.get("matching_warmup_steps", 0))}
    return (model, json.dumps(optimizer, sort_keys=True, default=str),
            json.dumps(loss_settings, sort_keys=True, default=str), ema_decay_of(config), mesh,
            json.dumps(_step_compiler_options(config), sort_keys=True))


def setup_state(config: ml_collections.ConfigDict, workdir: Path, loss: Any,
                terms: tuple = ()) -> StateSetup:
    """Mesh over every device, model, optimizer, loss (and auxiliary `terms`,
    `loss_terms.resolve_loss_terms`), compiled steps; resumes from the newest checkpoint in
    `workdir` (else starts fresh, from `config.init_from` if set)."""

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
    ema_decay = ema_decay_of(config)
    make_state = jax.jit(functools.partial(create_train_state, model, tx, int(config.seed),
                                           ema=ema_decay > 0),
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
        state, data_state = _restore_matching(ckpt, abstract, resume_step, workdir, ema_decay)
    key = _steps_key(config, loss, model, mesh, terms)
    options = _step_compiler_options(config)
    if key not in _JITTED_STEPS:
        _JITTED_STEPS[key] = (
            # The step's optimizer from a copy of the settings in its key (not from `config`,
            # which a later run sharing these steps may change).
            jax.jit(make_train_step(model, functools.partial(
                        make_optimizer, ml_collections.ConfigDict(
                            {k: v for k, v in _optimizer_settings(config).items()
                             if v is not None})),
                        loss_fn, tuple(terms), int(config.get("matching_warmup_steps", 0)),
                        ema_decay),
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


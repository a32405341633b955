"""The one pytree a training run carries, and how it is created."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from fsnet_jax.models.fsnet import FSNet, Geometry
from fsnet_jax.runtime.xla_options import CPU_FAST_COMPILE_OPTIONS


@flax.struct.dataclass
class TrainState:
    """Everything that changes during training, as one pytree (checkpointed as a whole).

    Attributes:
      step: [] int32, optimizer steps taken.
      params: float32 model parameters (also under bf16 compute).
      batch_stats: BatchNorm running statistics.
      opt_state: the optax optimizer state.
      rng: [2] uint32 PRNG key, split once per step (for stochastic layers and augmentation).
      ema_params: None, or (`config.ema_decay` > 0) the exponential moving average of `params`
        over the steps (`ema_update`): the weights the run validates and exports. None holds no
        leaves, so checkpoints of runs without it keep their structure.
    """

    step: jnp.ndarray
    params: Any
    batch_stats: Any
    opt_state: Any
    rng: jnp.ndarray
    ema_params: Any = None

    def variables(self) -> dict[str, Any]:
        """{'params', 'batch_stats'} to evaluate and export (what `FSNet.apply` and
        `FSNetScorer` take): the moving average of the parameters when the run keeps one, else
        the parameters; the running BatchNorm statistics either way."""
        params = self.params if self.ema_params is None else self.ema_params
        return {"params": params, "batch_stats": self.batch_stats}


def ema_update(ema_params: Any, params: Any, step: jnp.ndarray, decay: float) -> Any:
    """The moving average after a step: `d * ema + (1 - d) * params`, where `params` are the
    parameters after the step and `d = min(decay, (1 + step) / (10 + step))` (`step`: [] int,
    the steps taken before it). The ramp keeps the average from holding on to the random
    initialisation for about 1 / (1 - decay) steps (TensorFlow's ExponentialMovingAverage with
    num_updates)."""
    t = jnp.asarray(step, jnp.float32)
    d = jnp.minimum(jnp.float32(decay), (1.0 + t) / (10.0 + t))
    return jax.tree.map(lambda e, p: d * e + (1.0 - d) * p, ema_params, params)


def learning_rate_schedule(config: ml_collections.ConfigDict,
                           learning_rate: float | jnp.ndarray | None = None) -> optax.Schedule:
    """The learning rate per step: the paper's constant `learning_rate`, or (`lr_schedule` =
    'cosine') a cosine decay to `learning_rate * lr_final_fraction` at `total_steps`; either
    after an optional linear warm-up of `warmup_steps`.

    `learning_rate` (default `config.learning_rate`) may be a traced [] float32: the train step
    takes it as an argument, so that runs differing only in it share one compiled program.
    """
    lr = float(config.learning_rate) if learning_rate is None else learning_rate
    warmup = int(config.get("warmup_steps", 0))
    kind = str(config.get("lr_schedule", "constant"))
    if kind == "constant":
        main = optax.constant_schedule(lr)
    elif kind == "cosine":
        decay = max(int(config.total_steps) - warmup, 1)
        main = optax.cosine_decay_schedule(lr, decay, float(config.get("lr_final_fraction", 0.0)))
    else:
        raise ValueError(f"config.lr_schedule: expected 'constant' or 'cosine', got {kind!r}")
    if warmup > 0:
        return optax.join_schedules([optax.linear_schedule(0.0, lr, warmup), main], [warmup])
    return main


def make_optimizer(config: ml_collections.ConfigDict,
                   learning_rate: float | jnp.ndarray | None = None
                   ) -> optax.GradientTransformation:
    """Adam (the paper: lr 1e-4, constant) with the `learning_rate_schedule`, optional
    decoupled weight decay (AdamW) and optional global-norm clipping. The state's structure
    does not depend on the learning rate, so `tx.init` of any `learning_rate` makes the state
    that the train step's `tx` updates.

    Config fields: learning_rate (unless `learning_rate` is given, possibly traced), lr_schedule,
    lr_final_fraction, warmup_steps (0 = none), total_steps, grad_clip_norm (0 = none), adam_b1,
    adam_b2, adam_eps, weight_decay (0 = none: plain Adam, whose state checkpoints written
    before the option hold; else each step subtracts `lr * weight_decay * w` from every kernel
    `w`, the parameters of two or more axes, not from biases or normalisation scales).
    """
    schedule = learning_rate_schedule(config, learning_rate)
    b1, b2 = float(config.get("adam_b1", 0.9)), float(config.get("adam_b2", 0.999))
    eps = float(config.get("adam_eps", 1e-8))
    weight_decay = float(config.get("weight_decay", 0.0))
    if weight_decay < 0:
        raise ValueError(f"config.weight_decay: expected >= 0, got {weight_decay}")
    if weight_decay > 0:
        adam = optax.adamw(schedule, b1=b1, b2=b2, eps=eps, weight_decay=weight_decay,
                           mask=_kernels)
    else:
        adam = optax.adam(schedule, b1=b1, b2=b2, eps=eps)
    clip = float(config.get("grad_clip_norm", 0.0))
    return optax.chain(optax.clip_by_global_norm(clip), adam) if clip > 0 else adam


def _kernels(params: Any) -> Any:
    """True for the parameters weight decay applies to: kernels (two or more axes)."""
    return jax.tree.map(lambda p: jnp.ndim(p) >= 2, params)


def dummy_inputs(image_size: int, batch: int = 1) -> tuple:
    """Inputs of the right shapes for `FSNet.init` (square images, identity geometry)."""
    img = jnp.zeros((batch, image_size, image_size, 3), jnp.float32)
    f = jnp.broadcast_to(jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
                         (batch, 3, 3))
    z, o = jnp.zeros((batch, 2)), jnp.ones((batch, 2))
    return img, img, f, Geometry(z, o, z, o)


def _rngs(seed: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(initialisation key, training key) of a run's seed."""
    init_rng, train_rng = jax.random.split(jax.random.PRNGKey(seed))
    return init_rng, train_rng


def initial_variables(model: FSNet, seed: int) -> dict[str, Any]:
    """{'params', 'batch_stats'} of a fresh model: the random initialisation from `seed`.

    Compiled, on the default device: op-by-op initialisation of the whole network is many times
    slower than compiling it, and the program (large on the CPU: one threefry per parameter)
    does not depend on the device mesh, so one persistent-cache entry serves every topology.
    """
    args = (_rngs(seed)[0], *dummy_inputs(model.image_size))
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(args)):
        # Traced (the trainer's shape-only state on resume, the replicated program of a
        # `jax.distributed` job): part of the caller's program, which a compiled one cannot be.
        return model.init(*args)
    return _compiled_init(model)(*args)


# The initialisation runs once per run, so on the CPU its program is compiled with
# `xla_options.CPU_FAST_COMPILE_OPTIONS` (tiny test model: 14 CPU s; 111 s with XLA's defaults,
# measured on an earlier day); the parameters it draws differ from the optimised program's by at
# most a few float32 ulps. Other backends keep their defaults. The same options serve the training
# steps of `config.cpu_fast_compile` (trainer).


@functools.lru_cache(maxsize=4)
def _compiled_init(model: FSNet) -> Callable:
    """`model.init` compiled for `dummy_inputs`, once per model configuration and process (Flax
    modules hash by their fields), so that repeated train() calls do not trace the network
    again."""
    lowered = jax.jit(model.init).lower(_rngs(0)[0], *dummy_inputs(model.image_size))
    options = CPU_FAST_COMPILE_OPTIONS if jax.default_backend() == "cpu" else None
    return lowered.compile(compiler_options=options)


def create_train_state(model: FSNet, tx: optax.GradientTransformation, seed: int,
                       variables: dict[str, Any] | None = None, ema: bool = False
                       ) -> TrainState:
    """A fresh state: `variables` (fine-tuning, or `initial_variables`) or a random
    initialisation from `seed`. Jit it with the state's sharding as `out_shardings` to make it
    in place (one small program) when `variables` are given.

    Args:
      model: the FSNet module.
      tx: the optimizer.
      seed: initialisation and training RNG seed.
      variables: optional {'params', 'batch_stats'} to start from (shapes must match `model`).
      ema: keep a moving average of the parameters (`TrainState.ema_params`), starting at them.
    """
    if variables is None:
        fresh = initial_variables(model, seed)
    else:
        want = jax.tree.map(lambda x: x.shape, jax.eval_shape(
            model.init, _rngs(seed)[0], *dummy_inputs(model.image_size)))
        got = jax.tree.map(lambda x: tuple(np.shape(x)), dict(variables))
        if jax.tree.structure(want) != jax.tree.structure(got) or want != got:
            raise ValueError("config.init_from: its variables do not match config.model "
                             "(different architecture?)")
        fresh = variables
    params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), fresh["params"])
    batch_stats = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), fresh["batch_stats"])
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, batch_stats=batch_stats,
                      opt_state=tx.init(params), rng=_rngs(seed)[1],
                      ema_params=jax.tree.map(jnp.copy, params) if ema else None)

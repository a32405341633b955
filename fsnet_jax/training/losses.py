"""The training losses of the paper and its ablation (Table "Loss function ablation").

Every loss maps the model's [B, 2] output and the batch's ground truth to [B] per-example losses;
the step averages them. The output channels keep the model's meaning, (translation, rotation):
- `soft_l1` (the paper, Eq. 3): |g(e_t_gt) - g(e_t)| + |g(e_R_gt) - g(e_R)|, g(x) = tanh(x / t_s),
  t_s = 25 degrees, so errors above ~40 degrees are softly clamped.
- `l1`: the same without the clamp, |e_t_gt - e_t| + |e_R_gt - e_R| (degrees).
- `ce` (appendix): channel 0 is the logit of f = P(hypothesis correct), label y = max(e_R, e_t) <
  10 degrees, loss -(1 + f)^w [y log f + (1 - y) log(1 - f)] with w = 2.
- `re1`: channel 0 regresses the hypothesis' mean Sampson error over the dense ground truth (RE1,
  pixels) with the paper's soft clamp at `re1_scale` pixels; channel 1 is not supervised.

`fsnet_jax.ranking.selection_cost` says, per loss, which hypothesis the model prefers (smallest
cost; `ranking` holds the rule so that evaluation need not import training).

The registry (`resolve_loss`) holds these four and any user loss named by import path,
`--config.loss=my_pkg.my_losses:pose_l2`: a function `fn(pred [B, 2], batch, **params) -> [B]`
where `batch` holds at least `err_t`, `err_R` (degrees) and `re1` (pixels) as [B] arrays and
`params` is `config.loss_params` (empty by default; a config file adds the keys its loss takes,
e.g. `c.loss_params = ml_collections.ConfigDict({"alpha": 2.0})`, then
`--config.loss_params.alpha=3` overrides them). Its selection cost, `--config.loss_selection=
my_pkg.my_losses:pose_cost` (`fn(pred [N, 2]) -> [N]`, NumPy in, smallest = preferred), defaults
to the smallest max of the two outputs. Both are imported and called on a dummy batch when the
loss is resolved, so a bad path or a failing function is an `InputError` naming it before any
data is generated or read. Built-in losses read their hyper-parameters from the top-level keys
listed in `BUILTIN_PARAMS`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fsnet_jax.errors import InputError
from fsnet_jax.ranking import SELECTION_COSTS, max_error_cost

LOSSES = ("soft_l1", "l1", "ce", "re1")
# The top-level config keys each built-in loss reads (all in `defaults.base_config`).
BUILTIN_PARAMS = {"soft_l1": ("soft_l1_scale",), "l1": (), "ce": ("ce_threshold",
                                                                  "ce_weight_power"),
                  "re1": ("re1_scale",)}


def soft_l1(pred: jnp.ndarray, err_t: jnp.ndarray, err_R: jnp.ndarray,
            t_s: float = 25.0) -> jnp.ndarray:
    """The paper's loss: soft-clamped L1 on both pose errors.

    Args:
      pred: [B, 2] predicted (e_t, e_R), degrees.
      err_t, err_R: [B] ground-truth errors, degrees.
      t_s: soft-clamp scale, degrees.

    Returns:
      [B] losses (dimensionless, each term in [0, 2)).
    """
    def g(x):
        return jnp.tanh(x / t_s)

    return jnp.abs(g(err_t) - g(pred[:, 0])) + jnp.abs(g(err_R) - g(pred[:, 1]))


def l1(pred: jnp.ndarray, err_t: jnp.ndarray, err_R: jnp.ndarray) -> jnp.ndarray:
    """Plain L1 on both pose errors: [B, 2] prediction, [B] truth (degrees) -> [B] degrees."""
    return jnp.abs(err_t - pred[:, 0]) + jnp.abs(err_R - pred[:, 1])


def ce(pred: jnp.ndarray, err_t: jnp.ndarray, err_R: jnp.ndarray, threshold: float = 10.0,
       weight_power: float = 2.0) -> jnp.ndarray:
    """Confidence-weighted binary cross-entropy of the appendix.

    Args:
      pred: [B, 2]; channel 0 is the logit z of f = sigmoid(z) = P(max(e_R, e_t) < threshold).
      err_t, err_R: [B] ground-truth errors, degrees.
      threshold: label threshold, degrees (10 in the paper).
      weight_power: w in (1 + f)^w (2 in the paper).

    Returns:
      [B] losses, nats times the weight.
    """
    z = pred[:, 0]
    y = (jnp.maximum(err_t, err_R) < threshold).astype(z.dtype)
    f = jax.nn.sigmoid(z)
    # log f and log(1 - f) from the logit: finite even where f rounds to 0 or 1.
    nll = -(y * jax.nn.log_sigmoid(z) + (1.0 - y) * jax.nn.log_sigmoid(-z))
    return (1.0 + f) ** weight_power * nll


def re1(pred: jnp.ndarray, re1_gt: jnp.ndarray, scale: float = 10.0) -> jnp.ndarray:
    """Soft-clamped L1 on the RE1 (dense mean Sampson error) of the hypothesis.

    Args:
      pred: [B, 2]; channel 0 is the predicted RE1, pixels.
      re1_gt: [B] ground-truth RE1, pixels (finite).
      scale: soft-clamp scale, pixels.

    Returns:
      [B] losses in [0, 1).
    """
    return jnp.abs(jnp.tanh(re1_gt / scale) - jnp.tanh(pred[:, 0] / scale))


def ignore_labels(pred: jnp.ndarray, batch: Mapping[str, jnp.ndarray]) -> jnp.ndarray:
    """A sanity check for ablations, not a loss to train with: it ignores the ground truth and
    pulls both outputs to 45 degrees, so a model trained with it ranks hypotheses by chance. An
    ablation must put it clearly below the paper's loss (its interval excludes 0); by import
    path, `--config.loss=fsnet_jax.training.losses:ignore_labels`.

    Returns:
      [B] |e_t - 45| + |e_R - 45| (degrees).
    """
    return jnp.abs(pred[:, 0] - 45.0) + jnp.abs(pred[:, 1] - 45.0)


@dataclass(frozen=True)
class LossSpec:
    """A resolved training loss.

    Attributes:
      name: the config's `loss` (a built-in name or `module.path:function`).
      fn: fn(pred [B, 2], batch with 'err_t', 'err_R' (degrees), 're1' (pixels) [B]) -> [B],
        its hyper-parameters bound.
      selection: fn(pred [N, 2]) -> [N] cost, smallest = the hypothesis the model prefers.
      selection_name: the built-in loss name or the import path `selection` came from.
    """

    name: str
    fn: Callable[[jnp.ndarray, Mapping[str, Any]], jnp.ndarray]
    selection: Callable[[Any], Any]
    selection_name: str


def _builtin_loss(name: str, config: Mapping[str, Any]) -> Callable:
    if name == "soft_l1":
        t_s = float(config["soft_l1_scale"])
        return lambda p, b: soft_l1(p, b["err_t"], b["err_R"], t_s)
    if name == "l1":
        return lambda p, b: l1(p, b["err_t"], b["err_R"])
    if name == "ce":
        thr, w = float(config["ce_threshold"]), float(config["ce_weight_power"])
        return lambda p, b: ce(p, b["err_t"], b["err_R"], thr, w)
    scale = float(config["re1_scale"])
    return lambda p, b: re1(p, b["re1"], scale)


def import_function(path: str, key: str) -> Callable:
    """The function at `module.path:function` (or `module.path.function`).

    Raises:
      InputError: naming `key` and `path` when the module does not import, lacks the attribute,
        or the attribute is not callable.
    """
    module_name, sep, attr = path.partition(":")
    if not sep:
        module_name, _, attr = path.rpartition(".")
    if not module_name or not attr:
        raise InputError(f"{key}: {path!r} is neither a built-in loss {LOSSES} nor an import "
                         "path 'module.path:function'")
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # noqa: BLE001 - any import failure is the user's path
        raise InputError(f"{key}: cannot import module {module_name!r} of {path!r} "
                         f"({type(err).__name__}: {err})") from err
    fn = getattr(module, attr, None)
    if fn is None:
        raise InputError(f"{key}: module {module_name!r} has no attribute {attr!r} ({path!r})")
    if not callable(fn):
        raise InputError(f"{key}: {path!r} is a {type(fn).__name__}, not a function")
    return fn


def dummy_batch(size: int = 3) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
    """A ([B, 2] prediction, batch) pair with plausible values, to check a loss at start-up."""
    pred = jnp.array([[1.0, 2.0], [30.0, 5.0], [90.0, 120.0]], jnp.float32)[:size]
    batch = {"err_t": jnp.array([0.5, 20.0, 80.0], jnp.float32)[:size],
             "err_R": jnp.array([1.0, 4.0, 150.0], jnp.float32)[:size],
             "re1": jnp.array([0.3, 8.0, 40.0], jnp.float32)[:size]}
    return pred, batch


def _check(fn: Callable, args: tuple, expected: int, key: str, path: str, jit: bool) -> None:
    try:
        out = jax.jit(fn)(*args) if jit else fn(*args)
        out = np.asarray(out)
    except Exception as err:  # noqa: BLE001 - the user's function failed; say which one
        raise InputError(f"{key}: {path!r} fails on a dummy batch of {expected} examples "
                         f"({type(err).__name__}: {err})") from err
    if out.shape != (expected,):
        raise InputError(f"{key}: {path!r} returns shape {out.shape} on a dummy batch of "
                         f"{expected} examples; expected [{expected}] (one value per example)")
    if not np.isfinite(out).all():
        raise InputError(f"{key}: {path!r} returns non-finite values on a dummy batch: {out}")


def resolve_loss(config: Mapping[str, Any]) -> LossSpec:
    """The loss and selection cost the config names, checked on a dummy batch.

    Args:
      config: the training config: `loss`, optional `loss_selection` ('' = the loss's own) and
        `loss_params` (keyword arguments of a user loss), and the built-in losses' keys
        (`BUILTIN_PARAMS`).

    Returns:
      The `LossSpec`; its `fn` is jit-compatible (checked under `jax.jit`).

    Raises:
      InputError: an unknown name, a path that does not import, or a function that fails, has
        the wrong output shape or non-finite output on the dummy batch; the message names the
        config key and the path.
    """
    name = str(config["loss"])
    params = dict(config.get("loss_params") or {})
    if name in LOSSES:
        if params:
            raise InputError(f"config.loss_params: {sorted(params)} given, but the built-in loss "
                             f"{name!r} reads {BUILTIN_PARAMS[name] or 'no parameters'} "
                             "(top-level config keys)")
        fn = _builtin_loss(name, config)
    else:
        user = import_function(name, "config.loss")

        def fn(p, b, _user=user, _params=params):
            return _user(p, b, **_params)

    pred, batch = dummy_batch()
    _check(fn, (pred, batch), pred.shape[0], "config.loss", name, jit=True)
    selection_name = str(config.get("loss_selection") or "")
    if selection_name in LOSSES:
        selection = SELECTION_COSTS[selection_name]
    elif selection_name:
        selection = import_function(selection_name, "config.loss_selection")
    else:
        selection = SELECTION_COSTS.get(name, max_error_cost)
        selection_name = name if name in LOSSES else "max_error_cost"
    _check(selection, (np.asarray(pred),), pred.shape[0], "config.loss_selection",
           selection_name, jit=False)
    return LossSpec(name, fn, selection, selection_name)


def make_loss(config: Mapping[str, Any]) -> Callable[[jnp.ndarray, Mapping[str, Any]],
                                                     jnp.ndarray]:
    """The per-example loss the config names (`resolve_loss(config).fn`).

    Args:
      config: the training config (`loss`, `loss_params` and the built-ins' keys).

    Returns:
      fn(pred [B, 2], batch with 'err_t', 'err_R', 're1' [B]) -> [B] float32.
    """
    return resolve_loss(config).fn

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

`selection_cost` says, per loss, which hypothesis the model prefers (smallest cost).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

LOSSES = ("soft_l1", "l1", "ce", "re1")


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


def make_loss(config: Mapping[str, Any]) -> Callable[[jnp.ndarray, Mapping[str, Any]],
                                                     jnp.ndarray]:
    """The per-example loss the config names.

    Args:
      config: the training config (`loss`, `soft_l1_scale`, `ce_threshold`, `ce_weight_power`,
        `re1_scale`).

    Returns:
      fn(pred [B, 2], batch with 'err_t', 'err_R', 're1' [B]) -> [B] float32.
    """
    name = config["loss"]
    if name == "soft_l1":
        t_s = float(config["soft_l1_scale"])
        return lambda p, b: soft_l1(p, b["err_t"], b["err_R"], t_s)
    if name == "l1":
        return lambda p, b: l1(p, b["err_t"], b["err_R"])
    if name == "ce":
        thr, w = float(config["ce_threshold"]), float(config["ce_weight_power"])
        return lambda p, b: ce(p, b["err_t"], b["err_R"], thr, w)
    if name == "re1":
        scale = float(config["re1_scale"])
        return lambda p, b: re1(p, b["re1"], scale)
    raise ValueError(f"config.loss: expected one of {LOSSES}, got {name!r}")


def selection_cost(pred: Any, loss: str) -> Any:
    """Per-hypothesis cost whose minimum is the hypothesis the model prefers.

    Args:
      pred: [N, 2] model outputs (NumPy or JAX).
      loss: the loss the model was trained with.

    Returns:
      [N]: max(e_t, e_R) for `soft_l1` / `l1` (degrees), -logit for `ce`, predicted RE1 for `re1`.
    """
    if loss in ("soft_l1", "l1"):
        return pred.max(axis=1)
    if loss == "ce":
        return -pred[:, 0]
    if loss == "re1":
        return pred[:, 0]
    raise ValueError(f"loss: expected one of {LOSSES}, got {loss!r}")

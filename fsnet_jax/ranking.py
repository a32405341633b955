"""Ranking hypotheses: the selection-cost rule of a model's outputs and the one argmax.

Below `training`, `evaluation` and the scorer, so that each asks the same module which hypothesis a
model prefers:
- `max_error_cost`: the paper's rule, the smallest predicted max(e_t, e_R) wins (degrees, lower
  is better); the default selection cost of every loss that predicts both errors.
- `SELECTION_COSTS`, `selection_cost`: the cost each built-in training loss ranks by (`ce`: the
  negated logit of "correct"; `re1`: the predicted RE1), or a resolved loss' own.
- `best_index`: the row with the highest score, NaN counting as worst (`selection.select`, the
  evaluation's methods, validation and `best_hypothesis` all use it).
- `best_hypothesis`: FSNet's preferred hypothesis with its predicted errors.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from fsnet_jax.errors import InputError


def max_error_cost(pred: Any) -> Any:
    """[N, 2] predicted (e_t, e_R) -> [N] max of the two (degrees; NumPy or JAX, NaN stays NaN):
    the default selection cost, lower is better."""
    return pred.max(axis=-1)


def _negated_logit(pred: Any) -> Any:
    return -pred[:, 0]


def _first_output(pred: Any) -> Any:
    return pred[:, 0]


# The selection cost of each built-in training loss (`training.losses.LOSSES`).
SELECTION_COSTS: dict[str, Callable[[Any], Any]] = {
    "soft_l1": max_error_cost, "l1": max_error_cost, "ce": _negated_logit, "re1": _first_output,
}


def selection_cost(pred: Any, loss: Any) -> Any:
    """Per-hypothesis cost whose minimum is the hypothesis the model prefers.

    Args:
      pred: [N, 2] model outputs (NumPy or JAX).
      loss: the built-in loss the model was trained with (a `SELECTION_COSTS` key), a resolved
        loss (`training.losses.LossSpec`: its `selection`), or a function fn(pred [N, 2]) -> [N].

    Returns:
      [N]: max(e_t, e_R) for `soft_l1` / `l1` (degrees), -logit for `ce`, predicted RE1 for
      `re1`, else what the spec's / the given selection function returns.
    """
    selection = getattr(loss, "selection", None)
    if callable(selection):
        return selection(pred)
    if callable(loss):
        return loss(pred)
    if loss in SELECTION_COSTS:
        return SELECTION_COSTS[loss](pred)
    raise ValueError(f"loss: expected one of {tuple(SELECTION_COSTS)}, a LossSpec or a "
                     f"function, got {loss!r}")


def best_index(scores: Any) -> int:
    """The row with the highest score, NaN counting as worst: the one argmax rule of every
    method.

    Args:
      scores: [H] scores, higher is better (H >= 1).
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    return int(np.argmax(np.where(np.isfinite(scores), scores, -np.inf)))


class BestHypothesis(NamedTuple):
    """The hypothesis FSNet prefers: smallest predicted max(e_t, e_R)."""

    index: int
    error_t: float  # predicted translation error, degrees
    error_R: float  # predicted rotation error, degrees
    error: float  # max of the two, degrees


def best_hypothesis(predictions: Any) -> BestHypothesis:
    """The hypothesis with the smallest predicted max(e_t, e_R); NaN rows never win.

    Args:
      predictions: [N, 2] (translation, rotation) predicted errors, degrees (`FSNetScorer`'s
        score methods).

    Raises:
      InputError: for an empty or mis-shaped array, or when every row is NaN.
    """
    p = np.asarray(predictions, np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] == 0:
        raise InputError(f"predictions: expected a non-empty [N, 2] array, got {p.shape}")
    err = max_error_cost(p)
    if not np.isfinite(err).any():
        raise InputError("predictions: every hypothesis scored NaN; nothing to select")
    i = best_index(-err)
    return BestHypothesis(i, float(p[i, 0]), float(p[i, 1]), float(err[i]))

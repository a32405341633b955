"""Auxiliary loss terms: denser supervision added to the paper's pose-error loss, never instead.

The paper supervises FSNet with four scalars per pair and step (two predicted errors of one
hypothesis). An auxiliary term adds supervision from the pair's dense ground truth, on the
model's intermediate outputs. Terms are listed in `config.loss_terms`, name -> weight
(`ml_collections.ConfigDict({"dual_softmax_matching": 1.0})`; weight 0 switches a term off, so a
sweep can compare `--sweep loss_terms.dual_softmax_matching=0,1`). The training objective is
`mean(loss(pred, batch)) + sum_i weight_i * term_i(outputs, batch)`.

A term is `fn(outputs, batch) -> []` (a scalar, already averaged), where
- `outputs` holds `pred` [N, 2] (e_t, e_R, degrees) and the pair features after the shared
  attention layers, `feat_a`, `feat_b` [B, h, w, C] (`models.fsnet.PairFeatures`);
- `batch` holds the training batch, and `match_ab`, `match_ba` [B, h * w] int32 when the term
  asks for matches (`needs_matches`): for each cell of A's (B's) feature map, the flat index of
  the cell of the other map holding its depth-derived match, -1 where there is none
  (`training.line_coverage.feature_map_matches`; the pools need depth paths).

A user term is given by import path: `ml_collections.ConfigDict({"my_term": {"fn":
"my_pkg.terms:my_term", "weight": 0.5, "needs_matches": True}})`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fsnet_jax.errors import InputError
from fsnet_jax.training.losses import import_function

MATCH_KEYS = ("match_ab", "match_ba")


def dual_softmax_log_probabilities(feat_a: jnp.ndarray, feat_b: jnp.ndarray,
                                   temperature: float = 0.1) -> jnp.ndarray:
    """log P of LoFTR's dual-softmax matching between two feature maps.

    Args:
      feat_a, feat_b: [B, h, w, C] features.
      temperature: softmax temperature of the similarities (LoFTR: 0.1).
    Returns:
      [B, h * w, h * w] float32 log P(i <-> j) = log softmax_j(S)[i, j] + log softmax_i(S)[i, j],
      S = <f_a(i), f_b(j)> / (C * temperature).
    """
    b, h, w, c = feat_a.shape
    fa = feat_a.reshape(b, h * w, c).astype(jnp.float32)
    fb = feat_b.reshape(b, h * w, c).astype(jnp.float32)
    sim = jnp.einsum("bic,bjc->bij", fa, fb) / (c * temperature)
    return jax.nn.log_softmax(sim, axis=2) + jax.nn.log_softmax(sim, axis=1)


def dual_softmax_matching(outputs: Mapping[str, jnp.ndarray], batch: Mapping[str, jnp.ndarray],
                          temperature: float = 0.1) -> jnp.ndarray:
    """Cross-entropy of the depth-derived matches under dual-softmax matching (LoFTR's coarse
    loss) on the features after the shared attention layers, both directions.

    Returns:
      [] float32: the mean of -log P over every cell with a match (A's cells toward B and B's
      toward A); 0 when the batch has none.
    """
    logp = dual_softmax_log_probabilities(outputs["feat_a"], outputs["feat_b"], temperature)
    total, count = jnp.float32(0.0), jnp.float32(0.0)
    for key, lp in (("match_ab", logp), ("match_ba", jnp.swapaxes(logp, 1, 2))):
        target = batch[key]
        valid = target >= 0
        picked = jnp.take_along_axis(lp, jnp.maximum(target, 0)[..., None], axis=2)[..., 0]
        total = total - jnp.sum(jnp.where(valid, picked, 0.0))
        count = count + jnp.sum(valid)
    return total / jnp.maximum(count, 1.0)


# name -> (function, needs the batch's matches)
BUILTIN_TERMS: dict[str, tuple[Callable[..., jnp.ndarray], bool]] = {
    "dual_softmax_matching": (dual_softmax_matching, True),
}


@dataclass(frozen=True)
class LossTerm:
    """A resolved auxiliary term: `fn(outputs, batch) -> []`, its weight and what it needs."""

    name: str
    fn: Callable[[Mapping[str, jnp.ndarray], Mapping[str, jnp.ndarray]], jnp.ndarray]
    weight: float
    needs_matches: bool


def resolve_loss_terms(config: Mapping[str, Any]) -> tuple[LossTerm, ...]:
    """The auxiliary terms of `config.loss_terms` with a non-zero weight.

    Raises:
      InputError naming the entry for an unknown name, a bad weight or a user term that does not
      import.
    """
    entries = config.get("loss_terms") or {}
    terms = []
    for name, value in dict(entries).items():
        key = f"config.loss_terms.{name}"
        if isinstance(value, Mapping) or hasattr(value, "to_dict"):
            spec = dict(value)
            if "fn" not in spec:
                raise InputError(f"{key}: expected a weight or {{fn, weight, needs_matches}}, "
                                 f"got {spec}")
            fn = import_function(str(spec["fn"]), key)
            weight, needs = spec.get("weight", 1.0), bool(spec.get("needs_matches", False))
        elif name in BUILTIN_TERMS:
            (fn, needs), weight = BUILTIN_TERMS[name], value
        else:
            raise InputError(f"{key}: unknown loss term; expected one of {sorted(BUILTIN_TERMS)} "
                             "or {fn: 'module.path:function', weight: w}")
        try:
            weight = float(weight)
        except (TypeError, ValueError) as err:
            raise InputError(f"{key}: expected a number as weight, got {weight!r}") from err
        if not np.isfinite(weight) or weight < 0:
            raise InputError(f"{key}: expected a finite weight >= 0, got {weight}")
        if weight > 0:
            terms.append(LossTerm(name, fn, weight, needs))
    return tuple(terms)


def needs_matches(terms: tuple[LossTerm, ...]) -> bool:
    """Whether any term needs `match_ab` / `match_ba` in the batch."""
    return any(t.needs_matches for t in terms)


def total_terms(terms: tuple[LossTerm, ...], outputs: Mapping[str, jnp.ndarray],
                batch: Mapping[str, jnp.ndarray]) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
    """(sum of weight * term, {term name: its unweighted value}) for the step's metrics."""
    values = {t.name: jnp.asarray(t.fn(outputs, batch), jnp.float32) for t in terms}
    total = sum((t.weight * values[t.name] for t in terms), jnp.float32(0.0))
    return total, values

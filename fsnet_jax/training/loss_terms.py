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
- `batch` holds the training batch, and when the term asks for matches (`needs_matches`;
  the pools need depth paths): `match_ab`, `match_ba` [B, h * w] int32, for each cell of A's
  (B's) feature map the flat index of the cell of the other map holding its depth-derived match,
  -1 where there is none (`training.line_coverage.feature_map_matches`); `match_xy_ab`,
  `match_xy_ba` [B, h * w, 2] the matches themselves (x, y map pixels, NaN: none);
  `fundamental_gt` [B, 3, 3] the ground truth (original pixels);
- with `needs_attention`, `outputs` also holds the epipolar layer on the ground-truth
  hypothesis (`FSNet.epipolar_attention`): `logits_ab`, `logits_ba` [B, Q, D, H],
  `samples_in_b`, `samples_in_a` [B, Q, D, 2] and `query_cells` [Q].

A user term is given by import path: `ml_collections.ConfigDict({"my_term": {"fn":
"my_pkg.terms:my_term", "weight": 0.5, "needs_matches": True, "needs_attention": False}})`.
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


def pair_ranking(outputs: Mapping[str, jnp.ndarray], batch: Mapping[str, jnp.ndarray],
                 margin: float = 2.0, temperature_deg: float = 5.0) -> jnp.ndarray:
    """Logistic ranking of each pair's hypotheses by their dense epipolar error (RE1).

    Selection only compares the hypotheses of one pair, and RE1 (the mean Sampson error of the
    depth-derived matches) is what the epipolar attention can see, while two hypotheses of
    equal pose error can differ by pixels. For every two hypotheses i, j of a pair whose RE1
    differ by more than `margin` times, the term is softplus((c_i - c_j) / temperature_deg) with
    i the one of lower RE1 and c = max(e_t, e_R) the selection cost (`ranking.max_error_cost`):
    the model is pushed to rank the better hypothesis first, by the cost it is selected with.

    Args:
      outputs: `pred` [B * k, 2] predicted (e_t, e_R), degrees, pair-major.
      batch: `re1` [B * k] pixels (0 where unknown: such hypotheses take no part) and `image_a`
        [B, S, S, 3] (for k).
      margin: the RE1 ratio above which two hypotheses are ranked (unitless, > 1).
      temperature_deg: the cost difference, degrees, over which the logistic saturates.
    Returns:
      [] float32: the mean over the ranked couples; 0 when there is none.
    """
    pred = outputs["pred"]
    num_pairs = batch["image_a"].shape[0]
    k = pred.shape[0] // num_pairs
    cost = pred.max(axis=-1).reshape(num_pairs, k)
    re1 = batch["re1"].reshape(num_pairs, k).astype(jnp.float32)
    known = re1 > 0
    log_re1 = jnp.log(jnp.where(known, re1, 1.0))
    # better[b, i, j]: i's RE1 is below j's by more than the margin.
    better = ((log_re1[:, None, :] - log_re1[:, :, None]) > jnp.log(margin)) \
        & known[:, :, None] & known[:, None, :]
    loss = jax.nn.softplus((cost[:, :, None] - cost[:, None, :]) / temperature_deg)
    count = jnp.sum(better)
    return jnp.sum(jnp.where(better, loss, 0.0)) / jnp.maximum(count, 1).astype(jnp.float32)


def epipolar_attention_matching(outputs: Mapping[str, jnp.ndarray],
                                batch: Mapping[str, jnp.ndarray],
                                sigma: float = 0.5) -> jnp.ndarray:
    """Cross-entropy of the epipolar attention on the ground-truth hypothesis toward each query's
    depth-derived match, both directions.

    On the true lines the match lies on a query's line; the target over the D samples is
    softmax(-d^2 / (2 sigma^2)) of their distances d to the match (feature-map pixels), the
    prediction the softmax of the head-averaged logits. This teaches the layer the paper relies
    on (a line through the match gives a peaked attention, a line that misses it cannot), with
    sub-sample precision the soft-L1 loss on four scalars never asks for.

    Args:
      outputs: `logits_ab`, `logits_ba` [B, Q, D, H], `samples_in_b`, `samples_in_a`
        [B, Q, D, 2], `query_cells` [Q] (`FSNet.epipolar_attention` on `fundamental_gt`).
      batch: `match_xy_ab`, `match_xy_ba` [B, h * w, 2] map pixels (NaN: none).
      sigma: width of the target, feature-map pixels.
    Returns:
      [] float32: the mean over the queries whose match has a sample within 1 map pixel; 0 when
      there is none.
    """
    cells = outputs["query_cells"]
    total, count = jnp.float32(0.0), jnp.float32(0.0)
    for logits, samples, key in ((outputs["logits_ab"], outputs["samples_in_b"], "match_xy_ab"),
                                 (outputs["logits_ba"], outputs["samples_in_a"], "match_xy_ba")):
        match = batch[key][:, cells].astype(jnp.float32)  # [B, Q, 2]
        known = jnp.all(jnp.isfinite(match), axis=-1)
        d2 = jnp.sum((samples.astype(jnp.float32)
                      - jnp.where(known[..., None], match, 0.0)[:, :, None]) ** 2, axis=-1)
        d2 = jnp.where(jnp.isfinite(d2), d2, 1e6)
        valid = known & (jnp.min(d2, axis=-1) < 1.0)
        target = jax.nn.softmax(-d2 / (2.0 * sigma ** 2), axis=-1)
        logp = jax.nn.log_softmax(logits.astype(jnp.float32).mean(axis=-1), axis=-1)
        ce = -jnp.sum(jax.lax.stop_gradient(target) * logp, axis=-1)
        total = total + jnp.sum(jnp.where(valid, ce, 0.0))
        count = count + jnp.sum(valid)
    return total / jnp.maximum(count, 1.0)


# name -> (function, needs the batch's matches, needs the ground truth's epipolar attention)
BUILTIN_TERMS: dict[str, tuple[Callable[..., jnp.ndarray], bool, bool]] = {
    "dual_softmax_matching": (dual_softmax_matching, True, False),
    "pair_ranking": (pair_ranking, False, False),
    "epipolar_attention_matching": (epipolar_attention_matching, True, True),
}


@dataclass(frozen=True)
class LossTerm:
    """A resolved auxiliary term: `fn(outputs, batch) -> []`, its weight and what it needs."""

    name: str
    fn: Callable[[Mapping[str, jnp.ndarray], Mapping[str, jnp.ndarray]], jnp.ndarray]
    weight: float
    needs_matches: bool
    needs_attention: bool = False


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
            attention = bool(spec.get("needs_attention", False))
            needs = needs or attention  # the attention is taken on the batch's ground truth
        elif name in BUILTIN_TERMS:
            (fn, needs, attention), weight = BUILTIN_TERMS[name], value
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
            terms.append(LossTerm(name, fn, weight, needs, attention))
    return tuple(terms)


def needs_matches(terms: tuple[LossTerm, ...]) -> bool:
    """Whether any term needs `match_ab` / `match_ba` in the batch."""
    return any(t.needs_matches for t in terms)


def needs_attention(terms: tuple[LossTerm, ...]) -> bool:
    """Whether any term needs the epipolar attention on the ground truth in its outputs."""
    return any(t.needs_attention for t in terms)


def total_terms(terms: tuple[LossTerm, ...], outputs: Mapping[str, jnp.ndarray],
                batch: Mapping[str, jnp.ndarray]) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
    """(sum of weight * term, {term name: its unweighted value}) for the step's metrics."""
    values = {t.name: jnp.asarray(t.fn(outputs, batch), jnp.float32) for t in terms}
    total = sum((t.weight * values[t.name] for t in terms), jnp.float32(0.0))
    return total, values

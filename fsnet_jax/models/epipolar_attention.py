"""Epipolar cross-attention: each query of image A attends to D points on its epipolar line in B.

The layer's key/value projections have no bias and bilinear sampling is a fixed linear combination
of four taps, so they commute: keys and values are projected once per pair on the whole map and the
projected maps are sampled per hypothesis (zero padding stays exact). The query-key logits are
linear in the key too, so they are bilinear interpolations of per-pair score maps
S[query, position, head] = q_h . k_h(position) / sqrt(head_dim); per hypothesis that leaves 4 taps
x H heads per sample for the logits and the value gather fused with the softmax-weighted sum.

`EpipolarContext` is computed once per pair and direction; `attend` is written for ONE hypothesis
and `jax.vmap`-ed by the caller.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class EpipolarContext(NamedTuple):
    """Per-pair, per-direction inputs of the epipolar layer (queries from X, keys/values from Y).

    Attributes:
      queries: [Q, C] X's transformed features at the query grid (the layer's residual input).
      q: [Q, H, Dh] projected queries.
      keys: [P, H, Dh] Y's map projected by k_proj, P = H_map * W_map (row-major).
      values: [P, C] Y's map projected by v_proj.
      scores: [Q, P, H] q . k / sqrt(Dh) for every query and map position, or None when the
        logits are computed from gathered keys instead (less memory, more work per hypothesis).
      query_mlp: [Q, 2C] the queries' share of the layer's first MLP layer (it does not depend on
        the hypothesis).
    """

    queries: jnp.ndarray
    q: jnp.ndarray
    keys: jnp.ndarray
    values: jnp.ndarray
    scores: jnp.ndarray | None
    query_mlp: jnp.ndarray


def make_context(queries: jnp.ndarray, q: jnp.ndarray, keys: jnp.ndarray, values: jnp.ndarray,
                 query_mlp: jnp.ndarray, score_maps: bool) -> EpipolarContext:
    """Builds the per-pair context; see `EpipolarContext` for shapes."""
    scores = None
    if score_maps:
        scale = 1.0 / jnp.sqrt(jnp.asarray(q.shape[-1], jnp.float32)).astype(q.dtype)
        scores = jnp.einsum("qhd,phd->qph", q * scale, keys)
    return EpipolarContext(queries, q, keys, values, scores, query_mlp)


def attention_logits(ctx: EpipolarContext, idx: jnp.ndarray, w: jnp.ndarray) -> jnp.ndarray:
    """The query-key logits of every query's D line samples, for one hypothesis.

    Args:
      ctx: the pair's context for this direction.
      idx, w: [Q, D, 4] bilinear taps of the sampling positions in Y's feature map
        (`epipolar_sampling.bilinear_taps`): flat indices and weights (zero off the map).
    Returns:
      [Q, D, H] q . k / sqrt(head_dim) at the samples (0 for samples off the map).
    """
    num_q, num_d, _ = idx.shape
    num_heads, head_dim = ctx.q.shape[1], ctx.q.shape[2]
    w = w.astype(ctx.values.dtype)
    # Flat 1-D gather indices lower to a much faster XLA gather than batched ones.
    flat_idx = idx.reshape(num_q, num_d * 4)
    if ctx.scores is not None:
        taps = jnp.take_along_axis(ctx.scores, flat_idx[:, :, None], axis=1)  # [Q, 4D, H]
        return jnp.einsum("qdt,qdth->qdh", w, taps.reshape(num_q, num_d, 4, num_heads))
    k = ctx.keys[flat_idx.reshape(-1)].reshape(num_q, num_d, 4, num_heads, head_dim)
    k = jnp.einsum("qdt,qdthc->qdhc", w, k)
    return jnp.einsum("qhc,qdhc->qdh", ctx.q, k) / jnp.sqrt(
        jnp.asarray(head_dim, jnp.float32)).astype(k.dtype)


def attend(ctx: EpipolarContext, idx: jnp.ndarray, w: jnp.ndarray) -> jnp.ndarray:
    """Softmax attention of every query over its D line samples, for one hypothesis.

    `ctx`, `idx`, `w` as in `attention_logits`. Returns [Q, C]: the attention message (heads
    concatenated, before the layer's `merge`).
    """
    num_q, num_d, _ = idx.shape
    num_heads, head_dim = ctx.q.shape[1], ctx.q.shape[2]
    logits = attention_logits(ctx, idx, w)
    w = w.astype(ctx.values.dtype)
    flat_idx = idx.reshape(num_q, num_d * 4)
    # Points off the map have zero keys and values: they still take part in the softmax with a
    # zero logit, exactly as the official zero-padded sampling does.
    att = jax.nn.softmax(logits, axis=1)  # [Q, D, H]
    coef = (att[:, :, None, :] * w[..., None]).reshape(num_q, num_d * 4, num_heads)
    v = ctx.values[flat_idx.reshape(-1)].reshape(num_q, num_d * 4, num_heads, head_dim)
    out = jnp.einsum("qnh,qnhc->qhc", coef, v)
    return out.reshape(num_q, num_heads * head_dim)

"""Multi-head attention kernels: linear (Katharopoulos et al.), full softmax, and epipolar.

`linear_attention` and `full_attention` take per-head arrays without a batch axis ([L, H, Dh]
queries, [S, H, Dh] keys and values; batch with `jax.vmap`); `linear_attention_merged_heads`
computes the same as `linear_attention` on batched [B, L, C] arrays with the heads concatenated.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def elu_feature_map(x: jnp.ndarray) -> jnp.ndarray:
    """The positive kernel feature map elu(x) + 1 of linear attention."""
    return jax.nn.elu(x) + 1.0


def linear_attention(q: jnp.ndarray, k: jnp.ndarray, v: jnp.ndarray, eps: float = 1e-6
                     ) -> jnp.ndarray:
    """Linear attention: O(L + S) instead of O(L S).

    Args:
      q: [L, H, Dh] queries; k: [S, H, Dh] keys; v: [S, H, Dv] values.
    Returns:
      [L, H, Dv].
    """
    qf, kf = elu_feature_map(q), elu_feature_map(k)
    s = v.shape[0]
    # Dividing the values by S before the sums and multiplying back after keeps fp16/bf16 sums
    # in range; the official weights were trained with it, so it is kept in float32 too.
    v = v / s
    kv = jnp.einsum("shd,shv->hdv", kf, v)
    z = 1.0 / (jnp.einsum("lhd,hd->lh", qf, kf.sum(axis=0)) + eps)
    return jnp.einsum("lhd,hdv,lh->lhv", qf, kv, z) * s


def full_attention(q: jnp.ndarray, k: jnp.ndarray, v: jnp.ndarray) -> jnp.ndarray:
    """Scaled dot-product attention. q: [L, H, Dh], k: [S, H, Dh], v: [S, H, Dv] -> [L, H, Dv]."""
    logits = jnp.einsum("lhd,shd->lsh", q, k) / jnp.sqrt(jnp.asarray(q.shape[-1], q.dtype))
    weights = jax.nn.softmax(logits, axis=1)
    return jnp.einsum("lsh,shv->lhv", weights, v)


def linear_attention_merged_heads(q: jnp.ndarray, k: jnp.ndarray, v: jnp.ndarray,
                                  num_heads: int, eps: float = 1e-6) -> jnp.ndarray:
    """`linear_attention` of every head at once, heads concatenated on the channel axis.

    The per-head [Dh, Dh] key-value products are computed as one [C, C] product whose
    off-diagonal blocks (pairs of different heads) are masked to exact zeros, so every product is
    a plain matmul over the [B, L, C] rows as the projections leave them. The per-head layout of
    `linear_attention` costs XLA's CPU backend three transposes per call, more than the 8x
    multiply-adds of the dense products (BENCHMARKS.md, issue 13); the sums are the same up to
    float32 rounding.

    Args:
      q: [B, L, C] queries; k: [B, S, C] keys; v: [B, S, C] values; C = num_heads * Dh, head h
        in channels h * Dh ... (h + 1) * Dh - 1.
    Returns:
      [B, L, C], head h of `linear_attention` in head h's channels.
    """
    b, length, c = q.shape
    head_dim = c // num_heads
    head = jnp.arange(c) // head_dim
    same_head = (head[:, None] == head[None, :]).astype(q.dtype)  # [C, C]
    qf, kf = elu_feature_map(q), elu_feature_map(k)
    s = v.shape[1]
    v = v / s  # as in `linear_attention` (the official weights were trained with it)
    kv = jnp.einsum("bsd,bsv->bdv", kf, v) * same_head
    # Each head's normaliser q . sum_s k, a sum over the head's channels (no matmul needed).
    qk = (qf * kf.sum(axis=1)[:, None, :]).reshape(b, length, num_heads, head_dim).sum(-1)
    z = jnp.repeat(1.0 / (qk + eps), head_dim, axis=-1)  # [B, L, C]
    return jnp.einsum("bld,bdv->blv", qf, kv) * z * s

"""Multi-head attention kernels: linear (Katharopoulos et al.), full softmax, and epipolar.

`linear_attention` and `full_attention` take per-head arrays without a batch axis ([L, H, Dh]
queries, [S, H, Dh] keys and values; batch with `jax.vmap`); `linear_attention_merged_heads`
computes the same as `linear_attention` on batched [B, L, C] arrays with the heads concatenated,
the value and output projections folded in.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp


def elu_feature_map(x: jnp.ndarray) -> jnp.ndarray:
    """The positive kernel feature map elu(x) + 1 of linear attention, elementwise.

    Written as exp(x) for x <= 0 rather than expm1(x) + 1: XLA's CPU expm1 costs twice its exp
    (a [2, 4096, 128] map: 0.66 against 0.31 ms after its matmul), and exp is within an ulp of
    e^x where expm1(x) + 1 rounds to multiples of 2^-24 (up to 1.2e-7 off, 0 below -17). The
    inner `where` keeps exp from overflowing for large x, whose infinite value would turn the
    outer `where`'s zero cotangent into a NaN gradient; a `minimum` there would halve the
    gradient at 0 (elu's is 1).
    """
    return jnp.where(x > 0, x + 1.0, jnp.exp(jnp.where(x > 0, 0.0, x)))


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


def linear_attention_merged_heads(q: jnp.ndarray, k: jnp.ndarray, source: jnp.ndarray,
                                  value_proj: Callable[[jnp.ndarray], jnp.ndarray],
                                  out_proj: Callable[[jnp.ndarray], jnp.ndarray],
                                  num_heads: int, eps: float = 1e-6) -> jnp.ndarray:
    """`out_proj` of `linear_attention` of every head at once, values `value_proj(source)`,
    heads concatenated on the channel axis.

    The per-head [Dh, Dh] key-value products are computed as one [C, C] product whose
    off-diagonal blocks (pairs of different heads) are masked to exact zeros, so every product is
    a plain matmul over the [B, L, C] rows as the projections leave them. The per-head layout of
    `linear_attention` costs XLA's CPU backend three transposes per call, more than the 8x
    multiply-adds of the dense products (BENCHMARKS.md, issue 13).

    Both projections are linear, so they are applied to [C, C] matrices instead of the S and L
    rows: kf^T (source Wv) = (kf^T source) Wv, and since each head's normaliser scales only that
    head's channels and the key-value matrix is block-diagonal in heads, ((qf kv) * z) Wout =
    (qf * z) (kv Wout). That removes two of the layer's six [rows, C] x [C, C] products (1.16x
    for a shared layer on the CPU, BENCHMARKS.md, "CPU scoring speed against 3483a9b"); the sums are
    the same up to float32 rounding.

    Args:
      q: [B, L, C] queries; k: [B, S, C] keys; source: [B, S, C] the rows the values are
        projected from; C = num_heads * Dh, head h in channels h * Dh ... (h + 1) * Dh - 1.
      value_proj, out_proj: bias-free linear maps of the last axis, [..., C] -> [..., C] (the
        layer's value projection and its `merge`).
    Returns:
      [B, L, C]: out_proj of the heads' messages, head h of `linear_attention` in head h's
      channels.
    """
    b, length, c = q.shape
    head_dim = c // num_heads
    head = jnp.arange(c) // head_dim
    same_head = (head[:, None] == head[None, :]).astype(q.dtype)  # [C, C]
    qf, kf = elu_feature_map(q), elu_feature_map(k)
    s = source.shape[1]
    # The division by S and the product by S after it cancel; they mirror `linear_attention`
    # (the official code's order) on the small matrices, where they cost nothing. The sum
    # itself is undivided here: float32 and bfloat16, the model's dtypes, have the range for
    # it (fp16, which the official division protects, is not one of them).
    kv = value_proj(jnp.einsum("bsd,bse->bde", kf, source) / s) * same_head  # [B, C, C]
    # Each head's normaliser q . sum_s k, a sum over the head's channels (no matmul needed).
    qk = (qf * kf.sum(axis=1)[:, None, :]).reshape(b, length, num_heads, head_dim).sum(-1)
    z = jnp.repeat(1.0 / (qk + eps), head_dim, axis=-1)  # [B, L, C]
    return (qf * z) @ (out_proj(kv) * s)

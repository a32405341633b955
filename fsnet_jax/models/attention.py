"""Multi-head attention kernels: linear (Katharopoulos et al.), full softmax, and epipolar.

All functions take per-head arrays without a batch axis ([L, H, Dh] queries, [S, H, Dh] keys and
values); batch with `jax.vmap`.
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

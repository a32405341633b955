"""The attention encoder layer and the shared self/cross-attention stack (LoFTR-style, no positional
encoding)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from fsnet_jax.models.attention import full_attention, linear_attention_merged_heads


class ConcatDense(nn.Module):
    """A bias-free Dense layer on concat([x, y]) whose x part can be applied on its own.

    The kernel is one [in_x + in_y, features] matrix (so it maps one-to-one onto the official
    `mlp.0` weight); `x_part` lets callers apply the x rows once and reuse them.
    """

    features: int
    in_x: int
    in_y: int
    dtype: Any = jnp.float32

    def setup(self) -> None:
        self.kernel = self.param("kernel", nn.initializers.lecun_normal(),
                                 (self.in_x + self.in_y, self.features), jnp.float32)

    def x_part(self, x: jnp.ndarray) -> jnp.ndarray:
        """x: [..., in_x] -> [..., features], the contribution of x."""
        return x.astype(self.dtype) @ self.kernel[: self.in_x].astype(self.dtype)

    def __call__(self, x: jnp.ndarray | None, y: jnp.ndarray,
                 x_part: jnp.ndarray | None = None) -> jnp.ndarray:
        """concat([x, y]) @ kernel, with `x_part` (from `x_part(x)`) standing in for x if given."""
        if x_part is None:
            x_part = self.x_part(x)
        return x_part + y.astype(self.dtype) @ self.kernel[self.in_x:].astype(self.dtype)


class EncoderLayer(nn.Module):
    """One attention layer: multi-head attention message, LayerNorm, MLP on [x, message], residual.

    The same parameters serve the shared layers (`__call__`) and the epipolar layer, which calls the
    projections and `update` separately so that the key/value projections can be applied once per
    pair rather than once per sampled point.
    """

    d_model: int = 128
    num_heads: int = 8
    attention: str = "linear"
    ln_eps: float = 1e-5
    att_eps: float = 1e-6
    dtype: Any = jnp.float32

    def setup(self) -> None:
        dense = lambda n, name: nn.Dense(n, use_bias=False, name=name, dtype=self.dtype)  # noqa: E731
        self.q_proj = dense(self.d_model, "q_proj")
        self.k_proj = dense(self.d_model, "k_proj")
        self.v_proj = dense(self.d_model, "v_proj")
        self.merge = dense(self.d_model, "merge")
        self.mlp_0 = ConcatDense(2 * self.d_model, self.d_model, self.d_model, self.dtype,
                                 name="mlp_0")
        self.mlp_2 = dense(self.d_model, "mlp_2")
        self.norm1 = nn.LayerNorm(epsilon=self.ln_eps, name="norm1", dtype=self.dtype)
        self.norm2 = nn.LayerNorm(epsilon=self.ln_eps, name="norm2", dtype=self.dtype)

    @property
    def head_dim(self) -> int:
        return self.d_model // self.num_heads

    def split_heads(self, x: jnp.ndarray) -> jnp.ndarray:
        """[..., C] -> [..., H, C / H]."""
        return x.reshape(*x.shape[:-1], self.num_heads, self.head_dim)

    def update(self, x: jnp.ndarray, message: jnp.ndarray, x_mlp: jnp.ndarray | None = None
               ) -> jnp.ndarray:
        """Residual update from an attention message.

        Args:
          x: [..., C] the layer input (queries); broadcast against `message`.
          message: [..., C] attention output before `merge` (heads concatenated).
          x_mlp: optional `self.mlp_0.x_part(x)`, [..., 2C], precomputed once for many messages.
        Returns:
          [..., C] x + norm2(mlp([x, norm1(merge(message))])).
        """
        return self._update_merged(x, self.merge(message), x_mlp)

    def _update_merged(self, x: jnp.ndarray, merged: jnp.ndarray,
                       x_mlp: jnp.ndarray | None = None) -> jnp.ndarray:
        """`update` from merged = merge(message), [..., C] -> [..., C]."""
        message = self.mlp_2(nn.relu(self.mlp_0(x, self.norm1(merged), x_part=x_mlp)))
        return x + self.norm2(message)

    def __call__(self, x: jnp.ndarray, source: jnp.ndarray) -> jnp.ndarray:
        """Attention of x to source.

        Args:
          x: [B, L, C]; source: [B, S, C].
        Returns:
          [B, L, C].
        """
        q, k = self.q_proj(x), self.k_proj(source)
        if self.attention == "linear":
            # The value projection and `merge` applied to [C, C] matrices instead of the S and
            # L rows (S, L >> C: two fewer row-sized matmuls).
            merged = linear_attention_merged_heads(q, k, source, self.v_proj, self.merge,
                                                   self.num_heads, self.att_eps)
        else:
            message = jax.vmap(full_attention)(*map(self.split_heads,
                                                    (q, k, self.v_proj(source))))
            merged = self.merge(message.reshape(*x.shape[:-1], self.d_model))
        return self._update_merged(x, merged)


def run_shared_layers(layers: Sequence[EncoderLayer], names: Sequence[str], feat_a: jnp.ndarray,
                      feat_b: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Applies the 'self' and 'cross' layers in order ('cross-epi' runs per hypothesis, later).

    Both images go through each layer in one call, stacked on the batch axis (A's maps, then
    B's; a cross layer's sources are the same stack with the halves swapped): the same
    arithmetic per row as one call per image, with matmuls twice as tall (faster on the CPU,
    BENCHMARKS.md issue 13).

    Args:
      layers: one EncoderLayer per entry of `names`.
      feat_a, feat_b: [B, L, C] flattened feature maps.
    Returns:
      the transformed (feat_a, feat_b), [B, L, C] each. A cross layer computes both directions from
      that layer's inputs (not sequentially).
    """
    b = feat_a.shape[0]
    x = jnp.concatenate([feat_a, feat_b])
    for layer, name in zip(layers, names, strict=True):
        if name == "self":
            x = layer(x, x)
        elif name == "cross":
            x = layer(x, jnp.concatenate([x[b:], x[:b]]))
    return x[:b], x[b:]

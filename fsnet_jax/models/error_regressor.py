"""Pose-error regressor: pre-activation ResNet, spatial mean, order-invariant max, two MLP heads."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from fsnet_jax.models.layers import batch_norm, conv


class PreActBlock(nn.Module):
    """Pre-activation BasicBlock; the strided 1x1 shortcut is applied to ReLU(BN(x)), not to x."""

    features: int
    stride: int = 2
    eps: float = 1e-5
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        """x: [B, H, W, Cin] -> [B, ceil(H / stride), ceil(W / stride), features]."""
        a = nn.relu(batch_norm(train, self.eps, "bn1", self.dtype)(x))
        if self.stride != 1 or x.shape[-1] != self.features:
            shortcut = conv(self.features, 1, self.stride, name="shortcut", dtype=self.dtype)(a)
        else:
            shortcut = x
        out = conv(self.features, 3, self.stride, name="conv1", dtype=self.dtype)(a)
        out = nn.relu(batch_norm(train, self.eps, "bn2", self.dtype)(out))
        out = conv(self.features, 3, name="conv2", dtype=self.dtype)(out)
        return out + shortcut


class ErrorHead(nn.Module):
    """1x1-conv MLP on the pooled vector (as Dense layers): dim -> dim -> dim -> 1."""

    dim: int = 512
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, v: jnp.ndarray) -> jnp.ndarray:
        """v: [B, dim] -> [B] predicted error, degrees."""
        v = nn.relu(nn.Dense(self.dim, name="conv1", dtype=self.dtype)(v))
        v = nn.relu(nn.Dense(self.dim, name="conv2", dtype=self.dtype)(v))
        return nn.Dense(1, use_bias=False, name="conv3", dtype=self.dtype)(v)[:, 0]


class PoseErrorRegressor(nn.Module):
    """Epipolar-attended features of both directions -> (translation, rotation) error.

    Taking the max over the two directions makes the output invariant to the order of the images.
    """

    dim: int = 512
    eps: float = 1e-5
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, feats: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        """feats: [2B, h, w, C], both directions stacked, A's B first (as `FSNet` makes them:
        no concatenation to copy) -> [B, 2] (e_t, e_R) degrees."""
        x, n = feats, feats.shape[0] // 2
        widths = (64, 128, 256, self.dim)
        for i, width in enumerate(widths):
            x = PreActBlock(width, 2, self.eps, self.dtype, name=f"resblock{i + 1}")(x, train)
        v = x.astype(jnp.float32).mean(axis=(1, 2)).astype(self.dtype)
        v = jnp.maximum(v[:n], v[n:])
        err_t = ErrorHead(self.dim, self.dtype, name="flat_conv")(v)
        err_r = ErrorHead(self.dim, self.dtype, name="flat_conv_r")(v)
        return jnp.stack([err_t, err_r], axis=-1).astype(jnp.float32)

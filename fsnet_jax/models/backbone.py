"""ResNet-FPN feature extractor at 1/4 resolution (LoFTR-style, with a fourth ResNet stage)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from fsnet_jax.models.layers import batch_norm, conv, upsample2x_align_corners


class BasicBlock(nn.Module):
    """ResNet BasicBlock: conv3x3-BN-ReLU-conv3x3-BN, a 1x1 conv + BN shortcut when strided.
    `winograd`: as in `Conv2d`."""

    features: int
    stride: int = 1
    eps: float = 1e-5
    dtype: Any = jnp.float32
    winograd: bool = False

    @nn.compact
    def __call__(self, x: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        """x: [B, H, W, Cin] -> [B, H / stride, W / stride, features]."""
        y = conv(self.features, 3, self.stride, name="conv1", dtype=self.dtype,
                 winograd=self.winograd)(x)
        y = nn.relu(batch_norm(train, self.eps, "bn1", self.dtype)(y))
        y = conv(self.features, 3, name="conv2", dtype=self.dtype, winograd=self.winograd)(y)
        y = batch_norm(train, self.eps, "bn2", self.dtype)(y)
        if self.stride != 1:
            x = conv(self.features, 1, self.stride, name="downsample_conv", dtype=self.dtype)(x)
            x = batch_norm(train, self.eps, "downsample_bn", self.dtype)(x)
        return nn.relu(x + y)


class ResNetFPN(nn.Module):
    """Images -> features at 1/4 resolution.

    Attributes:
      initial_dim: channels of the 7x7 stride-2 stem.
      block_dims: widths of layer1..layer4 (strides 1, 2, 2, 2).
      out_dim: output channels (d_model).
      winograd: the 3x3 stride-1 convolutions as `layers.conv3x3_winograd_rows` (see `Conv2d`).
    """

    initial_dim: int = 128
    block_dims: Sequence[int] = (128, 196, 256, 256)
    out_dim: int = 128
    eps: float = 1e-5
    dtype: Any = jnp.float32
    winograd: bool = False

    @nn.compact
    def __call__(self, images: jnp.ndarray, train: bool = False) -> jnp.ndarray:
        """images: [B, S, S, 3] normalised RGB -> [B, S/4, S/4, out_dim]."""
        d = self.dtype
        x = conv(self.initial_dim, 7, 2, name="conv1", dtype=d)(images.astype(d))
        x = nn.relu(batch_norm(train, self.eps, "bn1", d)(x))
        feats = []
        for i, (dim, stride) in enumerate(zip(self.block_dims, (1, 2, 2, 2), strict=True)):
            x = BasicBlock(dim, stride, self.eps, d, self.winograd, name=f"layer{i + 1}_0")(
                x, train)
            x = BasicBlock(dim, 1, self.eps, d, self.winograd, name=f"layer{i + 1}_1")(x, train)
            feats.append(x)
        _, x2, x3, x4 = feats
        _, _, b2, b3 = self.block_dims

        out = conv(b3, 1, name="layer4_outconv", dtype=d)(x4)
        out = upsample2x_align_corners(out)
        out = conv(b3, 1, name="layer3_outconv", dtype=d)(x3) + out
        out = self._smooth(out, b3, b2, "layer3_outconv2", train)
        out = upsample2x_align_corners(out)
        out = conv(b2, 1, name="layer2_outconv", dtype=d)(x2) + out
        return self._smooth(out, b2, self.out_dim, "layer2_outconv2", train)

    def _smooth(self, x: jnp.ndarray, mid: int, out: int, name: str, train: bool) -> jnp.ndarray:
        # conv3x3 - BN - LeakyReLU(0.01) - conv3x3, the FPN merge block.
        x = conv(mid, 3, name=f"{name}_conv0", dtype=self.dtype, winograd=self.winograd)(x)
        x = batch_norm(train, self.eps, f"{name}_bn1", self.dtype)(x)
        x = nn.leaky_relu(x, 0.01)
        return conv(out, 3, name=f"{name}_conv3", dtype=self.dtype, winograd=self.winograd)(x)

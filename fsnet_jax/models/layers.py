"""Small building blocks shared by the FSNet modules (PyTorch-compatible padding and norms)."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


class Conv2d(nn.Module):
    """A square conv with PyTorch's symmetric padding (k // 2 on every side), NHWC / HWIO.

    Flax's 'SAME' pads stride-2 convs asymmetrically, which would shift every feature map by half a
    pixel relative to the official weights, so the padding is explicit. Parameters are named like
    `flax.linen.Conv` ('kernel' [k, k, in, out], 'bias').

    XLA's CPU convolution is pathologically slow on tiny maps with many channels (about 1 GFLOP/s
    for 3x3 512->512 on 2x2 maps, measured), so outputs of at most 16 pixels are computed as
    patches x matrix products instead; both give the same numbers.
    """

    features: int
    kernel_size: int
    stride: int = 1
    use_bias: bool = False
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        """x: [B, H, W, Cin] -> [B, Ho, Wo, features]."""
        k, s = self.kernel_size, self.stride
        kernel = self.param("kernel", nn.initializers.lecun_normal(),
                            (k, k, x.shape[-1], self.features), jnp.float32)
        x, kernel = x.astype(self.dtype), kernel.astype(self.dtype)
        _, h, w, _ = x.shape
        ho, wo = conv_output_size(h, k, s), conv_output_size(w, k, s)
        if ho * wo <= 16 and k > 1:
            y = conv_as_patch_matmul(x, kernel, s)
        else:
            y = conv_xla(x, kernel, s)
        if self.use_bias:
            y = y + self.param("bias", nn.initializers.zeros, (self.features,),
                               jnp.float32).astype(self.dtype)
        return y


def conv_output_size(size: int, kernel: int, stride: int) -> int:
    """Output side of a conv with PyTorch padding (kernel // 2 on each side)."""
    return (size + 2 * (kernel // 2) - kernel) // stride + 1


def conv_xla(x: jnp.ndarray, kernel: jnp.ndarray, stride: int) -> jnp.ndarray:
    """x: [B, H, W, Cin], kernel: [k, k, Cin, Cout] -> [B, Ho, Wo, Cout], XLA's convolution."""
    pad = kernel.shape[0] // 2
    return jax.lax.conv_general_dilated(x, kernel, (stride, stride), ((pad, pad), (pad, pad)),
                                        dimension_numbers=("NHWC", "HWIO", "NHWC"))


def conv_as_patch_matmul(x: jnp.ndarray, kernel: jnp.ndarray, stride: int) -> jnp.ndarray:
    """The same conv as `conv_xla` as one [B Ho Wo, k k Cin] x [k k Cin, Cout] matrix product.

    The patches are concatenated (dy, dx, channel)-major, the kernel's own row order, so only the
    summation order differs from `conv_xla`.
    """
    k = kernel.shape[0]
    pad = k // 2
    b, h, w, c = x.shape
    ho, wo = conv_output_size(h, k, stride), conv_output_size(w, k, stride)
    xp = jnp.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
    patches = jnp.concatenate(
        [xp[:, dy:dy + stride * (ho - 1) + 1:stride, dx:dx + stride * (wo - 1) + 1:stride, :]
         for dy in range(k) for dx in range(k)], axis=-1)
    y = patches.reshape(b * ho * wo, k * k * c) @ kernel.reshape(k * k * c, -1)
    return y.reshape(b, ho, wo, kernel.shape[-1])


def conv(features: int, kernel: int, stride: int = 1, bias: bool = False, name: str | None = None,
         dtype: Any = jnp.float32) -> Conv2d:
    """A `Conv2d` (PyTorch padding) with a short call signature."""
    return Conv2d(features, kernel, stride, bias, dtype, name=name)


def batch_norm(train: bool, eps: float, name: str | None = None, dtype: Any = jnp.float32
               ) -> nn.BatchNorm:
    """BatchNorm with PyTorch's defaults (momentum 0.1 there is 0.9 here)."""
    return nn.BatchNorm(use_running_average=not train, momentum=0.9, epsilon=eps, name=name,
                        dtype=dtype)


def upsample2x_align_corners(x: jnp.ndarray) -> jnp.ndarray:
    """Bilinear x2 upsampling with align_corners=True semantics.

    Args:
      x: [B, H, W, C].
    Returns:
      [B, 2H, 2W, C]; corner pixels of input and output coincide.
    """
    _, h, w, _ = x.shape
    ah = _interp_matrix(h, 2 * h, x.dtype)
    aw = _interp_matrix(w, 2 * w, x.dtype)
    x = jnp.einsum("oh,bhwc->bowc", ah, x)
    return jnp.einsum("pw,bowc->bopc", aw, x)


def _interp_matrix(n_in: int, n_out: int, dtype: Any) -> jnp.ndarray:
    """[n_out, n_in] linear interpolation from output pixel i to input i*(n_in-1)/(n_out-1)."""
    if n_in == 1:
        return jnp.ones((n_out, 1), dtype)
    pos = jnp.arange(n_out, dtype=jnp.float32) * ((n_in - 1) / (n_out - 1))
    lo = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, n_in - 2)
    frac = pos - lo
    cols = jnp.arange(n_in)
    m = (cols[None, :] == lo[:, None]) * (1.0 - frac)[:, None] + (
        cols[None, :] == lo[:, None] + 1) * frac[:, None]
    return m.astype(dtype)

"""Small building blocks shared by the FSNet modules (PyTorch-compatible padding and norms)."""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

# The variable collection of the Winograd convolutions' transformed kernels (`Conv2d`): derived
# from the parameters, so never trained or saved; a scorer computes it once per set of weights.
WINOGRAD_FILTERS = "winograd_filters"


class Conv2d(nn.Module):
    """A square conv with PyTorch's symmetric padding (k // 2 on every side), NHWC / HWIO.

    Flax's 'SAME' pads stride-2 convs asymmetrically, which would shift every feature map by half a
    pixel relative to the official weights, so the padding is explicit. Parameters are named like
    `flax.linen.Conv` ('kernel' [k, k, in, out], 'bias').

    XLA's CPU convolution is pathologically slow on tiny maps with many channels (about 1 GFLOP/s
    for 3x3 512->512 on 2x2 maps, measured), so outputs of at most 16 pixels are computed as
    patches x matrix products instead; both give the same numbers.

    With `winograd`, a float32 3x3 stride-1 conv on a larger map is `conv3x3_winograd_rows`
    (half the multiplies, float32 rounding a few times larger; the CPU scorer's choice, see
    `FSNetScorer`). The parameters are the same either way. Its transformed kernels
    (`winograd_filters`) are computed from the kernel on every call unless the variables hold
    them in the `WINOGRAD_FILTERS` collection (`fsnet.with_winograd_filters`, which gets them
    from this module in an apply with that collection mutable).
    """

    features: int
    kernel_size: int
    stride: int = 1
    use_bias: bool = False
    dtype: Any = jnp.float32
    winograd: bool = False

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
        elif self.winograd and winograd_applies(k, s, ho * wo, x.dtype):
            if self.has_variable(WINOGRAD_FILTERS, "filters"):
                filters = self.get_variable(WINOGRAD_FILTERS, "filters")
            else:
                filters = winograd_filters(kernel)
                if self.is_mutable_collection(WINOGRAD_FILTERS) and not self.is_initializing():
                    self.put_variable(WINOGRAD_FILTERS, "filters", filters)
            y = conv3x3_winograd_rows(x, filters)
        else:
            y = conv_xla(x, kernel, s)
        if self.use_bias:
            y = y + self.param("bias", nn.initializers.zeros, (self.features,),
                               jnp.float32).astype(self.dtype)
        return y


def winograd_applies(kernel: int, stride: int, out_pixels: int, dtype: Any) -> bool:
    """Whether `Conv2d(winograd=True)` computes a conv with `conv3x3_winograd_rows`: float32
    3x3 stride-1 convs with more than 16 output pixels (smaller ones are patch matmuls)."""
    return kernel == 3 and stride == 1 and out_pixels > 16 and jnp.dtype(dtype) == jnp.float32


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


# Winograd's minimal filtering F(4, 3) (Lavin & Gray, "Fast Algorithms for Convolutional Neural
# Networks", CVPR 2016) with the interpolation points 0, 1, -1, 2, -2 and infinity: 4 outputs of a
# 3-tap filter from 6 products instead of 12. Rows: the 6 transformed inputs (BT), filter taps
# (G) and the 4 outputs (AT). Exact in real arithmetic; in float32 the transforms' coefficients
# (up to 8 and 1/24) make the rounding error 3-7x that of the direct sum on random inputs
# (BENCHMARKS.md, "CPU scoring speed against 3483a9b"; tests/models/test_winograd.py).
_WINOGRAD_F43_BT = np.array([[4, 0, -5, 0, 1, 0],
                             [0, -4, -4, 1, 1, 0],
                             [0, 4, -4, -1, 1, 0],
                             [0, -2, -1, 2, 1, 0],
                             [0, 2, -1, -2, 1, 0],
                             [0, 4, 0, -5, 0, 1]], np.float32)
_WINOGRAD_F43_G = np.array([[1 / 4, 0, 0],
                            [-1 / 6, -1 / 6, -1 / 6],
                            [-1 / 6, 1 / 6, -1 / 6],
                            [1 / 24, 1 / 12, 1 / 6],
                            [1 / 24, -1 / 12, 1 / 6],
                            [0, 0, 1]], np.float32)
_WINOGRAD_F43_AT = np.array([[1, 1, 1, 1, 1, 0],
                             [0, 1, -1, 2, -2, 0],
                             [0, 1, 1, 4, 4, 0],
                             [0, 1, -1, 8, -8, 1]], np.float32)


def _weighted_sum(weights: np.ndarray, terms: list[jnp.ndarray]) -> jnp.ndarray:
    """sum_i weights[i] * terms[i] with the zero weights skipped and +-1 as adds (the transforms'
    weights are small integers and fractions: XLA fuses each sum into one elementwise pass)."""
    total = None
    for weight, term in zip(weights.tolist(), terms, strict=True):
        if weight == 0:
            continue
        term = term if weight == 1 else -term if weight == -1 else weight * term
        total = term if total is None else total + term
    return total


def winograd_filters(kernel: jnp.ndarray) -> tuple[jnp.ndarray, ...]:
    """The transformed kernels of `conv3x3_winograd_rows`: the kernel's taps along the width
    through Winograd's F(4, 3) filter transform.

    Args:
      kernel: [3, 3, Cin, Cout] (HWIO).
    Returns:
      6 kernels of [3, 1, Cin, Cout] (3x1, HWIO), one per transformed input column.
    """
    if kernel.shape[:2] != (3, 3):
        raise ValueError(f"winograd_filters needs a 3x3 kernel, got {kernel.shape}")
    transformed = jnp.einsum("ua,yaio->uyio", _WINOGRAD_F43_G.astype(kernel.dtype), kernel)
    return tuple(transformed[u][:, None] for u in range(6))


def conv3x3_winograd_rows(x: jnp.ndarray, filters: tuple[jnp.ndarray, ...]) -> jnp.ndarray:
    """The 3x3 stride-1 conv of `conv_xla` with Winograd's F(4, 3) along the rows.

    Each output row is the sum over the kernel's three rows of 1-D convolutions along the width;
    F(4, 3) computes those for 4 output columns at once from 6 transformed inputs, so the conv
    becomes 6 convolutions with 3x1 kernels on maps of a quarter of the width: 4.5 instead of
    9 multiply-adds per output and channel pair. On a 2-core AMD EPYC (XLA's own convolutions)
    the extractor's 3x3 convolutions ran 1.2x (128 x 128 maps) to 2x (64 x 64, 256 channels)
    faster (BENCHMARKS.md, "CPU scoring speed against 3483a9b").

    Args:
      x: [B, H, W, Cin]; filters: `winograd_filters(kernel)` of a [3, 3, Cin, Cout] (HWIO)
        kernel, 6 x [3, 1, Cin, Cout]; float32 (`Conv2d` uses it for float32 only: in bfloat16
        the transforms' rounding would dominate).
    Returns:
      [B, H, W, Cout], as `conv_xla(x, kernel, 1)` up to float32 rounding (a few 1e-6 of the
      output's largest magnitude).
    """
    if len(filters) != 6 or any(f.shape[:2] != (3, 1) for f in filters):
        raise ValueError("conv3x3_winograd_rows needs the 6 [3, 1, Cin, Cout] kernels of "
                         f"winograd_filters, got shapes {[tuple(f.shape) for f in filters]}")
    b, h, w, _ = x.shape
    cout = filters[0].shape[-1]
    tiles = -(-w // 4)
    # One pixel of padding on each side, as the conv has, and zeros up to whole tiles of 4.
    xp = jnp.pad(x, ((0, 0), (1, 1), (1, 1 + 4 * tiles - w), (0, 0)))
    # Input column a of tile t is xp column 4t + a: 6 strided views [B, H + 2, tiles, Cin].
    columns = [xp[:, :, a:a + 4 * (tiles - 1) + 1:4] for a in range(6)]
    transformed = [_weighted_sum(row, columns) for row in _WINOGRAD_F43_BT]
    products = [jax.lax.conv_general_dilated(v, f, (1, 1), "VALID",
                                             dimension_numbers=("NHWC", "HWIO", "NHWC"))
                for v, f in zip(transformed, filters, strict=True)]
    # The output transform as one broadcast sum over [B, H, tiles, 4, Cout], written in the
    # output's column order: 4 sums and their stack would be two passes over the output (1.03x
    # for a BasicBlock on 128 x 128 maps, the same bits; BENCHMARKS.md, "CPU scoring speed
    # against 3483a9b").
    transform = jnp.asarray(_WINOGRAD_F43_AT, x.dtype)  # [4, 6]
    terms = [p[:, :, :, None, :] * transform[:, u, None] for u, p in enumerate(products)]
    y = functools.reduce(jnp.add, terms)
    return y.reshape(b, h, 4 * tiles, cout)[:, :, :w]


def conv(features: int, kernel: int, stride: int = 1, bias: bool = False, name: str | None = None,
         dtype: Any = jnp.float32, winograd: bool = False) -> Conv2d:
    """A `Conv2d` (PyTorch padding) with a short call signature."""
    return Conv2d(features, kernel, stride, bias, dtype, winograd, name=name)


def batch_norm(train: bool, eps: float, name: str | None = None, dtype: Any = jnp.float32
               ) -> nn.BatchNorm:
    """BatchNorm with PyTorch's defaults (momentum 0.1 there is 0.9 here)."""
    return nn.BatchNorm(use_running_average=not train, momentum=0.9, epsilon=eps, name=name,
                        dtype=dtype)


def upsample2x_align_corners(x: jnp.ndarray) -> jnp.ndarray:
    """Bilinear x2 upsampling with align_corners=True semantics.

    Each axis is interpolated from its two nearest input rows, taken with constant indices:
    the same weights as an [2n, n] interpolation matrix, without the transposes XLA's CPU
    backend puts around such a matmul (the FPN's two upsamplings 12 -> 8 ms,
    BENCHMARKS.md, "CPU scoring speed against 3483a9b").

    Args:
      x: [B, H, W, C].
    Returns:
      [B, 2H, 2W, C]; corner pixels of input and output coincide.
    """
    return _upsample2x_axis(_upsample2x_axis(x, 1), 2)


def _upsample2x_axis(x: jnp.ndarray, axis: int) -> jnp.ndarray:
    """Linear x2 interpolation along `axis` (align_corners=True): output i samples input
    i (n - 1) / (2n - 1). x: [..., n, ...] -> [..., 2n, ...], in x's dtype."""
    n = x.shape[axis]
    if n == 1:
        return jnp.repeat(x, 2, axis=axis)
    # Positions and weights in float32 (those of a float32 [2n, n] interpolation matrix).
    pos = np.arange(2 * n, dtype=np.float32) * np.float32((n - 1) / (2 * n - 1))
    lo = np.clip(np.floor(pos).astype(np.int32), 0, n - 2)
    frac = pos - lo.astype(np.float32)
    shape = [1] * x.ndim
    shape[axis] = 2 * n
    w_lo = jnp.asarray((1.0 - frac).reshape(shape))
    w_hi = jnp.asarray(frac.reshape(shape))
    # Summed in float32 whatever x's dtype, as a matmul accumulates: in bfloat16 the rounded
    # products and sum would be a third less accurate.
    xf = x.astype(jnp.float32)
    y = (jnp.take(xf, lo, axis=axis, mode="clip") * w_lo
         + jnp.take(xf, lo + 1, axis=axis, mode="clip") * w_hi)
    return y.astype(x.dtype)

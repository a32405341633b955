"""Layers (`models.layers`): the align-corners upsampling by taps against interpolation by hand."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from fsnet_jax.models.layers import upsample2x_align_corners


def test_upsample2x_align_corners_interpolates_between_the_corners():
    # Against the interpolation written out in float64: output i of n -> 2n samples input
    # i (n - 1) / (2n - 1); corners coincide; a single row is repeated (on one axis or both);
    # in bfloat16 one rounding from the exact interpolation of its rounded inputs (the taps are
    # summed in float32; rounding products and sums in bfloat16 was 1.8x that here).
    rng = np.random.default_rng(0)

    def exact(x):
        for axis in (1, 2):
            n = x.shape[axis]
            if n == 1:
                x = np.repeat(x, 2, axis)
                continue
            pos = np.arange(2 * n) * (n - 1) / (2 * n - 1)
            lo = np.minimum(np.floor(pos).astype(int), n - 2)
            frac = (pos - lo).reshape([-1 if a == axis else 1 for a in range(4)])
            x = np.take(x, lo, axis) * (1 - frac) + np.take(x, lo + 1, axis) * frac
        return x

    x = rng.normal(size=(2, 3, 5, 4))
    got = np.asarray(upsample2x_align_corners(jnp.asarray(x, jnp.float32)))
    assert got.shape == (2, 6, 10, 4)
    np.testing.assert_allclose(got, exact(x), rtol=0, atol=1e-6 * np.abs(x).max())
    np.testing.assert_array_equal(got[:, [0, -1]][:, :, [0, -1]], x[:, [0, -1]][:, :, [0, -1]]
                                  .astype(np.float32))
    for part in (x[:, :1], x[:, :, :1], x[:, :1, :1]):
        np.testing.assert_allclose(upsample2x_align_corners(jnp.asarray(part, jnp.float32)),
                                   exact(part), rtol=0, atol=1e-6 * np.abs(x).max())
    x_half = jnp.asarray(x, jnp.bfloat16)
    half = upsample2x_align_corners(x_half)
    assert half.dtype == jnp.bfloat16
    want = exact(np.asarray(x_half, np.float64))
    np.testing.assert_allclose(np.asarray(half, np.float64), want, rtol=0,
                               atol=2 ** -8 * np.abs(want).max())

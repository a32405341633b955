"""The CPU-faster forms of the pair encoding against the plain ones or against float64 (tiny
shapes, a few small compilations per test). The stacked shared layers
(`transformer.run_shared_layers`) are pinned by tests/test_parity_official.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fsnet_jax.models.attention import (
    elu_feature_map,
    linear_attention,
    linear_attention_merged_heads,
)
from fsnet_jax.models.layers import upsample2x_align_corners


def test_merged_heads_linear_attention_matches_the_per_head_one():
    # The merged form folds the value projection and the output projection into [C, C] matrices;
    # against projecting the rows and running `linear_attention` per head.
    rng = np.random.default_rng(0)
    b, length, src, heads, dh = 2, 12, 20, 4, 8
    c = heads * dh
    q, k, source = (jnp.asarray(rng.normal(size=(b, n, c)), jnp.float32)
                    for n in (length, src, src))
    w_value, w_out = (jnp.asarray(rng.normal(size=(c, c)) / np.sqrt(c), jnp.float32)
                      for _ in range(2))

    @jax.jit
    def both(q, k, source):
        split = lambda x: x.reshape(*x.shape[:-1], heads, dh)  # noqa: E731
        per_head = jax.vmap(linear_attention)(split(q), split(k), split(source @ w_value))
        merged = linear_attention_merged_heads(q, k, source, lambda m: m @ w_value,
                                               lambda m: m @ w_out, heads)
        return merged, per_head.reshape(b, length, c) @ w_out

    got, want = both(q, k, source)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * float(np.abs(want).max()))


def test_elu_feature_map_is_elu_plus_one():
    # exp(x) for x <= 0 instead of expm1(x) + 1: within float32 rounding of elu(x) + 1 in float64
    # (elu(x) + 1 in float32 rounds to 0 below -17, exp(x) does not: absolute tolerance half an
    # ulp of 1), and the same gradients: 1 at 0, as elu's (no min() whose tie halves it), and
    # finite where exp(x) would overflow (x = 100, 1000).
    x = np.concatenate([np.linspace(-100, 30, 2001), [0.0, -0.0, 1e-30, -1e-30, 100.0, 1e3]])
    exact = np.where(x > 0, x + 1.0, np.exp(np.minimum(x, 0.0)))
    got = elu_feature_map(jnp.asarray(x, jnp.float32))
    np.testing.assert_allclose(got, exact, rtol=2.4e-7, atol=6e-8)
    np.testing.assert_allclose(got, jax.nn.elu(jnp.asarray(x, jnp.float32)) + 1.0, rtol=2.4e-7,
                               atol=6e-8)
    grad = jax.grad(lambda x: elu_feature_map(x).sum())(jnp.asarray(x, jnp.float32))
    np.testing.assert_allclose(grad, np.where(x > 0, 1.0, np.exp(np.minimum(x, 0.0))),
                               rtol=2.4e-7, atol=6e-8)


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

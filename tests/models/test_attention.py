"""Linear attention (`models.attention`): the merged-heads form against the per-head one, and the
feature map elu + 1 (tiny shapes). The stacked shared layers (`transformer.run_shared_layers`) are
pinned by tests/test_parity_official.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fsnet_jax.models.attention import (
    elu_feature_map,
    linear_attention,
    linear_attention_merged_heads,
)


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

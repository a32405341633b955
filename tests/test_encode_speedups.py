"""The CPU-faster forms of the pair encoding against the plain ones (tiny shapes; one jitted
program per test, so that the cost is one small compilation each). The stacked shared layers
(`transformer.run_shared_layers`) are pinned by tests/test_parity_official.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from fsnet_jax.models.attention import linear_attention, linear_attention_merged_heads


def test_merged_heads_linear_attention_matches_the_per_head_one():
    rng = np.random.default_rng(0)
    b, length, src, heads, dh = 2, 12, 20, 4, 8
    q, k, v = (jnp.asarray(rng.normal(size=(b, n, heads * dh)), jnp.float32)
               for n in (length, src, src))

    @jax.jit
    def both(q, k, v):
        split = lambda x: x.reshape(*x.shape[:-1], heads, dh)  # noqa: E731
        per_head = jax.vmap(linear_attention)(split(q), split(k), split(v))
        return linear_attention_merged_heads(q, k, v, heads), per_head.reshape(b, length, -1)

    got, want = both(q, k, v)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)

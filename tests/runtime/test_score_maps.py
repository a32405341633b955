"""Host score maps (`runtime.score_maps`): the general kernel against the pure-JAX einsum, the
official 8 x 16 kernel against the general one."""

import numpy as np
import pytest

from fsnet_jax.runtime import score_maps

pytestmark = pytest.mark.skipif(score_maps.numba is None, reason="numba is not installed")


@pytest.mark.parametrize("queries, positions", [(11, 300), (13, 301), (4, 2), (1, 1)])
def test_official_score_maps_match_the_general_kernel(queries, positions):
    # The 8 heads x 16 channels score maps (heads as vector lanes, written straight into the
    # [P, H] slabs, in query blocks and position tiles, 4 queries x 2 positions at a time) are
    # bitwise those of the general kernel; the sizes leave partial query blocks (8) and
    # sub-blocks (4), partial position tiles (256) and an odd position after the pairs.
    rng = np.random.default_rng(4)
    q = rng.normal(size=(queries, 8, 16)).astype(np.float32)
    keys = rng.normal(size=(positions, 8, 16)).astype(np.float32)
    got = score_maps.score_maps_cpu(q, keys)
    want = np.full_like(got, np.nan)
    scale = np.float32(1.0) / np.sqrt(np.float32(16))
    score_maps._compiled_maps(np.ascontiguousarray(q * scale),
                          np.ascontiguousarray(keys.transpose(1, 2, 0)), want)
    assert got.shape == (queries, positions, 8) and np.isfinite(got).all()
    np.testing.assert_array_equal(got, want)


def test_host_score_maps_match_the_einsum():
    from fsnet_jax.models.epipolar_attention import make_context
    from fsnet_jax.runtime import score_maps

    rng = np.random.default_rng(3)
    q = rng.normal(size=(12, 4, 8)).astype(np.float32)
    keys = rng.normal(size=(30, 4, 8)).astype(np.float32)
    want = make_context(q[:, 0], q, keys, keys[:, 0], q[:, 0], True).scores
    got = score_maps.score_maps_cpu(q, keys)
    assert got.shape == (12, 30, 4)
    np.testing.assert_allclose(got, np.asarray(want), rtol=1e-5, atol=1e-6)


"""Dense ground-truth correspondences: geometry, visibility and the depth-consistency check."""

import numpy as np
import pytest

from fsnet_jax.geometry.dense_correspondences import dense_correspondences, mean_dense_residual

K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]])


def _rot_y(deg):
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_warp_matches_projection_of_backprojected_points():
    depth0 = np.full((48, 64), 2.0)
    T = _pose(_rot_y(5.0), np.array([-0.1, 0.02, 0.05]))
    k0, k1 = dense_correspondences(depth0, K, K, T, step=4)
    assert k0.shape == k1.shape and k0.shape[1] == 2 and len(k0) > 50
    # Independent reconstruction: ray through the pixel scaled to z = 2, moved, projected.
    rays = np.c_[(k0 - K[:2, 2]) / 100.0, np.ones(len(k0))] * 2.0
    X1 = rays @ T[:3, :3].T + T[:3, 3]
    expected = X1[:, :2] / X1[:, 2:] * 100.0 + K[:2, 2]
    np.testing.assert_allclose(k1, expected, atol=1e-9)
    assert np.all((k1 > -0.5) & (k1 < np.array([63.5, 47.5])))


def test_no_depth_and_outside_points_are_dropped():
    depth0 = np.full((48, 64), 2.0)
    depth0[:, :32] = 0.0
    depth0[0, 40] = np.nan
    # A large sideways move pushes the right part of view 0 out of view 1.
    T = _pose(np.eye(3), np.array([-0.5, 0.0, 0.0]))
    k0, k1 = dense_correspondences(depth0, K, K, T, step=1)
    assert np.all(k0[:, 0] >= 32)
    assert not np.any((k0[:, 0] == 40) & (k0[:, 1] == 0))
    # x1 = x0 - 25 px; only x0 - 25 < 63.5 survive (all of them here) and x0 - 25 > -0.5.
    np.testing.assert_allclose(k1[:, 0], k0[:, 0] - 25.0)
    assert k0[:, 0].min() == 32 and len(k0) == 32 * 48 - 1
    T_far = _pose(np.eye(3), np.array([-1.0, 0.0, 0.0]))  # 50 px shift: x0 < 50 drop out
    k0_far, k1_far = dense_correspondences(depth0, K, K, T_far, step=1)
    assert k0_far[:, 0].min() == 50 and np.all(k1_far[:, 0] > -0.5)


def test_depth_consistency_rejects_occluded_points():
    depth0 = np.full((48, 64), 2.0)
    T = _pose(np.eye(3), np.array([-0.1, 0.0, 0.0]))  # 5 px shift, the plane stays at z = 2
    depth1 = np.full((48, 64), 2.0)
    depth1[10:20, 10:20] = 1.0  # an occluder seen only by camera 1
    depth1[30:, :] = 0.0  # no depth there: cannot be verified, dropped
    k0, k1 = dense_correspondences(depth0, K, K, T, depth1=depth1, step=1)
    k0_all, _ = dense_correspondences(depth0, K, K, T, step=1)
    assert len(k0) < len(k0_all)
    n1 = np.rint(k1).astype(int)
    assert not np.any((n1[:, 0] >= 10) & (n1[:, 0] < 20) & (n1[:, 1] >= 10) & (n1[:, 1] < 20))
    assert np.all(n1[:, 1] < 30)
    # A small depth error passes the default 20 % tolerance, a large one does not.
    assert len(dense_correspondences(depth0, K, K, T, depth1=np.full((48, 64), 2.2))[0]) > 0
    assert len(dense_correspondences(depth0, K, K, T, depth1=np.full((48, 64), 3.0))[0]) == 0


def test_points_behind_camera_one_are_dropped_and_shapes_checked():
    depth0 = np.full((48, 64), 1.0)
    T = _pose(np.eye(3), np.array([0.0, 0.0, -2.0]))  # scene ends up behind camera 1
    k0, k1 = dense_correspondences(depth0, K, K, T)
    assert k0.shape == (0, 2) and k1.shape == (0, 2)
    with pytest.raises(ValueError, match="K1"):
        dense_correspondences(depth0, K, np.eye(2), T)
    with pytest.raises(ValueError, match="depth0"):
        dense_correspondences(np.ones(5), K, K, T)


def test_mean_dense_residual_chunks_without_changing_the_mean():
    """Run on NaN-padded chunks of a few sizes (one compilation for every pair of a size class,
    bounded memory), the mean is the unchunked one: the padding is left out, not averaged in as
    +inf or 0, and chunks beyond the largest size add up."""
    from fsnet_jax.geometry.dense_correspondences import MAX_RESIDUAL_CHUNK
    from fsnet_jax.geometry.residuals import sampson
    from fsnet_jax.geometry.two_view import sampson_signed

    rng = np.random.default_rng(0)
    fundamentals = rng.normal(size=(5, 3, 3))
    sizes = (1100, 1900, MAX_RESIDUAL_CHUNK + 3000)  # a 2048 chunk twice, then two 16384 ones
    before = sampson._cache_size()
    for m in sizes:
        d0, d1 = rng.uniform(0, 640, (m, 2)), rng.uniform(0, 480, (m, 2))
        d0[7] = np.nan  # a non-finite row of the pair's own is still left out
        mean = mean_dense_residual(sampson, fundamentals, d0, d1)
        r = np.abs(sampson_signed(fundamentals.astype(np.float32), d0.astype(np.float32),
                                  d1.astype(np.float32))).astype(np.float64)
        # float32 residuals, summed in float64 in two different orders.
        np.testing.assert_allclose(mean, np.nanmean(r, axis=1), rtol=1e-5)
    assert sampson._cache_size() - before <= 2

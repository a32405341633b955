"""F <-> E, normalisation, E -> (R, t) with cheirality, and the pose-error conventions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from geometry_synthetic import make_scene, model_distance, rotation, skew

from fsnet_jax.geometry.two_view import (
    epipolar_orientation,
    essential_from_fundamental,
    essential_from_pose,
    fundamental_from_essential,
    normalize_points,
    pose_errors_of_fundamentals,
    pose_from_essential,
    rotation_error_deg,
    translation_error_deg,
)


def test_fundamental_essential_round_trip_and_constraint():
    s = make_scene(0)
    F = fundamental_from_essential(s.E, s.K0, s.K1)
    assert model_distance(F, s.F) < 1e-12
    assert model_distance(essential_from_fundamental(F, s.K0, s.K1), s.E) < 1e-12
    x0h = np.c_[s.kpts0, np.ones(len(s.kpts0))]
    x1h = np.c_[s.kpts1, np.ones(len(s.kpts1))]
    residual = np.einsum("mi,ij,mj->m", x1h, F, x0h)
    assert np.abs(residual).max() < 1e-10 * np.abs(F).max() * 640**2
    batch = fundamental_from_essential(np.stack([s.E, 2 * s.E]), s.K0, s.K1)
    assert batch.shape == (2, 3, 3) and model_distance(batch[1], s.F) < 1e-12


def test_essential_from_pose_numpy_jax_and_batched():
    s = make_scene(0)
    R, t = s.T[:3, :3], s.T[:3, 3]
    E = essential_from_pose(R, t)
    np.testing.assert_allclose(E, skew(t) @ R, atol=1e-15)
    assert model_distance(E, s.E) < 1e-12
    both = essential_from_pose(np.stack([R, R]), np.stack([t, 2 * t]))
    np.testing.assert_allclose(both[1], 2 * E, atol=1e-14)
    np.testing.assert_allclose(np.asarray(essential_from_pose(jnp.asarray(R, jnp.float32),
                                                              jnp.asarray(t, jnp.float32))),
                               E, atol=1e-5)


def test_normalize_points_inverts_the_projection():
    s = make_scene(1)
    x0n = normalize_points(s.kpts0, s.K0)
    np.testing.assert_allclose(x0n, s.points[:, :2] / s.points[:, 2:], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_pose_from_essential_recovers_pose_and_counts_all_in_front(seed):
    s = make_scene(seed, n=80)
    x0n, x1n = normalize_points(s.kpts0, s.K0), normalize_points(s.kpts1, s.K1)
    for sign in (1.0, -1.0):  # E's sign must not matter
        R, t, n = pose_from_essential(sign * s.E, x0n, x1n)
        assert rotation_error_deg(R, s.T[:3, :3]) < 1e-6
        t_gt = s.T[:3, 3] / np.linalg.norm(s.T[:3, 3])
        np.testing.assert_allclose(t, t_gt, atol=1e-8)  # the cheirality test fixes t's sign
        assert n == 80


def test_pose_from_essential_batched_and_jax_matches_numpy():
    scenes = [make_scene(i, n=60) for i in range(3)]
    s = scenes[0]
    x0n, x1n = normalize_points(s.kpts0, s.K0), normalize_points(s.kpts1, s.K1)
    E = np.stack([sc.E for sc in scenes])
    R, t, n = pose_from_essential(E, x0n, x1n)
    assert R.shape == (3, 3, 3) and t.shape == (3, 3) and n.shape == (3,)
    Rj, tj, nj = jax.jit(pose_from_essential)(
        jnp.asarray(E, jnp.float32), jnp.asarray(x0n, jnp.float32), jnp.asarray(x1n, jnp.float32)
    )
    assert isinstance(Rj, jax.Array)
    np.testing.assert_allclose(np.asarray(Rj), R, atol=1e-4)
    np.testing.assert_allclose(np.asarray(tj), t, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(nj), n)


def test_rotation_error_hand_computed_cases():
    I = np.eye(3)
    assert rotation_error_deg(I, I) == pytest.approx(0.0, abs=1e-12)
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert rotation_error_deg(Rz90, I) == pytest.approx(90.0)
    assert rotation_error_deg(I, Rz90) == pytest.approx(90.0)
    assert rotation_error_deg(Rz90 @ Rz90, I) == pytest.approx(180.0)
    # Small angles stay accurate (arccos of the trace would lose them).
    assert rotation_error_deg(rotation([0.0, 1e-7, 0.0]), I) == pytest.approx(np.degrees(1e-7))
    R = rotation([0.3, -0.2, 0.1])
    assert rotation_error_deg(R @ rotation([0, 0, np.radians(30)]), R) == pytest.approx(30.0)
    batch = rotation_error_deg(np.stack([I, Rz90]), I)
    np.testing.assert_allclose(batch, [0.0, 90.0], atol=1e-12)


def test_translation_error_hand_computed_cases_and_sign_folding():
    t = np.array([1.0, 0.0, 0.0])
    assert translation_error_deg(t, t) == pytest.approx(0.0, abs=1e-12)
    assert translation_error_deg(-t, t) == pytest.approx(0.0, abs=1e-12)  # flipped: folded
    assert translation_error_deg(3 * t, t) == pytest.approx(0.0, abs=1e-12)  # scale-free
    assert translation_error_deg(np.array([0.0, 1.0, 0.0]), t) == pytest.approx(90.0)
    assert translation_error_deg(np.array([1.0, 1.0, 0.0]), t) == pytest.approx(45.0)
    assert translation_error_deg(np.array([-1.0, 1.0, 0.0]), t) == pytest.approx(45.0)  # 135 -> 45
    out = translation_error_deg(jnp.asarray([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]), jnp.asarray(t))
    np.testing.assert_allclose(np.asarray(out), [90.0, 0.0], atol=1e-5)


def test_pose_errors_of_fundamentals():
    s = make_scene(4, n=100)
    R_bad = rotation([0.0, np.radians(10), 0.0]) @ s.T[:3, :3]
    t_gt = s.T[:3, 3]
    t_perp = np.cross(t_gt, [0.0, 0.0, 1.0])
    F_bad = np.linalg.inv(s.K1).T @ skew(t_gt) @ R_bad @ np.linalg.inv(s.K0)
    F_perp = np.linalg.inv(s.K1).T @ skew(t_perp) @ s.T[:3, :3] @ np.linalg.inv(s.K0)
    F = np.stack([s.F, -1e-6 * s.F, F_bad, F_perp, np.full((3, 3), np.nan), np.zeros((3, 3))])
    err_R, err_t = pose_errors_of_fundamentals(F, s.K0, s.K1, s.kpts0, s.kpts1, s.T)
    np.testing.assert_allclose(err_R[:2], 0.0, atol=1e-6)
    np.testing.assert_allclose(err_t[:2], 0.0, atol=1e-6)
    assert err_R[2] == pytest.approx(10.0, abs=1e-6) and err_t[2] < 1e-6
    assert err_t[3] == pytest.approx(90.0, abs=1e-6)
    np.testing.assert_array_equal(err_R[4:], 180.0)
    np.testing.assert_array_equal(err_t[4:], 180.0)


def test_pose_errors_ignore_nan_correspondences():
    s = make_scene(5, n=50)
    k0, k1 = s.kpts0.copy(), s.kpts1.copy()
    k0[:5] = np.nan
    err_R, err_t = pose_errors_of_fundamentals(s.F[None], s.K0, s.K1, k0, k1, s.T)
    assert err_R[0] < 1e-6 and err_t[0] < 1e-6


def test_epipolar_orientation_puts_real_points_on_one_side():
    # Forward motion: both epipoles in view, so random pairs fall on either side.
    rng = np.random.default_rng(0)
    R = rotation(np.array([0.02, -0.05, 0.01]))
    t = np.array([0.1, 0.05, 0.8])
    X = rng.uniform([-2.5, -2, 4], [2.5, 2, 9], (200, 3))
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    p0, p1 = X @ K.T, (X @ R.T + t) @ K.T
    x0h, x1h = p0 / p0[:, 2:], p1 / p1[:, 2:]
    F = fundamental_from_essential(essential_from_pose(R, t), K, K)
    side = epipolar_orientation(F, x0h, x1h)
    assert abs(side.sum()) == len(side)  # every point on one side
    np.testing.assert_array_equal(epipolar_orientation(-F, x0h, x1h), -side)
    # Random pairs (x1 uniform in the image): both sides.
    x1r = np.c_[rng.uniform([0, 0], [640, 480], (200, 2)), np.ones(200)]
    share = np.mean(epipolar_orientation(F, x0h, x1r) == side[0])
    assert 0.2 < share < 0.8
    np.testing.assert_array_equal(
        np.asarray(epipolar_orientation(jnp.asarray(F), jnp.asarray(x0h), jnp.asarray(x1h))),
        side)

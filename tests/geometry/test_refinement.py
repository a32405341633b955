"""Refinement: exact on clean data, stays on its manifold, lowers the pose error on noisy data."""

import numpy as np
import pytest
from geometry_synthetic import make_scene, model_distance
from minimal_solvers_reference import five_point, seven_point
from scipy.spatial.transform import Rotation

from fsnet_jax.geometry.refinement import (
    eight_point,
    homogeneous,
    lm_essential,
    lm_fundamental,
    project_to_essential,
    refine,
    refine_essential,
    refine_fundamental,
    robust_lm,
    rodrigues,
)
from fsnet_jax.geometry.two_view import (
    fundamental_from_essential,
    normalize_points,
    pose_errors_of_fundamentals,
    sampson_signed,
)


def test_eight_point_is_exact_on_clean_data_and_rank_two():
    s = make_scene(0, n=40)
    F = eight_point(s.kpts0, s.kpts1)
    assert model_distance(F, s.F) < 1e-8
    assert abs(np.linalg.det(F)) < 1e-12
    assert eight_point(s.kpts0[:7], s.kpts1[:7]) is None
    assert eight_point(np.zeros((10, 2)), np.zeros((10, 2))) is None
    k0 = s.kpts0.copy()
    k0[:3] = np.nan  # NaN rows are skipped, not propagated
    assert model_distance(eight_point(k0, s.kpts1), s.F) < 1e-8


def test_project_to_essential_and_lm_stay_on_their_manifolds():
    rng = np.random.default_rng(0)
    E = project_to_essential(rng.normal(size=(3, 3)))
    sv = np.linalg.svd(E, compute_uv=False)
    np.testing.assert_allclose(sv, [sv[0], sv[0], 0.0], atol=1e-12)
    s = make_scene(1, n=60, noise_px=1.0)
    F = lm_fundamental(s.F * (1 + rng.normal(0, 1e-2, (3, 3))), s.kpts0, s.kpts1)
    sv = np.linalg.svd(F, compute_uv=False)
    assert sv[2] < 1e-12 * sv[0]
    E = lm_essential(s.E + rng.normal(0, 1e-2, (3, 3)), s.kpts0, s.kpts1, s.K0, s.K1)
    sv = np.linalg.svd(E, compute_uv=False)
    np.testing.assert_allclose(sv[1] / sv[0], 1.0, atol=1e-12)
    assert sv[2] < 1e-12
    # LM lowers the Sampson cost it minimises.
    A1, A0 = np.linalg.inv(s.K1).T, np.linalg.inv(s.K0)
    start = project_to_essential(s.E + rng.normal(0, 1e-2, (3, 3)))
    refined = lm_essential(start, s.kpts0, s.kpts1, s.K0, s.K1)
    cost = [np.sum(sampson_signed(A1 @ M @ A0, s.kpts0, s.kpts1) ** 2) for M in (start, refined)]
    assert cost[1] < cost[0]


def _pose_error(F, s):
    err_R, err_t = pose_errors_of_fundamentals(F[None], s.K0, s.K1, s.kpts0, s.kpts1, s.T)
    return max(err_R[0], err_t[0])


def test_refinement_lowers_pose_error_in_most_seeds():
    better_F = better_E = trials = 0
    for seed in range(10):
        s = make_scene(100 + seed, n=120, noise_px=1.0)
        Fs = seven_point(s.kpts0[:7], s.kpts1[:7])
        Es = five_point(normalize_points(s.kpts0[:5], s.K0), normalize_points(s.kpts1[:5], s.K1))
        if len(Fs) == 0 or len(Es) == 0:
            continue
        trials += 1
        # Start from the minimal-sample root closest to the truth, as a scorer would pick.
        F = min(Fs, key=lambda M: _pose_error(M, s))
        better_F += _pose_error(refine_fundamental(F, s.kpts0, s.kpts1), s) < _pose_error(F, s)
        Fe = [fundamental_from_essential(M, s.K0, s.K1) for M in Es]
        i = int(np.argmin([_pose_error(M, s) for M in Fe]))
        E_ref = refine_essential(Es[i], s.kpts0, s.kpts1, s.K0, s.K1)
        better_E += _pose_error(fundamental_from_essential(E_ref, s.K0, s.K1), s) < _pose_error(
            Fe[i], s
        )
    assert trials >= 8
    assert better_F >= 0.8 * trials, (better_F, trials)
    assert better_E >= 0.8 * trials, (better_E, trials)


def test_lm_fundamental_always_returns_unit_norm():
    s = make_scene(2, n=30, noise_px=0.5)
    for scale in (1e-6, 1.0, 1e3):
        for n in (30, 5):  # LM, and too few points for LM
            F = lm_fundamental(s.F * scale, s.kpts0[:n], s.kpts1[:n])
            assert np.linalg.norm(F) == pytest.approx(1.0, abs=1e-12)
    # A zero or non-finite start has no unit-norm version: a clear error, not a zero matrix.
    for bad in (np.zeros((3, 3)), np.full((3, 3), np.nan)):
        with pytest.raises(ValueError, match="finite and non-zero"):
            lm_fundamental(bad, s.kpts0, s.kpts1)


def test_refinement_survives_too_few_or_degenerate_inliers():
    s = make_scene(2, n=30)
    F = refine_fundamental(s.F, s.kpts0[:5], s.kpts1[:5])  # too few for 8-point or LM
    assert model_distance(F, s.F) < 1e-12
    F = refine_fundamental(s.F, np.zeros((20, 2)), np.zeros((20, 2)))
    assert np.all(np.isfinite(F))
    E = refine_essential(s.E, s.kpts0[:3], s.kpts1[:3], s.K0, s.K1)
    assert model_distance(E, s.E) < 1e-9


def test_rodrigues_is_scipys_rotation_vector_map():
    scale = np.r_[np.ones(10), np.full(10, 1e-9)][:, None]  # and below the small-angle cut
    w = np.random.default_rng(0).normal(size=(20, 3)) * scale
    np.testing.assert_allclose(rodrigues(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-15)
    assert rodrigues(np.zeros(3)).shape == (3, 3) and np.array_equal(rodrigues(np.zeros(3)),
                                                                     np.eye(3))


def test_refine_chooses_the_algorithm_by_its_option():
    s = make_scene(5, n=80, noise_px=0.5, outlier_ratio=0.2)
    inl = s.inlier
    F0 = s.F + 1e-3 * np.abs(s.F).max() * np.random.default_rng(1).normal(size=(3, 3))
    np.testing.assert_array_equal(refine(F0, s.kpts0[inl], s.kpts1[inl], "F"),
                                  refine_fundamental(F0, s.kpts0[inl], s.kpts1[inl]))
    np.testing.assert_array_equal(
        refine(s.E, s.kpts0[inl], s.kpts1[inl], "E", s.K0, s.K1),
        refine_essential(s.E, s.kpts0[inl], s.kpts1[inl], s.K0, s.K1))
    robust = refine(F0, s.kpts0, s.kpts1, "F", method="magsac", tau_px=3.0)
    np.testing.assert_array_equal(robust, robust_lm(F0, homogeneous(s.kpts0),
                                                    homogeneous(s.kpts1), "F", 3.0)[0])
    assert model_distance(robust, s.F) < model_distance(F0 / np.linalg.norm(F0), s.F)
    with pytest.raises(ValueError, match="method"):
        refine(F0, s.kpts0, s.kpts1, "F", method="ransac")
    with pytest.raises(ValueError, match="intrinsics"):
        refine(s.E, s.kpts0, s.kpts1, "E")

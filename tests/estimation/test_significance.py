"""Model significance and degeneracy: the estimator says "no" to noise, lines and F's planes, and
"yes" to real motions; seed=None is fresh randomness that the result reports."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fsnet_jax.data.synthetic_matches import synthetic_pair
from fsnet_jax.errors import InputError
from fsnet_jax.estimation import (
    RansacOptions,
    estimate_fundamental,
    estimate_relative_pose,
)
from fsnet_jax.estimation.significance import (
    SCALES,
    chance_shares,
    estimate_log10_nfa,
    log10_nfa,
    min_significant_support,
    model_log10_nfa,
    null_pairs,
)
from fsnet_jax.geometry.refinement import homogeneous
from fsnet_jax.geometry.two_view import pose_errors_of_fundamentals, rotation_error_deg

K = np.array([[576.0, 0.0, 320.0], [0.0, 576.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = np.array([640.0, 480.0])


def _noise(seed: int, n: int):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, SIZE, (n, 2)), rng.uniform(0, SIZE, (n, 2))


def test_the_issue_one_liner_is_not_significant():
    r = np.random.default_rng(0)
    K1 = np.array([[1e3, 0, 640], [0, 1e3, 480], [0, 0, 1]])
    e = estimate_relative_pose(r.uniform(0, 900, (300, 2)), r.uniform(0, 900, (300, 2)), K1, K1)
    assert not e.success and e.failure_reason == "not significant"
    assert e.log10_nfa > 0 and e.E is None and e.num_inliers == 0
    # Sampling gave up early (the default budget is 100,000 samples).
    assert e.iterations < 20_000


@pytest.mark.parametrize("kind,n", [("E", 30), ("E", 150), ("F", 30), ("F", 150)])
def test_random_matches_are_not_significant(kind, n):
    for seed in range(2):
        x0, x1 = _noise(seed, n)
        res = (estimate_relative_pose(x0, x1, K, K) if kind == "E"
               else estimate_fundamental(x0, x1))
        assert not res.success, (seed, res.log10_nfa, res.num_inliers)
        assert res.failure_reason == "not significant"
        assert res.log10_nfa > 0.0


def test_max_nfa_sets_the_level_and_inf_turns_the_test_off():
    x0, x1 = _noise(0, 60)
    off = estimate_relative_pose(x0, x1, K, K,
                                 ransac=RansacOptions(max_nfa=math.inf, max_iterations=3000))
    assert off.success and off.log10_nfa > 0.0  # reported, not tested
    pair = synthetic_pair(np.random.default_rng(4), 60, 0.5)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    res = estimate_relative_pose(*args)
    assert res.success and res.log10_nfa < -3
    # A level below the model's NFA rejects it; the same model and NFA otherwise.
    strict = estimate_relative_pose(
        *args, ransac=RansacOptions(max_nfa=10.0 ** (res.log10_nfa - 1)))
    assert not strict.success and strict.failure_reason == "not significant"
    assert strict.log10_nfa == pytest.approx(res.log10_nfa)
    for bad in (0.0, -1.0, "1", None):
        with pytest.raises(InputError, match="max_nfa"):
            RansacOptions(max_nfa=bad)


@pytest.mark.parametrize("kind", ["E", "F"])
def test_real_motions_are_significant(kind):
    for num, outliers in ((25, 0.2), (200, 0.75)):
        pair = synthetic_pair(np.random.default_rng([7, num]), num, outliers,
                              calibrated=kind == "E")
        res = (estimate_relative_pose(pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
               if kind == "E" else estimate_fundamental(pair["kpts0"], pair["kpts1"]))
        assert res.success, (num, outliers, res.failure_reason, res.log10_nfa)
        assert res.log10_nfa < 0.0
        assert np.mean(pair["is_inlier"][res.inlier_mask]) > 0.8


@pytest.mark.parametrize("num,outliers,case", [(60, 0.75, 0), (60, 0.75, 17), (25, 0.5, 7),
                                               (25, 0.5, 9)])
def test_few_true_inliers_give_a_significant_f(num, outliers, case):
    # Pairs of the peers benchmark (its seeds: 15 true inliers among 60 matches, 12 among 25)
    # that the estimator gets within 10 degrees. F's test counting every 7-point sample as
    # N_tests and both sides of the epipole rejected them (log10 NFA 0.4, 1.4, 0.01, 1.9;
    # BENCHMARKS.md); 25 / 50 % case 7 also needs F's sampling exit at the hypergeometric
    # chance of an all-inlier sample (at (k / M)^7 it stopped after 1,600 samples, rejected at
    # 0.8). Case 1 of 60 / 75 % (1.0 degrees) is still rejected, at 0.24.
    pair = synthetic_pair(np.random.default_rng([0, 1, num, round(outliers * 100), case]), num,
                          outliers, calibrated=False)
    res = estimate_fundamental(pair["kpts0"], pair["kpts1"])
    assert res.success, (res.failure_reason, res.log10_nfa)
    assert res.log10_nfa < 0.0
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = pair["R"], pair["t"]
    inl = pair["is_inlier"]
    e_R, e_t = pose_errors_of_fundamentals(res.F, pair["K0"], pair["K1"], pair["kpts0"][inl],
                                           pair["kpts1"][inl], T)
    assert max(float(e_R[0]), float(e_t[0])) < 10.0


def test_f_nfa_counts_the_samples_drawn_and_one_side_of_the_epipole():
    pair = synthetic_pair(np.random.default_rng(5), 80, 0.5, calibrated=False)
    x0h, x1h = homogeneous(pair["kpts0"]), homogeneous(pair["kpts1"])
    null0, null1 = null_pairs(x0h, x1h)
    radii = np.asarray(SCALES)
    nfa = {s: model_log10_nfa("F", pair["F"], x0h, x1h, null0, null1, radii, s)[0]
           for s in (1000, 2000, None)}
    assert nfa[2000] - nfa[1000] == pytest.approx(math.log10(2.0))
    # None: every 7-point sample, C(80, 7) = 3.2e9 of them.
    assert nfa[None] - nfa[1000] == pytest.approx(math.log10(3176716400 / 1000), rel=1e-6)
    assert nfa[1000] < -10
    # The same support split between the two sides of the epipole is far less significant:
    # mirror x1 of every other inlier through the epipole along its epipolar line.
    u, _, _ = np.linalg.svd(pair["F"])
    e1 = u[:, 2] / u[2, 2]
    moved = x1h.copy()
    flip = np.flatnonzero(pair["is_inlier"])[::2]
    moved[flip, :2] = 2 * e1[:2] - x1h[flip, :2]
    mixed = model_log10_nfa("F", pair["F"], x0h, moved, null0, null1, radii, 1000)[0]
    assert mixed > nfa[1000] + 3
    # An estimate's F test: both tests run, the final model's with every sample as N_tests.
    union, _ = estimate_log10_nfa("F", pair["F"], [pair["F"]], 1000, x0h, x1h, null0, null1,
                                  radii)
    assert union == pytest.approx(nfa[1000] + math.log10(2.0))
    alone, _ = estimate_log10_nfa("F", pair["F"], [], 1000, x0h, x1h, null0, null1, radii)
    assert alone == pytest.approx(nfa[None] + math.log10(2.0))


def _line(rng, n):
    s = rng.uniform(0, 1, n)
    a, b, c, d = rng.uniform(0, SIZE, (4, 2))
    x0 = a + s[:, None] * (b - a) + rng.normal(0, 1, (n, 2))
    x1 = c + s[:, None] * (d - c) + rng.normal(0, 1, (n, 2))
    return x0, x1


def test_noisy_collinear_points_are_degenerate():
    x0, x1 = _line(np.random.default_rng(0), 60)
    for res in (estimate_relative_pose(x0, x1, K, K), estimate_fundamental(x0, x1)):
        assert not res.success
        assert "line" in res.failure_reason, res.failure_reason
    # Exactly collinear points fail before sampling.
    t = np.linspace(0, 1, 30)[:, None]
    res = estimate_fundamental(t * [600, 400], np.random.default_rng(1).uniform(0, 480, (30, 2)))
    assert not res.success and res.failure_reason == "all points collinear"
    assert res.iterations == 0


def _plane_pair(rng, n, noise=0.5):
    """Matches of points on one plane (z = 4 + 0.3 x) seen by two cameras."""
    angle = np.deg2rad(10.0)
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    t = np.array([0.5, 0.1, 0.05])
    uv = rng.uniform([40, 40], SIZE - 40, (n, 2))
    ray = (np.linalg.inv(K) @ np.c_[uv, np.ones(n)].T).T
    z = 4.0 / (1.0 - 0.3 * ray[:, 0])
    X = ray * z[:, None]
    Y = (X @ R.T + t) @ K.T
    x1 = Y[:, :2] / Y[:, 2:]
    return (uv + rng.normal(0, noise, (n, 2)), x1 + rng.normal(0, noise, (n, 2)), R,
            t / np.linalg.norm(t))


def test_a_plane_leaves_f_undetermined_but_not_e():
    x0, x1, R, _ = _plane_pair(np.random.default_rng(0), 150)
    f = estimate_fundamental(x0, x1)
    assert not f.success and "homography" in f.failure_reason, f.failure_reason
    e = estimate_relative_pose(x0, x1, K, K)
    assert e.success, e.failure_reason
    assert float(rotation_error_deg(e.R, R)) < 2.0


def test_seed_none_is_fresh_randomness_reported_in_the_result():
    pair = synthetic_pair(np.random.default_rng(3), 80, 0.5)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    a = estimate_relative_pose(*args, seed=None)
    b = estimate_relative_pose(*args, seed=None)
    assert isinstance(a.seed, int) and a.seed >= 0 and a.seed != b.seed
    again = estimate_relative_pose(*args, seed=a.seed)
    np.testing.assert_array_equal(again.E, a.E)
    np.testing.assert_array_equal(again.inlier_mask, a.inlier_mask)
    assert again.iterations == a.iterations
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(InputError, match="seed"):
            estimate_relative_pose(*args, seed=bad)


def test_nfa_falls_with_support_and_matches_the_least_significant_support():
    rng = np.random.default_rng(0)
    m = 200
    x0, x1 = homogeneous(rng.uniform(0, SIZE, (m, 2))), homogeneous(rng.uniform(0, SIZE, (m, 2)))
    null0, null1 = null_pairs(x0, x1)
    assert len(null0) == 20_000
    F = np.array([[0, -1e-3, 0.2], [1e-3, 0, -0.3], [-0.2, 0.3, 1.0]])
    radii = np.array([1.0])
    alpha = chance_shares(F, null0, null1, radii)
    assert 0 < alpha[0] < 0.05
    k_min = min_significant_support("E", m, float(alpha[0]), 1.0)
    assert 5 < k_min < m
    values = []
    for k in (k_min - 1, k_min, k_min + 5):
        r = np.full(m, 10.0)
        r[:k] = 0.1
        values.append(log10_nfa("E", r, alpha, radii))
    assert values[0] >= 0.0 > values[1] > values[2]
    # Fewer matches than a minimal sample: never significant.
    assert min_significant_support("F", 7, 0.01, 1.0) == 8
    # All ordered pairs of a small set.
    small0, _ = null_pairs(x0[:10], x1[:10])
    assert len(small0) == 90


def test_progress_bar_and_compile_time_are_reported_apart(monkeypatch, capsys):
    from fsnet_jax.estimation import estimator, ransac

    pair = synthetic_pair(np.random.default_rng(3), 80, 0.5)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    monkeypatch.setattr(estimator, "_COMPILED", set())
    monkeypatch.setattr(ransac, "PROGRESS_AFTER_S", 0.0)
    first = estimate_relative_pose(*args, progress=True)
    assert first.timings["compile"] > 0
    assert "estimate E" in capsys.readouterr().err
    second = estimate_relative_pose(*args)
    assert "compile" not in second.timings and not capsys.readouterr().err
    np.testing.assert_array_equal(first.E, second.E)


def test_option_structs_are_frozen_and_checked_when_built():
    import dataclasses

    from fsnet_jax.estimation import FSNetOptions, RefineOptions

    opts = RansacOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.max_iterations = 3
    assert opts.sample_floor == 50 and RansacOptions(max_iterations=20).sample_floor == 20
    for cls, field, bad in ((RansacOptions, "confidence", 1.0), (RansacOptions, "batch_size", 0),
                            (RansacOptions, "max_iterations", 2.5),
                            (RansacOptions, "stopping_inliers", "all"),
                            (RefineOptions, "local_optimization", "gn"),
                            (RefineOptions, "lo_iterations", -1),
                            (FSNetOptions, "num_candidates", 0),
                            (FSNetOptions, "max_hypotheses", True)):
        with pytest.raises(InputError, match=field):
            cls(**{field: bad})
    x0, x1 = _noise(0, 40)
    with pytest.raises(InputError, match="ransac: expected a RansacOptions"):
        estimate_fundamental(x0, x1, ransac={"max_iterations": 10})
    with pytest.raises(TypeError, match="unexpected keyword"):
        estimate_fundamental(x0, x1, max_iteration=10)

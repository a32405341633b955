"""The two-view estimator: exactness, outlier regimes, determinism, degenerate and hostile input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from geometry_synthetic import _same_up_to_sign
from scipy.spatial.transform import Rotation

from fsnet_jax.data.synthetic_matches import synthetic_pair
from fsnet_jax.errors import InputError
from fsnet_jax.estimation import (
    RansacOptions,
    RefineOptions,
    estimate_fundamental,
    estimate_relative_pose,
)
from fsnet_jax.geometry.magsac import BatchScorer, cheiral_scores
from fsnet_jax.geometry.refinement import homogeneous, robust_lm
from fsnet_jax.geometry.two_view import (
    essential_from_pose,
    normalize_points,
    pose_errors_of_fundamentals,
    rotation_error_deg,
    sampson_signed,
    translation_error_deg,
)


def _pose_error(result, pair) -> float:
    return max(float(rotation_error_deg(result.R, pair["R"])),
               float(translation_error_deg(result.t, pair["t"])))


def test_noise_free_correspondences_give_the_exact_pose():
    pair = synthetic_pair(np.random.default_rng(3), 100, 0.0, noise_px=0.0)
    res = estimate_relative_pose(pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    assert res.success and res.num_inliers == 100
    assert _pose_error(res, pair) < 1e-4
    res = estimate_fundamental(pair["kpts0"], pair["kpts1"])
    assert res.success and res.E is None and res.R is None
    assert _same_up_to_sign(res.F, pair["F"]) < 1e-6


@pytest.mark.parametrize("num,outliers,max_error", [(25, 0.2, 8.0), (60, 0.5, 5.0),
                                                      (200, 0.5, 2.0), (200, 0.75, 3.0)])
def test_outlier_regimes_recover_the_pose(num, outliers, max_error):
    pair = synthetic_pair(np.random.default_rng(12), num, outliers)
    res = estimate_relative_pose(pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"],
                                 ransac=RansacOptions(max_iterations=3000))
    assert res.success, res.failure_reason
    assert _pose_error(res, pair) < max_error
    # Most reported inliers are true inliers.
    assert np.mean(pair["is_inlier"][res.inlier_mask]) > 0.9


def test_stopping_on_the_inliers_within_the_threshold():
    # stopping_inliers="threshold" counts the support within threshold_px, not tau_max: with the
    # looser count this 60 / 50 % pair stops after ~475 samples, fewer than half of what its 1 px
    # inlier share asks for, and misses the sample the best model needs (11 degrees).
    pair = synthetic_pair(np.random.default_rng([0, 0, 60, 50, 6]), 60, 0.5)
    res = estimate_relative_pose(pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"],
                                 ransac=RansacOptions(stopping_inliers="threshold"))
    assert res.success, res.failure_reason
    required = np.log(1 - 0.9999) / np.log1p(-res.inlier_ratio**5)
    assert res.iterations >= min(0.5 * required, 10000), (res.iterations, required)
    assert _pose_error(res, pair) < 2.0


def test_fundamental_with_outliers():
    pair = synthetic_pair(np.random.default_rng(5), 200, 0.5, calibrated=False)
    res = estimate_fundamental(pair["kpts0"], pair["kpts1"])
    assert res.success
    assert np.mean(pair["is_inlier"][res.inlier_mask]) > 0.9
    assert res.num_inliers > 0.5 * pair["is_inlier"].sum()


def test_prosac_with_informative_scores_needs_fewer_samples():
    pair = synthetic_pair(np.random.default_rng(7), 200, 0.6)
    scores = pair["is_inlier"] + np.random.default_rng(0).uniform(0, 0.5, 200)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    plain = estimate_relative_pose(*args)
    prosac = estimate_relative_pose(*args, match_scores=scores)
    assert prosac.success and _pose_error(prosac, pair) < 2.0
    assert prosac.iterations < plain.iterations


def test_same_seed_same_result_and_json():
    pair = synthetic_pair(np.random.default_rng(2), 80, 0.4)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    a = estimate_relative_pose(*args, seed=4)
    b = estimate_relative_pose(*args, seed=4)
    assert np.array_equal(a.E, b.E) and np.array_equal(a.inlier_mask, b.inlier_mask)
    assert a.iterations == b.iterations
    d = json.loads(a.to_json())
    assert d["success"] and d["seed"] == 4 and len(d["inlier_mask"]) == 80
    assert np.allclose(d["R"], a.R) and d["num_inliers"] == a.num_inliers


def test_small_max_iterations_lowers_the_default_min_iterations():
    pair = synthetic_pair(np.random.default_rng(2), 80, 0.4)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    # Below the default floor of 50 samples: the floor follows max_iterations.
    res = estimate_relative_pose(*args, ransac=RansacOptions(max_iterations=20),
                                 refine=RefineOptions(noise_adaptive=False))
    assert res.iterations == 20
    with pytest.raises(InputError, match="min_iterations / max_iterations.*30 / 20"):
        estimate_relative_pose(*args, ransac=RansacOptions(min_iterations=30, max_iterations=20))


def _without_timings(result) -> dict:
    d = result.to_dict()
    del d["timings"]
    return d


def test_same_seed_same_result_for_f_and_prosac():
    pair = synthetic_pair(np.random.default_rng(2), 80, 0.4)
    a, b = (estimate_fundamental(pair["kpts0"], pair["kpts1"], seed=5) for _ in range(2))
    assert a.success and _without_timings(a) == _without_timings(b)
    scores = np.random.default_rng(0).uniform(size=80)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    a, b = (estimate_relative_pose(*args, match_scores=scores, seed=5) for _ in range(2))
    assert a.success and _without_timings(a) == _without_timings(b)


def test_degenerate_inputs_fail_with_a_reason():
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 640, (4, 2))
    res = estimate_relative_pose(x, x + 1, K, K)
    assert not res.success and "fewer than 5" in res.failure_reason
    assert res.inlier_mask.shape == (4,) and res.num_inliers == 0
    res = estimate_fundamental(rng.uniform(0, 640, (6, 2)), rng.uniform(0, 640, (6, 2)))
    assert not res.success and "fewer than 7" in res.failure_reason
    same = np.tile([[100.0, 200.0]], (30, 1))
    res = estimate_relative_pose(same, rng.uniform(0, 640, (30, 2)), K, K)
    assert not res.success and "identical" in res.failure_reason
    line = np.c_[np.linspace(0, 600, 30), np.linspace(0, 400, 30)]
    res = estimate_fundamental(line, rng.uniform(0, 640, (30, 2)))
    assert not res.success and "collinear" in res.failure_reason
    # Random matches: no model explains more than its own sample at a tiny threshold.
    res = estimate_relative_pose(rng.uniform(0, 640, (12, 2)), rng.uniform(0, 640, (12, 2)), K, K,
                                 threshold_px=1e-6, ransac=RansacOptions(tau_factor=1.0))
    assert not res.success and "enough inliers" in res.failure_reason
    assert json.loads(res.to_json())["failure_reason"] == res.failure_reason


def test_hostile_input_names_the_argument():
    K = np.eye(3) * 500
    K[2, 2] = 1
    x = np.random.default_rng(0).uniform(0, 640, (20, 2))
    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="kpts0.*row 3"):
        estimate_relative_pose(bad, x, K, K)
    with pytest.raises(InputError, match="kpts1.*shape"):
        estimate_relative_pose(x, x[:, :1], K, K)
    with pytest.raises(InputError, match="same number"):
        estimate_fundamental(x, x[:10])
    Kn = K.copy()
    Kn[0, 0] = np.nan
    with pytest.raises(InputError, match="K1.*finite"):
        estimate_relative_pose(x, x, K, Kn)
    with pytest.raises(InputError, match="K0"):
        estimate_relative_pose(x, x, np.eye(2), K)
    with pytest.raises(InputError, match="method"):
        estimate_fundamental(x, x, method="nope")
    with pytest.raises(InputError, match="scorer"):
        estimate_fundamental(x, x, method="fsnet_candidate_filter")
    with pytest.raises(InputError, match="match_scores"):
        estimate_fundamental(x, x, match_scores=np.ones(3))
    scores = np.ones(20)
    scores[[4, 7]] = [np.nan, np.inf]
    with pytest.raises(InputError,
                       match=r"match_scores: 2 scores are not finite \(first: index 4\)"):
        estimate_fundamental(x, x, match_scores=scores)
    with pytest.raises(InputError, match="threshold_px"):
        estimate_fundamental(x, x, threshold_px=-1)
    with pytest.raises(InputError, match="stopping_inliers"):
        estimate_fundamental(x, x, ransac=RansacOptions(stopping_inliers="all"))
    with pytest.raises(InputError, match="trials_factor"):
        estimate_fundamental(x, x, ransac=RansacOptions(trials_factor=0.0))
    with pytest.raises(InputError, match="final_starts"):
        estimate_fundamental(x, x, refine=RefineOptions(final_starts=0))
    with pytest.raises(InputError, match="rival_models"):
        estimate_fundamental(x, x, refine=RefineOptions(rival_models=-1))
    with pytest.raises(InputError, match="final_tau_factor"):
        estimate_fundamental(x, x, refine=RefineOptions(final_tau_factor=0.5))


def test_estimator_rows_in_evaluation_beside_the_pool_rows():
    from fsnet_jax.evaluation.methods import MethodConfig, PairContext
    from fsnet_jax.hypotheses import generate_pool

    pair = synthetic_pair(np.random.default_rng(12), 200, 0.5)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = pair["R"], pair["t"]
    pool = generate_pool(pair["kpts0"], pair["kpts1"], kind="essential", num=30, seed=0,
                         K0=pair["K0"], K1=pair["K1"], T_0to1=T)
    ctx = PairContext("p", pool, MethodConfig())
    pool_row = ctx.run("magsac")
    est = ctx.run("estimator_magsac")
    assert est.index == -1 and max(est.err_R, est.err_t) < 2.0
    assert ctx.method_seconds("estimator_magsac") > 0
    # The pool row is what it was without the estimator.
    again = PairContext("p", pool, MethodConfig()).run("magsac")
    assert again.index == pool_row.index and again.err_R == pool_row.err_R
    with pytest.raises(InputError, match="weights"):
        ctx.run("estimator_fsnet_candidate_filter")


def test_estimator_rows_of_a_fundamental_pool_estimate_f(monkeypatch):
    # A fundamental pool carries intrinsics (for its pose errors), yet its estimator row is F's
    # estimator, as its pool rows are F: the intrinsics only turn the F into a pose.
    from fsnet_jax.evaluation import estimator_rows as evaluation
    from fsnet_jax.evaluation.methods import MethodConfig, PairContext
    from fsnet_jax.hypotheses import generate_pool

    pair = synthetic_pair(np.random.default_rng(12), 100, 0.2)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = pair["R"], pair["t"]
    pool = generate_pool(pair["kpts0"], pair["kpts1"], kind="fundamental", num=5, seed=0,
                         K0=pair["K0"], K1=pair["K1"], T_0to1=T)
    kinds = []

    def spy(estimator):
        def run(*args, **kwargs):
            est = estimator(*args, **kwargs)
            kinds.append(est.kind)
            return est
        return run

    monkeypatch.setattr(evaluation, "estimate_fundamental", spy(evaluation.estimate_fundamental))
    monkeypatch.setattr(evaluation, "estimate_relative_pose",
                        spy(evaluation.estimate_relative_pose))
    est = PairContext("p", pool, MethodConfig()).run("estimator_magsac")
    assert kinds == ["F"]
    assert est.E is not None and max(est.err_R, est.err_t) < 3.0


def test_bail_out_abandons_only_models_below_the_best_quality():
    from fsnet_jax.geometry.magsac import BAIL_MIN_POINTS

    pair = synthetic_pair(np.random.default_rng(4), 600, 0.5, calibrated=False)
    rng = np.random.default_rng(1)
    F = np.stack([pair["F"]] + [pair["F"] + s * rng.normal(size=(3, 3)) * np.abs(pair["F"])
                                for s in np.geomspace(1e-4, 1.0, 63)])
    scorer = BatchScorer(pair["kpts0"], pair["kpts1"], 3.0, 1.0)
    full, support = scorer.score(F)
    bailed, support_b = scorer.score(F, bail_quality=full[0])
    kept = np.isfinite(bailed)
    assert kept[0] and 10 < (~kept).sum() < 63  # the true model stays; the far ones bail
    np.testing.assert_array_equal(bailed[kept], full[kept])
    np.testing.assert_array_equal(support_b[kept], support[kept])
    assert np.all(full[~kept] < full[0])
    # Too few correspondences: no bail-out at all.
    small = BatchScorer(pair["kpts0"][: BAIL_MIN_POINTS - 1], pair["kpts1"][: BAIL_MIN_POINTS - 1],
                        3.0)
    assert np.all(np.isfinite(small.score(F, bail_quality=1e9)[0]))
    # The estimator gives the same pose with and without it.
    p = synthetic_pair(np.random.default_rng([0, 0, 500, 50, 0]), 500, 0.5)
    a = estimate_relative_pose(p["kpts0"], p["kpts1"], p["K0"], p["K1"],
                               ransac=RansacOptions(bail_out=True))
    b = estimate_relative_pose(p["kpts0"], p["kpts1"], p["K0"], p["K1"],
                               ransac=RansacOptions(bail_out=False))
    assert _pose_error(a, p) < 1.0 and abs(_pose_error(a, p) - _pose_error(b, p)) < 0.1


def test_final_refinement_from_earlier_bests_keeps_the_better_optimum():
    # The last best of this pair polishes into a worse local optimum (2.4 degrees) than one 64
    # samples earlier (0.2): the final LM from the last three bests keeps the better one.
    pair = synthetic_pair(np.random.default_rng([0, 1, 2000, 20, 3]), 2000, 0.2,
                          calibrated=False)
    one = estimate_fundamental(pair["kpts0"], pair["kpts1"],
                               refine=RefineOptions(final_starts=1, rival_models=0))
    three = estimate_fundamental(pair["kpts0"], pair["kpts1"], refine=RefineOptions(rival_models=0))
    assert three.model_score >= one.model_score
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = pair["R"], pair["t"]
    inl = pair["is_inlier"]
    errors = [max(e[0] for e in pose_errors_of_fundamentals(
        r.F, pair["K0"], pair["K1"], pair["kpts0"][inl], pair["kpts1"][inl], T))
        for r in (one, three)]
    assert errors[1] < 1.0 < errors[0]


def test_rival_models_recover_the_basin_the_best_sample_missed():
    # Benchmark pairs (estimator_peers, seed 0) where the loop's best model is in a wrong basin
    # while a model it sampled, polished, scores higher by MAGSAC++ and lies near the true pose:
    # E 60 / 75 % (15 inliers) 20.1 -> 1.2 degrees, F 200 / 50 % 7.6 -> 3.1 degrees.
    pair = synthetic_pair(np.random.default_rng([0, 0, 60, 75, 6]), 60, 0.75)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    # (Without the cheirality test: with it, the wrong basin's model, which puts inliers
    # behind a camera, never wins, and the loop's best alone is 0.6 degrees off.) The
    # significance test off: the wrong basin's model is not significant, and the loop's best
    # alone is found after sampling would give up on insignificant support (the rivals find it
    # before, tests/estimation/test_significance.py).
    alone = estimate_relative_pose(*args, refine=RefineOptions(rival_models=0),
                                   ransac=RansacOptions(cheirality=False, max_nfa=np.inf))
    rivals = estimate_relative_pose(*args, ransac=RansacOptions(cheirality=False, max_nfa=np.inf))
    assert rivals.model_score > alone.model_score
    assert _pose_error(rivals, pair) < 3.0 < 10.0 < _pose_error(alone, pair)
    assert _pose_error(estimate_relative_pose(*args, refine=RefineOptions(rival_models=0),
                                              ransac=RansacOptions(max_nfa=np.inf)), pair) < 3.0

    pair = synthetic_pair(np.random.default_rng([0, 1, 200, 50, 2]), 200, 0.5, calibrated=False)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = pair["R"], pair["t"]
    inl = pair["is_inlier"]
    errors = []
    for rival_models in (0, 6):
        r = estimate_fundamental(pair["kpts0"], pair["kpts1"],
                                 refine=RefineOptions(rival_models=rival_models))
        errors.append(max(e[0] for e in pose_errors_of_fundamentals(
            r.F, pair["K0"], pair["K1"], pair["kpts0"][inl], pair["kpts1"][inl], T)))
    assert errors[1] < 4.0 < 6.0 < errors[0]


def test_final_model_minimises_the_wide_loss_on_its_support():
    # The chosen model's last polish: the MAGSAC++ loss with tau_max = final_tau_factor *
    # threshold_px over the correspondences within the loop's tau_max (3 px). The returned F is
    # that loss's optimum (a further LM moves it by nothing measurable) and not the loop loss's
    # (final_tau_factor = tau_factor, the behaviour before).

    pair = synthetic_pair(np.random.default_rng([1, 1, 60, 20, 0]), 60, 0.2, calibrated=False)
    x0h, x1h = homogeneous(pair["kpts0"]), homogeneous(pair["kpts1"])
    wide = estimate_fundamental(pair["kpts0"], pair["kpts1"])
    loop = estimate_fundamental(pair["kpts0"], pair["kpts1"],
                                refine=RefineOptions(final_tau_factor=3.0))
    support = np.abs(sampson_signed(wide.F, x0h, x1h, unit_norm=False)) < 3.0
    again, _ = robust_lm(wide.F, x0h[support], x1h[support], "F", 4.5, iterations=90,
                         rel_tol=1e-10)

    def residuals(F):  # signed Sampson distances of the support, pixels (sign fixed by F's)
        return sampson_signed(F * np.sign(F[2, 2]), x0h[support], x1h[support], unit_norm=False)

    assert np.abs(residuals(again) - residuals(wide.F)).max() < 1e-4
    assert np.abs(residuals(loop.F) - residuals(wide.F)).max() > 1e-2


@pytest.mark.parametrize("kind", ["E", "F"])
def test_compiled_lm_residuals_match_the_numpy_chart(kind):
    # robust_lm evaluates its chart in a numba kernel; it must be the NumPy chain's model.
    from fsnet_jax.geometry.refinement import _chart_residuals, _Manifold
    from fsnet_jax.geometry.two_view import essential_from_pose

    pair = synthetic_pair(np.random.default_rng(9), 50, 0.3, calibrated=kind == "E")
    rng = np.random.default_rng(0)
    start = pair["F"] if kind == "F" else np.asarray(essential_from_pose(pair["R"], pair["t"]))
    chart = _Manifold(start + 1e-3 * rng.normal(size=(3, 3)), kind, pair["K0"], pair["K1"])
    params = chart.p0 + rng.normal(scale=0.05, size=(6, chart.dim))
    x0h, x1h = homogeneous(pair["kpts0"]), homogeneous(pair["kpts1"])
    expected = sampson_signed(chart.pixel(chart.model(params)), x0h, x1h, unit_norm=False)
    out = np.empty_like(expected)
    # C-ordered arrays, as robust_lm passes them (another layout compiles another signature).
    A1, A0 = ((np.ascontiguousarray(chart.A1), np.ascontiguousarray(chart.A0)) if kind == "E"
              else (np.eye(3), np.eye(3)))
    _chart_residuals(np.ascontiguousarray(chart.U), np.ascontiguousarray(chart.V), A1, A0,
                     kind == "E", params, x0h, x1h, out)
    np.testing.assert_allclose(out, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def _real_pair(name):
    """50 SIFT matches of a rendered 320x240 pair (`configs/synthetic_cpu.py`'s held-out scenes,
    as `benchmarks/estimator_fsnet.py` subsamples them; pixels rounded to 0.001), its
    intrinsics and true pose."""
    path = Path(__file__).with_name("estimator_real_pairs.json")
    return {k: np.asarray(v, np.float64) for k, v in json.loads(path.read_text())[name].items()}


def test_cheirality_rejects_the_model_that_puts_inliers_behind_a_camera():
    # Inliers near a plane: an essential matrix 88 degrees off fits all 43 inliers at least as
    # well as the true one (higher MAGSAC++ quality at every tau_max) but puts 4 of them behind
    # a camera; scoring only the correspondences in front of both cameras picks the true pose.
    pair = _real_pair("scene0017/0_5")
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    plain = estimate_relative_pose(*args, ransac=RansacOptions(cheirality=False),
                                   refine=RefineOptions(noise_adaptive=False))
    cheiral = estimate_relative_pose(*args, refine=RefineOptions(noise_adaptive=False))
    assert _pose_error(cheiral, pair) < 2.0 < 45.0 < _pose_error(plain, pair)


def test_cheiral_scores_drop_only_the_correspondences_behind_a_camera():

    rng = np.random.default_rng(3)
    pair = synthetic_pair(rng, 10, 0.0)
    K, R, t = pair["K0"], pair["R"], pair["t"] / np.linalg.norm(pair["t"])
    X = rng.uniform([-2.0, -2.0, 3.0], [2.0, 2.0, 8.0], (60, 3))
    X[:20] *= -1.0  # behind camera 0: the same epipolar geometry, the wrong side
    x0 = X @ K.T
    x1 = (X @ R.T + t) @ K.T
    x0, x1 = x0[:, :2] / x0[:, 2:], x1[:, :2] / x1[:, 2:]
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    F = np.linalg.inv(K).T @ E @ np.linalg.inv(K)
    q, support, front = cheiral_scores(E[None], F[None], x0, x1, normalize_points(x0, K),
                                       normalize_points(x1, K), 3.0, 1.0)
    q_front, support_front = BatchScorer(x0[20:], x1[20:], 3.0, 1.0).score(F[None])
    np.testing.assert_array_equal(front[0], np.arange(60) >= 20)
    assert support[0] == support_front[0] == 40
    assert abs(q[0] - q_front[0]) < 1e-9 * q_front[0]


def test_cheiral_scores_test_in_front_only_near_the_model_with_the_same_scores():
    pair = synthetic_pair(np.random.default_rng(8), 300, 0.6)
    x0, x1, K = pair["kpts0"], pair["kpts1"], pair["K0"]
    x0n, x1n = normalize_points(x0, K), normalize_points(x1, pair["K1"])
    rng = np.random.default_rng(0)
    E = np.stack([essential_from_pose(pair["R"], pair["t"])]
                 + [essential_from_pose(Rotation.random(random_state=i).as_matrix(),
                                        rng.normal(size=3)) for i in range(5)])
    F = np.linalg.inv(pair["K1"]).T @ E @ np.linalg.inv(K)
    full = cheiral_scores(E, F, x0, x1, x0n, x1n, 3.0, 1.0)
    for front_px in (0.0, 2.0, 10.0):
        near = cheiral_scores(E, F, x0, x1, x0n, x1n, 3.0, 1.0, front_px=front_px)
        np.testing.assert_array_equal(near[0], full[0])  # the same sums, bit for bit
        np.testing.assert_array_equal(near[1], full[1])
        radius = max(front_px, 3.0)
        for h in range(len(E)):
            r = np.abs(sampson_signed(F[h], homogeneous(x0), homogeneous(x1), unit_norm=False))
            np.testing.assert_array_equal(near[2][h], full[2][h] & (r < radius))


def test_cheirality_kernel_depths_match_count_in_front():
    # The numba kernel's per-correspondence depths (`scoring._front`) against the geometry
    # package's `count_in_front`, point by point, over random poses and both signs of t
    # (random correspondences: about as many behind a camera as in front).
    from fsnet_jax.geometry.magsac import _front
    from fsnet_jax.geometry.two_view import count_in_front

    rng = np.random.default_rng(7)
    seen = set()
    for _ in range(6):
        R = Rotation.from_rotvec(rng.normal(size=3) * rng.uniform(0.0, 1.0)).as_matrix()
        t = rng.normal(size=3)
        x0n, x1n = rng.uniform(-1.0, 1.0, (2, 30, 2))
        for sign in (1.0, -1.0):
            expected = [int(count_in_front(R, sign * t, x0n[m:m + 1], x1n[m:m + 1]))
                        for m in range(30)]
            got = []
            for m in range(30):
                p = R @ np.r_[x0n[m], 1.0]
                z0, z1 = _front(p[0], p[1], p[2], x1n[m, 0], x1n[m, 1], *t)
                # (R, -t) gives the same point the depths (-z0, -z1).
                got.append(int(sign * z0 > 0 and sign * z1 > 0))
            assert got == expected
            seen |= set(got)
    assert seen == {0, 1}


def test_cheiral_scores_give_non_finite_models_no_support():

    pair = synthetic_pair(np.random.default_rng(4), 30, 0.0, noise_px=0.0)
    x0, x1, K = pair["kpts0"], pair["kpts1"], pair["K0"]
    t = pair["t"] / np.linalg.norm(pair["t"])
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ pair["R"]
    F = np.linalg.inv(pair["K1"]).T @ E @ np.linalg.inv(K)
    bad = E.copy()
    bad[1, 2] = np.nan
    q, support, front = cheiral_scores(np.stack([bad, E]), np.stack([F, F]), x0, x1,
                                       normalize_points(x0, K), normalize_points(x1, pair["K1"]),
                                       3.0, 1.0)
    assert q[0] == -np.inf and support[0] == 0 and not front[0].any()
    assert np.isfinite(q[1]) and support[1] == 30 and front[1].all()


def test_noise_adaptation_options_and_the_runs_it_needs():
    pair = synthetic_pair(np.random.default_rng(5), 150, 0.2)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(InputError, match="min_loss_scale"):
            estimate_relative_pose(*args, refine=RefineOptions(min_loss_scale=bad))
    # Above 100 correspondences the correspondence filter never lets FSNet choose (no scorer
    # call; any object will do): one MAGSAC++ estimate, as method="magsac" makes it.
    plain = estimate_relative_pose(*args)
    images = np.zeros((8, 8, 3), np.uint8)
    filtered = estimate_relative_pose(*args, method="fsnet_corresp_filter", scorer=object(),
                                      image0=images, image1=images)
    assert filtered.method == "fsnet_corresp_filter" and not filtered.fsnet_used
    assert filtered.iterations == plain.iterations
    np.testing.assert_array_equal(filtered.E, plain.E)


def test_noise_adaptation_shrinks_the_loss_to_precise_matches():
    # These SIFT matches' inliers are precise to about 0.1 px: with the loss scaled for 1 px
    # noise (tau_max 3 px) the best model is 36 degrees off; the second estimate at the measured
    # noise scale (tau_max 1 px) recovers the pose. The reported inliers are still those within
    # the user's threshold_px.
    from fsnet_jax.estimation.noise import noise_scale_px

    pair = _real_pair("scene0017/0_1")
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    fixed = estimate_relative_pose(*args, refine=RefineOptions(noise_adaptive=False))
    adaptive = estimate_relative_pose(*args)
    assert _pose_error(adaptive, pair) < 5.0 < 20.0 < _pose_error(fixed, pair)
    assert adaptive.threshold_px == 1.0
    r = np.abs(sampson_signed(adaptive.F, pair["kpts0"], pair["kpts1"], unit_norm=False))
    np.testing.assert_array_equal(adaptive.inlier_mask, r < 1.0)
    sigma, n = noise_scale_px(pair["kpts0"], pair["kpts1"], fixed.F, 3.0, dof=5)
    assert sigma < 0.3 and n >= 35
    # With 1 px noise the estimate is about 1 px and nothing adapts: the same result.
    pair = synthetic_pair(np.random.default_rng(5), 200, 0.3)
    args = (pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"])
    fixed = estimate_relative_pose(*args, refine=RefineOptions(noise_adaptive=False))
    sigma, _ = noise_scale_px(pair["kpts0"], pair["kpts1"], fixed.F, 3.0, dof=5)
    assert 0.8 < sigma < 1.25
    np.testing.assert_array_equal(estimate_relative_pose(*args).E, fixed.E)

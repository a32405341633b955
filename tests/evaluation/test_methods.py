"""Evaluation methods (`evaluation.methods`) on synthetic pools (no images, no network): FSNet is
stood in for by a predictor of the pools' own ground-truth errors, which makes it an oracle
whose choices the tests can state exactly."""

import numpy as np
import pytest
from evaluation_testing import (
    NUM,
    GroundTruthFSNet,
    pool_error,
)
from geometry_synthetic import make_scene

from fsnet_jax.errors import InputError
from fsnet_jax.evaluation.methods import (
    MethodConfig,
    PairContext,
    check_methods,
    top_k,
)
from fsnet_jax.hypotheses import generate_pool
from fsnet_jax.metrics import mean_average_accuracy, split_masks
from fsnet_jax.ranking import best_index


def test_oracle_reaches_the_pools_best_mAA_and_a_random_scorer_is_worse(pools):
    config = MethodConfig(refine=False)
    rng = np.random.default_rng(0)
    best, oracle, random = [], [], []
    for i, pool in enumerate(pools):
        ctx = PairContext(f"p{i}", pool, config)
        best.append(pool_error(pool).min())
        sel = ctx.select_scores(-pool_error(pool))
        oracle.append(max(sel.err_R, sel.err_t))
        sel = ctx.select_scores(rng.uniform(size=ctx.num_hypotheses))
        random.append(max(sel.err_R, sel.err_t))
    np.testing.assert_allclose(oracle, best, atol=1e-9)
    assert mean_average_accuracy(oracle) == mean_average_accuracy(best) > 0.5
    assert mean_average_accuracy(random) < mean_average_accuracy(best) - 0.2


def test_fsnet_methods_and_filters_pick_what_their_definitions_say(pools):
    pool = pools[0]
    fsnet = GroundTruthFSNet()
    ctx = PairContext("p", pool, MethodConfig(refine=False, candidate_k=3), fsnet)
    magsac = ctx.magsac_scores()
    truth = pool_error(pool)
    assert ctx.run("fsnet").index == int(np.argmin(truth))
    assert ctx.run("magsac").index == best_index(magsac)
    top3 = top_k(magsac, 3)
    assert ctx.run("fsnet_candidate_filter").index == int(top3[np.argmin(truth[top3])])
    # k = 1 is MAGSAC++; k = pool size is FSNet alone.
    assert best_index(ctx.candidate_scores(1)) == best_index(magsac)
    assert best_index(ctx.candidate_scores(ctx.num_hypotheses)) == int(np.argmin(truth))
    # At most `threshold` correspondences -> FSNet, otherwise MAGSAC++ (inclusive, as the splits).
    m = ctx.num_correspondences
    for threshold, expected in ((m, "fsnet"), (m - 1, "magsac")):
        c = PairContext("p", pool, MethodConfig(refine=False, corresp_threshold=threshold), fsnet)
        assert c.run("fsnet_corresp_filter").index == c.run(expected).index
    # Every hypothesis was predicted once for the first context, however many methods asked.
    before = fsnet.scored
    ctx.run("fsnet")
    ctx.candidate_scores(10)
    assert fsnet.scored == before
    # The same picked hypothesis reuses the cached refinement, with each caller's own scores.
    assert ctx.run("fsnet").F is ctx.select_scores(-truth).F


def test_a_pair_of_the_0_100_split_gets_fsnet_in_the_correspondence_filter(pools):
    # Exactly 100 correspondences is in the paper's "0-100" split, so the filter must use FSNet.
    s = make_scene(3, n=100, noise_px=0.1, outlier_ratio=0.2)
    pool = generate_pool(s.kpts0, s.kpts1, num=NUM, seed=3, K0=s.K0, K1=s.K1, T_0to1=s.T)
    assert len(pool["keypoints0"]) == 100
    assert split_masks([100])["0-100"][0]
    ctx = PairContext("p", pool, MethodConfig(refine=False), GroundTruthFSNet())
    np.testing.assert_array_equal(ctx.method_scores("fsnet_corresp_filter"),
                                  ctx.method_scores("fsnet"))


def test_methods_picking_the_same_hypothesis_report_their_own_scores(pools):
    ctx = PairContext("p", pools[0], MethodConfig(refine=True), GroundTruthFSNet())
    truth = pool_error(pools[0])
    first = ctx.select_scores(-truth)
    second = ctx.select_scores(-2.0 * truth)  # the same argmax, other scores
    assert first.index == second.index and ctx.refinements == 1
    np.testing.assert_allclose(first.scores, -truth, rtol=1e-6)
    np.testing.assert_allclose(second.scores, -2.0 * truth, rtol=1e-6)


def test_refinement_is_shared_and_refined_errors_come_from_select(pools):
    pool = pools[1]
    ctx = PairContext("p", pool, MethodConfig(refine=True))
    sel = ctx.run("magsac")
    assert sel.index == best_index(ctx.magsac_scores())
    assert sel.err_R is not None and sel.inliers.sum() >= 7
    assert ctx.refinements == 1 and ctx.timings["refinement"] > 0


def test_check_methods_names_the_flag():
    assert check_methods(["magsac", "ransac", "magsac"]) == ("magsac", "ransac")
    with pytest.raises(InputError, match="--methods"):
        check_methods(["magsac", "loftr"])

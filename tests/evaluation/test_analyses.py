"""The paper's analyses (`evaluation.analyses`) on synthetic pools (no images, no network): FSNet is
stood in for by a predictor of the pools' own ground-truth errors, which makes it an oracle
whose choices the tests can state exactly."""

import numpy as np
import pytest
from evaluation_testing import (
    NUM,
    GroundTruthFSNet,
    pool_error,
    pool_records,
)
from geometry_synthetic import make_scene

from fsnet_jax.evaluation import analyses, tables
from fsnet_jax.evaluation.methods import (
    MethodConfig,
    PairContext,
    top_k,
)
from fsnet_jax.evaluation.sources import PoolRef


def test_degeneracy_is_a_homography_explaining_the_inliers():
    for planar, expected in ((True, True), (False, False)):
        s = make_scene(3, n=80, noise_px=0.3, planar=planar)
        assert analyses.is_degenerate(s.kpts0, s.kpts1, np.ones(80, bool)) is expected
    assert analyses.is_degenerate(s.kpts0, s.kpts1, np.arange(80) < 4)


def test_failure_analysis_categories(pools):
    hook = analyses.failure_hook(analyses.AnalysisConfig())
    pool = pools[0]
    ctx = PairContext("p", pool, MethodConfig(refine=False), GroundTruthFSNet())
    sel = {"fsnet": ctx.run("fsnet")}
    assert hook(ctx, sel, None) == {"fsnet": "selected_good"}
    worst = ctx.select_scores(pool_error(pool))
    out = hook(ctx, {"magsac": worst}, None)
    assert out["magsac"] in ("scoring_failure", "degeneracy")
    # A ground truth that no hypothesis comes near (40 deg off): nothing good to select.
    T = pool["T_0to1"].copy()
    c, s = np.cos(np.radians(40)), np.sin(np.radians(40))
    T[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ T[:3, :3]
    hopeless = dict(pool, T_0to1=T, err_R=np.full(NUM, 30.0), err_t=np.full(NUM, 30.0))
    ctx = PairContext("p", hopeless, MethodConfig(refine=False))
    assert hook(ctx, {"magsac": ctx.run("magsac")}, None) == {"magsac": "pre_scoring_failure"}
    records = [{"analyses": {"failure": {"m": c}}} for c in
               ("selected_good", "selected_good", "degeneracy", "scoring_failure")]
    s = analyses.summarise_failure(records, ["m"])
    assert s["m"]["selected_good"]["percent"] == 50.0 and s["m"]["pairs"] == 4


def test_oracle_hook_without_depth_uses_pose_error_and_magsac(pools):
    hook = analyses.oracle_hook(analyses.AnalysisConfig())
    pool = pools[0]
    ctx = PairContext("p", pool, MethodConfig(refine=False))
    out = hook(ctx, {}, PoolRef("p", None))
    assert set(out) == {"gt_pose", "magsac"}
    assert max(out["gt_pose"]["err_R"], out["gt_pose"]["err_t"]) == pytest.approx(
        pool_error(pool).min())


def test_top5_modes_and_who_picks_better(pools):
    R = np.stack([np.eye(3)] * 3)
    t = np.array([[1.0, 0, 0]] * 3)
    np.testing.assert_allclose(analyses.pairwise_pose_distances(R, t), 0.0, atol=1e-6)
    hook = analyses.top5_hook(analyses.AnalysisConfig())
    for pool in pools[:3]:
        ctx = PairContext("p", pool, MethodConfig(refine=False), GroundTruthFSNet())
        out = hook(ctx, {}, None)
        top = top_k(ctx.magsac_scores(), 5)
        assert out["magsac_index"] == top[0]
        assert out["fsnet_index"] == top[np.argmin(pool_error(pool)[top])]
        assert out["fsnet_error"] <= out["magsac_error"]
        assert (out["mode"] == "multimodal") == (out["spread_deg"] > 10.0)
        if out["mode"] == "unimodal":
            assert out["category"] in ("fsnet_better", "same")
        else:
            assert out["category"] != "magsac_only_good"
    rows = [{"analyses": {"top5": {"mode": m, "category": c}}} for m, c in
            (("unimodal", "fsnet_better"), ("multimodal", "both_bad"),
             ("multimodal", "fsnet_only_good"), ("unimodal", "same"))]
    s = analyses.summarise_top5(rows)
    assert s["unimodal"]["percent"] == 50.0 and s["unimodal"]["fsnet_better"] == 50.0
    assert s["multimodal"]["both_bad"] == 50.0


def test_candidate_sweep_goes_from_magsac_to_fsnet(pools, tmp_path):
    config = analyses.AnalysisConfig()
    assert analyses.sweep_sizes(40) == [1, 2, 3, 5, 10, 20, 40]
    assert analyses.sweep_sizes(8, [1, 4, 100]) == [1, 4, 8]
    hooks = {"candidate_sweep": analyses.candidate_sweep_hook(config)}
    # An FSNet that is right but offset: its choice is still the pool's best hypothesis.
    records = pool_records(pools, ["magsac", "fsnet"], hooks, GroundTruthFSNet(offset=3.0))
    s = analyses.summarise_candidate_sweep(records, config)
    summary = tables.summarise(records, ["magsac", "fsnet"])
    assert s["k"][0] == 1 and s["k"][-1] == NUM
    assert s["mAA_max"][0] == pytest.approx(summary["magsac"]["all"]["mAA_max"])
    assert s["mAA_max"][-1] == pytest.approx(summary["fsnet"]["all"]["mAA_max"])
    # With an oracle FSNet, scoring more candidates never hurts.
    assert np.all(np.diff(s["mAA_max"]) >= -1e-12)
    out = analyses.run_summaries(["candidate_sweep", "correspondences"], records,
                                 ["magsac", "fsnet"], summary, config, "fundamental",
                                 tmp_path / "r")
    assert (tmp_path / "r_candidate_sweep.png").stat().st_size > 1000
    assert (tmp_path / "r_correspondences.png").is_file()
    assert sum(out["correspondences"]["pairs"]) == len(pools)

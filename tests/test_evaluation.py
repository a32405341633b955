"""Evaluation methods, runner, tables and analyses on synthetic pools (no images, no network):
FSNet is stood in for by a predictor of the pools' own ground-truth errors, which makes it an
oracle whose choices the tests can state exactly."""

import numpy as np
import pytest
from geometry_synthetic import make_scene

from fsnet_jax.atomic_io import write_image
from fsnet_jax.errors import InputError
from fsnet_jax.evaluation import analyses, tables
from fsnet_jax.evaluation.methods import (
    FSNetPoolPredictor,
    MethodConfig,
    PairContext,
    check_methods,
    top_k,
)
from fsnet_jax.evaluation.runner import evaluate_pairs
from fsnet_jax.evaluation.sources import PoolRef, from_pools_dir
from fsnet_jax.hypotheses import generate_pool, pool_index_entry, save_pool, write_pool_index
from fsnet_jax.metrics import mean_average_accuracy, split_masks
from fsnet_jax.ranking import best_index

NUM = 40


class GroundTruthFSNet(FSNetPoolPredictor):
    """Predicts each hypothesis' true (e_t, e_R) plus `offset`; counts what it is asked."""

    def __init__(self, offset: float = 0.0, read_images: bool = False):
        super().__init__(scorer=None)
        self.offset = offset
        self.read_images = read_images
        self.scored = 0
        self.calls = 0

    def encode(self, pool):
        if self.read_images:
            from fsnet_jax.preprocessing import read_image

            for path in self.image_paths(pool):
                read_image(path)
        return None, None

    def predict(self, pool, indices=None):
        idx = np.arange(len(pool["fundamentals"])) if indices is None else np.asarray(indices)
        self.calls += 1
        self.scored += len(idx)
        return np.stack([pool["err_t"][idx], pool["err_R"][idx]], axis=1) + self.offset


def synthetic_pool(seed, n=60, outliers=0.2, planar=False, num=NUM):
    s = make_scene(seed, n=n, noise_px=0.1, outlier_ratio=outliers, planar=planar)
    return generate_pool(s.kpts0, s.kpts1, num=num, seed=seed, K0=s.K0, K1=s.K1, T_0to1=s.T)


@pytest.fixture(scope="module")
def pools():
    return [synthetic_pool(seed) for seed in range(8)]


def pool_error(pool):
    return np.maximum(pool["err_R"], pool["err_t"])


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


def _save(folder, name, pool, image0=None, image1=None):
    if image0 is not None:
        pool = dict(pool, image0=str(image0), image1=str(image1))
    save_pool(folder / f"{name}.npz", pool)
    return pool_index_entry(pool, f"{name}.npz")


def test_runner_reports_and_skips_missing_images_and_corrupt_pools(pools, tmp_path):
    folder = tmp_path / "fundamental"
    img = tmp_path / "img.png"
    write_image(img, np.full((32, 32, 3), 128, np.uint8))
    bad_img = tmp_path / "bad.png"
    bad_img.write_bytes(b"not a png")
    entries = [
        _save(folder, "good", pools[0], img, img),
        _save(folder, "no_image", pools[1], tmp_path / "missing.png", img),
        _save(folder, "bad_image", pools[2], img, bad_img),
        _save(folder, "corrupt", pools[3], img, img),
    ]
    (folder / "corrupt.npz").write_bytes(b"PK\x03\x04 truncated")
    write_pool_index(folder, entries)
    source = from_pools_dir(tmp_path, "fundamental")
    assert [p.name for p in source.pairs] == ["good", "no_image", "bad_image", "corrupt"]
    methods = ("ransac", "magsac", "fsnet")
    records, skipped = evaluate_pairs(source.pairs, methods, MethodConfig(refine=False),
                                      GroundTruthFSNet(read_images=True), progress=False)
    assert [r["name"] for r in records] == ["good"]
    assert skipped["no_image"]["reason"] == "missing image"
    assert "missing.png" in skipped["no_image"]["detail"]
    assert skipped["bad_image"]["reason"] == "unreadable image"
    assert skipped["corrupt"]["reason"] == "unreadable pool"
    assert set(records[0]["methods"]) == set(methods)
    with pytest.raises(InputError, match="pools.json"):
        from_pools_dir(tmp_path / "nowhere", "fundamental")


def test_pool_folder_kind_comes_from_its_index(pools, tmp_path):
    folder = tmp_path / "fundamental"
    write_pool_index(folder, [_save(folder, f"p{i}", pools[i]) for i in range(2)])
    assert from_pools_dir(folder, None).description["kind"] == "fundamental"
    assert from_pools_dir(tmp_path, None).description["kind"] == "fundamental"
    with pytest.raises(InputError, match="not --kind essential"):
        from_pools_dir(folder, "essential")


def test_empty_pools_count_as_failures(tmp_path):
    s = make_scene(0, n=5)
    pool = generate_pool(s.kpts0, s.kpts1, num=NUM, K0=s.K0, K1=s.K1, T_0to1=s.T)
    assert pool["empty_reason"] == "too_few_correspondences"
    save_pool(tmp_path / "e.npz", pool)
    records, skipped = evaluate_pairs([PoolRef("e", tmp_path / "e.npz")], ("magsac",),
                                      MethodConfig(), progress=False)
    assert not skipped and records[0]["methods"]["magsac"]["err_R"] == 180.0
    assert tables.summarise(records, ["magsac"])["magsac"]["all"]["mAA_max"] == 0.0
    # The analyses count the pair as failed too, so they cover the same pairs as the table.
    ctx = PairContext("e", pool, MethodConfig(), GroundTruthFSNet())
    config = analyses.AnalysisConfig()
    oracle = analyses.oracle_hook(config)(ctx, {}, PoolRef("e", None))
    assert set(oracle) == set(analyses.ORACLE_CRITERIA)
    assert all(v["err_R"] == 180.0 for v in oracle.values())
    sweep = analyses.candidate_sweep_hook(config)(ctx, {}, None)
    assert sweep["err_R"] == [180.0] and sweep["err_t"] == [180.0]


NO_REFINE = MethodConfig(refine=False)


def _records(pools, methods, hooks=None, fsnet=None, config=NO_REFINE):
    """Per-pair records as the runner makes them, from in-memory pools."""
    out = []
    for i, pool in enumerate(pools):
        ctx = PairContext(f"p{i}", pool, config, fsnet)
        selections = {m: ctx.run(m) for m in methods}
        out.append({
            "name": ctx.name, "num_correspondences": ctx.num_correspondences,
            "num_hypotheses": ctx.num_hypotheses,
            "methods": {m: {"err_R": s.err_R, "err_t": s.err_t, "index": s.index}
                        for m, s in selections.items()},
            "analyses": {k: h(ctx, selections, PoolRef(ctx.name, None))
                         for k, h in (hooks or {}).items()},
        })
    return out


def test_tables_hold_every_method_and_split_in_every_format(pools):
    methods = ["ransac", "magsac", "fsnet", "fsnet_corresp_filter", "fsnet_candidate_filter"]
    records = _records(pools[:4], methods, fsnet=GroundTruthFSNet())
    records[0]["num_correspondences"] = 150  # one pair in the 100-inf split
    summary = tables.summarise(records, methods)
    for m in methods:
        assert set(summary[m]) == {"0-100", "100-inf", "all"}
        assert summary[m]["100-inf"]["pairs"] == 1 and summary[m]["all"]["pairs"] == 4
        assert set(summary[m]["all"]) == {"mAA_R", "mAA_t", "mAA_max", "AUC@5", "AUC@10",
                                          "AUC@20", "median_R", "median_t", "pairs"}
    assert summary["fsnet"]["all"]["mAA_max"] >= summary["ransac"]["all"]["mAA_max"]
    text = tables.format_terminal(summary, methods, "fundamental")
    md = tables.format_markdown(summary, methods, "fundamental")
    tex = tables.format_latex(summary, methods, "essential")
    for name in ("RANSAC", "MAGSAC++", "w/ Corresp. filter", "w/ Candidate filter"):
        assert name in text and name in md
    assert "FSNet (F)" in md and "FSNet (E)" in tex and "MAGSAC{+}{+}" in tex
    assert md.count("\n") == 2 + len(methods)
    for token in ("\\toprule", "\\midrule", "\\bottomrule", "100-Inf", "(1 pairs)"):
        assert token in tex
    assert tex.count("\\\\") == 3 + 1 + len(methods)  # 3 header rows, the kind, methods
    assert "AUC@5/10/20" in text and "AUC@5 / 10 / 20" in md and "@5 / 10 / 20" in tex


def test_an_empty_split_shows_a_dash_and_null_not_zero(pools):
    methods = ["ransac", "magsac"]
    records = _records(pools[:2], methods)
    # Every pair in the 100-inf split leaves 0-100 empty.
    for r in records:
        r["num_correspondences"] = 150
    summary = tables.summarise(records, methods)
    low = summary["ransac"]["0-100"]
    assert low["pairs"] == 0
    assert all(low[k] is None for k in tables.MAA_KEYS + tables.AUC_KEYS + tables.MEDIAN_KEYS)
    assert summary["ransac"]["all"]["mAA_max"] is not None
    md = tables.format_markdown(summary, methods, "fundamental")
    row = next(line for line in md.splitlines() if line.startswith("| RANSAC"))
    assert row.split(" | ")[1] == "- / - / -" and "0.00 / 0.00 / 0.00" not in row
    text = tables.format_terminal(summary, methods, "fundamental")
    assert "- / - / -" in text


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
    records = _records(pools, ["magsac", "fsnet"], hooks, GroundTruthFSNet(offset=3.0))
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

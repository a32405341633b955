"""The held-out selection report: its keys, the paired bootstrap on made-up errors, the expected
random pick and the ladder, and the correspondence filter's threshold chosen on validation only."""

import json

import numpy as np
import pytest

from fsnet_jax.training.report import (
    EVALUATED_METHODS,
    POOL_ERRORS_HOOK,
    REPORT_METHODS,
    REPORT_SPLITS,
    _pool_errors_hook,
    build_report,
    choose_corresp_threshold,
    expected_pick_metrics,
    format_report,
    reported_pools,
)


def held_out(ncorr, errors, pools=None):
    """A `held_out_errors`-shaped dict with err_R = err_t = the given max errors."""
    p = len(ncorr)
    pools = pools if pools is not None else [np.array([1.0, 50.0])] * p
    return {"pairs": [f"p{i}" for i in range(p)], "num_correspondences": np.asarray(ncorr),
            "errors": {m: {"err_R": np.asarray(e, float), "err_t": np.asarray(e, float)}
                       for m, e in errors.items()},
            "analyses": [{POOL_ERRORS_HOOK: {"max_err": np.asarray(x, float), "rank_corr": 0.5}}
                         for x in pools],
            "skipped": {}}


def test_report_keys_and_paired_bootstrap():
    rng = np.random.default_rng(0)
    ncorr = np.array([5] * 40 + [60] * 40 + [500] * 40)
    # FSNet is right (0.5 deg) on every few-correspondence pair where MAGSAC++ is wrong (30 deg);
    # elsewhere both are right.
    fs = np.full(120, 0.5)
    mg = np.where(ncorr <= 25, 30.0, 0.5)
    errors = {m: rng.uniform(0, 90, 120) for m in EVALUATED_METHODS}
    errors["fsnet"], errors["magsac"] = fs, mg
    report = build_report(held_out(ncorr, errors), None, line_coverage=0.97)
    json.dumps(report)  # serialisable as it is
    assert set(report["splits"]) == set(REPORT_SPLITS)
    for split in REPORT_SPLITS:
        assert set(report["splits"][split]) == set(REPORT_METHODS)
        for m in REPORT_METHODS:
            assert set(report["splits"][split][m]) == {"mAA_max", "auc10", "pairs"}
        assert set(report["paired"][split]["fsnet_minus_magsac"]) >= {"mean", "low", "high"}
    assert report["line_coverage"] == 0.97
    assert report["rank_correlation"]["all"] == pytest.approx(0.5)
    assert report["splits"]["0-25"]["fsnet"]["pairs"] == 40
    assert report["splits"]["all"]["magsac"]["pairs"] == 120
    low = report["paired"]["0-25"]["fsnet_minus_magsac"]
    # Per pair FSNet is accurate at every threshold from 1 to 10 and MAGSAC++ at none.
    assert low["mean"] == pytest.approx(1.0) and low["low"] == pytest.approx(1.0)
    same = report["paired"]["100-inf"]["fsnet_minus_magsac"]
    assert same["mean"] == same["low"] == same["high"] == 0.0
    assert "fsnet_corresp_filter" in format_report(report)


def test_threshold_is_chosen_on_validation_only():
    # Validation: FSNet wins up to 25 correspondences and loses above, so T = 25.
    v_ncorr = np.array([10, 20, 50, 80])
    val = held_out(v_ncorr, {"fsnet": [0.5, 0.5, 40.0, 40.0], "magsac": [40.0, 40.0, 0.5, 0.5]})
    # The test pairs would choose T = 100 (FSNet wins everywhere), and must not be asked.
    t_ncorr = np.array([10, 50, 80, 300])
    test_errors = {m: np.full(4, 5.0) for m in EVALUATED_METHODS}
    test_errors["fsnet"] = np.array([0.5, 0.5, 0.5, 40.0])
    test_errors["magsac"] = np.array([40.0, 40.0, 40.0, 0.5])
    t_best, _ = choose_corresp_threshold(t_ncorr, test_errors["fsnet"], test_errors["magsac"])
    assert t_best == 100
    report = build_report(held_out(t_ncorr, test_errors), val)
    assert report["corresp_threshold"]["value"] == 25
    # On the test pairs the filter uses FSNet for the first pair only.
    filt = report["splits"]["all"]["fsnet_corresp_filter"]["mAA_max"]
    assert filt == pytest.approx(1.0 / 4 + 0.5 / 4 * 0 + 1.0 / 4)


def test_expected_random_pick_and_ladder():
    pools = [np.array([0.5, 0.5, 50.0, 50.0]), np.array([15.0, 50.0])]
    rand = expected_pick_metrics(pools)
    # Pair 1: half its hypotheses are accurate at every threshold; pair 2 never.
    assert rand["mAA_max"] == pytest.approx(0.25)
    lt10 = expected_pick_metrics(pools, 10.0)
    assert lt10["mAA_max"] == pytest.approx(0.5)  # pair 1 always right, pair 2 keeps its pool
    lt20 = expected_pick_metrics(pools, 20.0)
    assert lt20["mAA_max"] == pytest.approx(0.5)  # 15 degrees is still wrong at every threshold
    # LoFTR's AUC@10 of the picks (0.5, 15): recall rises linearly to 1/2 at 0.5 degrees,
    # then stays: (0.5 * 0.5 / 2 + 9.5 * 0.5) / 10.
    assert lt10["auc10"] == pytest.approx(0.4875, abs=1e-9)
    assert 0.2 < rand["auc10"] < 0.28


class _Ctx:
    """The parts of an analysis context the pool-errors hook reads."""

    def __init__(self, pool, scores):
        self.pool, self._scores = pool, np.asarray(scores, float)
        self.fsnet, self.num_hypotheses = object(), len(self._scores)

    def fsnet_scores(self):
        return self._scores


def test_pool_hook_picks_the_smallest_re1_and_ranks_against_it():
    pool = {"err_R": np.array([30.0, 2.0, 8.0]), "err_t": np.array([40.0, 3.0, 1.0]),
            "re1": np.array([25.0, 0.8, np.nan])}
    # Scores (higher better) in the order of RE1: the cost correlates perfectly with RE1.
    out = _pool_errors_hook(_Ctx(pool, [-5.0, 1.0, -9.0]), None, None)
    assert out["re1_pick"] == 3.0  # the 0.8 px hypothesis; unknown RE1 ranks last
    assert out["rank_corr_re1"] == pytest.approx(1.0)
    np.testing.assert_array_equal(out["max_err"], [40.0, 3.0, 8.0])
    no_re1 = _pool_errors_hook(_Ctx({k: pool[k] for k in ("err_R", "err_t")}, [1, 2, 3]),
                               None, None)
    assert "re1_pick" not in no_re1 and "rank_corr_re1" not in no_re1


def test_report_re1_oracle_per_split():
    ncorr = np.array([5, 5, 60, 60])
    errors = {m: np.full(4, 45.0) for m in EVALUATED_METHODS}
    data = held_out(ncorr, errors)
    for a, pick in zip(data["analyses"], [0.5, 45.0, 3.0, 3.0], strict=True):
        a[POOL_ERRORS_HOOK].update(re1_pick=pick, rank_corr_re1=0.25)
    report = build_report(data, None)
    assert report["re1_oracle"]["0-25"]["mAA_max"] == pytest.approx(0.5)
    assert report["re1_oracle"]["26-100"]["mAA_max"] == pytest.approx(0.7)
    assert report["re1_oracle"]["100-inf"] is None  # no pair in the split
    assert report["rank_correlation_re1"]["all"] == pytest.approx(0.25)
    json.dumps(report)
    assert "FSNet cost vs RE1" in format_report(report)
    # Without RE1 in the pools: no oracle row, and the report still formats.
    plain = build_report(held_out(ncorr, errors), None)
    assert plain["re1_oracle"]["all"] is None
    assert "smallest RE1" not in format_report(plain)


def test_reported_pools_are_the_test_split_else_the_validation_split():
    both = {"val_pools": ["v"], "test_pools": ["t1", "t2"]}
    assert reported_pools(both) == (["t1", "t2"], "test_pools")
    assert reported_pools({"val_pools": ["v"], "test_pools": []}) == (["v"], "val_pools")
    assert reported_pools({"val_pools": ("v",)}) == (["v"], "val_pools")
    assert reported_pools({}) == ([], "val_pools")

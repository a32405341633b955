"""Validation's model-free references and the bootstrap of the gain over random, by hand."""

import numpy as np
import pytest

from fsnet_jax.training.validation import expected_random_maa, gain_over_random


def test_expected_random_maa_by_hand():
    # Hypotheses with max errors 0.5 (under every threshold 1..10), 5.5 (under 6..10: 5 of 10)
    # and 50 (none): a random pick scores (1 + 0.5 + 0) / 3.
    err_R = np.array([0.5, 5.5, 50.0])
    err_t = np.array([0.2, 1.0, 3.0])
    assert expected_random_maa(err_R, err_t) == pytest.approx(0.5)
    assert expected_random_maa(np.array([]), np.array([])) == 0.0


def test_gain_over_random_by_hand_and_interval():
    # Per-pair model mAA: 1.0 (error 0.5), 0.5 (error 5.5), 0.0 (NaN = failure); random 0.2 each.
    g = gain_over_random(np.array([0.5, 5.5, np.nan]), np.full(3, 0.2))
    assert g["gain"] == pytest.approx(0.5 - 0.2)
    assert g["gain_lo"] <= g["gain"] <= g["gain_hi"]
    # A model that is exactly random on every pair has no gain, and the interval says so.
    same = gain_over_random(np.full(50, 5.5), np.full(50, 0.5))
    assert same["gain"] == pytest.approx(0.0)
    assert same["gain_lo"] == pytest.approx(0.0) and same["p_gain_le_0"] == 1.0
    # 200 pairs, half picked right (mAA 1) against a random 0.25: the interval excludes 0.
    e = np.r_[np.full(100, 0.1), np.full(100, 90.0)]
    clear = gain_over_random(e, np.full(200, 0.25))
    assert clear["gain"] == pytest.approx(0.25)
    assert 0.15 < clear["gain_lo"] < 0.25 < clear["gain_hi"] < 0.35
    assert clear["p_gain_le_0"] == 0.0
    assert gain_over_random(np.array([]), np.array([]))["gain"] == 0.0


class _ConstantScorer:
    """Stands in for FSNetScorer: every hypothesis predicted (e_t, e_R) = (1, 2) degrees, or a
    programming error when `bug`."""

    image_size = 32
    resize = "bilinear"

    def __init__(self, bug=False):
        self.bug = bug

    def encode(self, image_a, image_b):
        return None

    def score_encoded(self, features, fundamentals, geometry):
        if self.bug:
            raise TypeError("a bug in scoring")
        return np.tile([1.0, 2.0], (len(fundamentals), 1))


@pytest.fixture(scope="module")
def val_entries(tmp_path_factory):
    from geometry_synthetic import make_scene

    from fsnet_jax.atomic_io import write_image
    from fsnet_jax.hypotheses import generate_pool, save_pool
    from fsnet_jax.training.input_pipeline import PoolEntry

    root = tmp_path_factory.mktemp("val")
    image = root / "img.png"
    write_image(image, np.full((32, 32, 3), 100, np.uint8))
    entries = []
    for i in range(3):
        s = make_scene(i, n=60, noise_px=0.1, outlier_ratio=0.2)
        pool = generate_pool(s.kpts0, s.kpts1, num=20, seed=i, K0=s.K0, K1=s.K1, T_0to1=s.T)
        save_pool(root / f"p{i}.npz", pool)
        image1 = root / "missing.png" if i == 2 else image
        entries.append(PoolEntry(str(root / f"p{i}.npz"), str(image), str(image1), 20, 60))
    return entries


def test_validation_skips_documented_failures_with_reasons_and_lets_bugs_raise(val_entries):
    from fsnet_jax.hypotheses import load_pool
    from fsnet_jax.metrics import mean_average_accuracy
    from fsnet_jax.training.validation import validate

    val = validate(_ConstantScorer(), val_entries, "soft_l1")
    assert val["val_pairs"] == 2 and val["val_skipped"] == 1
    assert val["val_skipped_reasons"] == {"missing image": 1}
    # The oracle and FSNet (all ties: the first hypothesis) as evaluate.py's metrics compute them.
    best = [np.maximum(p["err_R"], p["err_t"]) for p in map(load_pool, (e.pool_file for e in
                                                                         val_entries[:2]))]
    assert val["val_maa_oracle"] == pytest.approx(mean_average_accuracy([b.min() for b in best]))
    assert val["val_maa"] == pytest.approx(mean_average_accuracy([b[0] for b in best]))
    assert set(val["splits"]["fsnet"]["all"]) >= {"AUC@5", "AUC@10", "AUC@20", "mAA_max"}
    assert 0.0 <= val["val_auc@10"] <= 1.0
    # A bug in scoring is not a skipped pair: it raises instead of reporting val_pairs = 0.
    with pytest.raises(TypeError, match="a bug in scoring"):
        validate(_ConstantScorer(bug=True), val_entries, "soft_l1")


def test_held_out_errors_per_pair_and_method(val_entries):
    from fsnet_jax.training.validation import held_out_errors

    out = held_out_errors(_ConstantScorer(), val_entries, ("fsnet", "oracle", "magsac"))
    assert len(out["pairs"]) == 2 and list(out["skipped"]) == [val_entries[2].pool_file]
    for m in ("fsnet", "oracle", "magsac"):
        assert out["errors"][m]["err_R"].shape == (2,) and out["errors"][m]["err_t"].shape == (2,)
    oracle = np.maximum(out["errors"]["oracle"]["err_R"], out["errors"]["oracle"]["err_t"])
    fsnet = np.maximum(out["errors"]["fsnet"]["err_R"], out["errors"]["fsnet"]["err_t"])
    assert np.all(oracle <= fsnet + 1e-9)


def test_selection_report_refines_both_splits_when_asked(val_entries, monkeypatch):
    """`refine=True` reaches the evaluation of the validation and the test pairs (it was
    dropped before: `validation --out --refine` reported unrefined picks) and is recorded."""
    from fsnet_jax.training import validation
    from fsnet_jax.training.report import format_report, selection_report

    calls = []
    real = validation.held_out_errors

    def recording(*args, **kwargs):
        calls.append(kwargs.get("refine"))
        return real(*args, **kwargs)

    monkeypatch.setattr(validation, "held_out_errors", recording)
    pairs = val_entries[:2]
    refined = selection_report(_ConstantScorer(), pairs, pairs, "soft_l1", refine=True)
    assert calls == [True, True] and refined["refined"] is True
    assert "refined pick" in format_report(refined)
    plain = selection_report(_ConstantScorer(), pairs, pairs, "soft_l1")
    assert calls[2:] == [False, False] and plain["refined"] is False
    # Refinement moves the picks' errors off the pools' own (the oracle's pick is exact up to
    # the matches' 0.1 px noise, so its refined pose differs from the pool's hypothesis).
    errs = [real(_ConstantScorer(), pairs, ("magsac",), "soft_l1", refine=r)["errors"]["magsac"]
            for r in (False, True)]
    assert not np.array_equal(errs[0]["err_R"], errs[1]["err_R"])

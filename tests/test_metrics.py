"""mAA, accuracies, medians and splits on hand-computed values."""

import numpy as np
import pytest

from fsnet_jax.metrics import (
    accuracies,
    mean_average_accuracy,
    median_error,
    pose_auc,
    pose_metrics,
    split_masks,
)


def test_accuracies_are_strictly_below_threshold():
    # errors 0.5, 1, 3, 20: below 1 -> {0.5}, below 2 -> {0.5, 1}, below 10 -> 3 of 4.
    np.testing.assert_allclose(accuracies([0.5, 1.0, 3.0, 20.0], [1, 2, 10]), [0.25, 0.5, 0.75])


def test_maa_by_hand():
    # error 0.5 is below every tau in 1..10 -> accuracy 1 each; error 2.5 is below tau = 3..10 ->
    # 8 of 10 thresholds; error 50 never. mAA = mean over tau of (count below)/3
    #   = (10 + 8 + 0) / (10 * 3) = 0.6.
    assert mean_average_accuracy([0.5, 2.5, 50.0]) == pytest.approx(0.6)
    # mAA@5 of a single 2.5 deg pair: below tau = 3, 4, 5 -> 3/5.
    assert mean_average_accuracy([2.5], max_threshold=5) == pytest.approx(0.6)


def test_failures_count_as_180_degrees():
    assert mean_average_accuracy([0.1, np.nan]) == pytest.approx(0.5)
    assert mean_average_accuracy([0.1, np.inf]) == pytest.approx(0.5)
    assert median_error([1.0, np.nan, 3.0]) == pytest.approx(3.0)
    assert mean_average_accuracy([]) == 0.0
    assert np.isnan(median_error([]))


def test_maa_rejects_bad_threshold():
    with pytest.raises(ValueError, match="max_threshold"):
        mean_average_accuracy([1.0], max_threshold=0)


def test_splits_and_pose_metrics():
    masks = split_masks([50, 100, 101, 500])
    np.testing.assert_array_equal(masks["0-100"], [True, True, False, False])
    np.testing.assert_array_equal(masks["100-inf"], [False, False, True, True])
    assert masks["all"].all()

    eR = [0.5, 4.0, 30.0, 1.5]
    et = [2.5, 1.0, 0.2, 9.5]
    m = pose_metrics(eR, et, [50, 100, 101, 500])
    # max errors: 2.5, 4.0, 30.0, 9.5
    low = m["0-100"]  # pairs with errors (0.5, 2.5) and (4.0, 1.0)
    assert low["num_pairs"] == 2
    # e_R 0.5 below all 10 taus, 4.0 below taus 5..10 (6) -> (10 + 6) / 20
    assert low["maa_R"] == pytest.approx(16 / 20)
    # e_t 2.5 -> 8, 1.0 -> taus 2..10 (9) -> 17 / 20
    assert low["maa_t"] == pytest.approx(17 / 20)
    # max 2.5 -> 8, 4.0 -> 6 -> 14 / 20
    assert low["maa"] == pytest.approx(14 / 20)
    assert low["median_R"] == pytest.approx(2.25)
    high = m["100-inf"]  # max errors 30 (never), 9.5 (tau = 10 only)
    assert high["maa"] == pytest.approx(1 / 20)
    assert high["median_t"] == pytest.approx((0.2 + 9.5) / 2)
    assert m["all"]["num_pairs"] == 4
    assert m["all"]["median"] == pytest.approx((4.0 + 9.5) / 2)
    assert set(pose_metrics(eR, et)) == {"all"}
    with pytest.raises(ValueError, match="num_correspondences"):
        pose_metrics(eR, et, [1, 2])


def test_pose_auc_by_hand():
    # Recall curve (0, 0), (2.5, 0.5), (7.5, 1). Up to 5: 2.5 * 0.25 + 2.5 * 0.5 = 1.875 -> / 5.
    # Up to 10: 0.625 + 5 * 0.75 + 2.5 * 1 = 6.875 -> / 10. Up to 20: 0.625 + 3.75 + 12.5 -> / 20.
    np.testing.assert_allclose(pose_auc([7.5, 2.5]), [0.375, 0.6875, 0.84375])
    # A failure (NaN) is an error of 180 deg: below every threshold it never counts.
    np.testing.assert_allclose(pose_auc([2.5, np.nan], [5]), [0.375])
    np.testing.assert_allclose(pose_auc([0.0, 0.0], [5, 10]), [1.0, 1.0])
    assert np.isnan(pose_auc([])).all()
    with pytest.raises(ValueError, match="positive"):
        pose_auc([1.0], [0])


def test_an_empty_split_has_nan_metrics_not_zero():
    m = pose_metrics([1.0], [1.0], [500])
    assert m["0-100"]["num_pairs"] == 0
    assert all(np.isnan(v) for k, v in m["0-100"].items() if k != "num_pairs")
    assert m["100-inf"]["maa"] == pytest.approx(0.9) and m["100-inf"]["auc@5"] > 0

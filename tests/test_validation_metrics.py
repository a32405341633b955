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

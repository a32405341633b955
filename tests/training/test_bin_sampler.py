"""The bin sampler: bins by pose error, uniform bins, uniform within a bin, seeded epochs."""

import numpy as np
import pytest

from fsnet_jax.training.bin_sampler import (
    draw_hypotheses,
    draw_hypothesis,
    example_rng,
    hypothesis_bins,
)
from fsnet_jax.training.input_pipeline import pair_order

EDGES = (0.0, 1.0, 5.0, 20.0, 180.0)


def test_bins_by_hand():
    errors = [0.0, 0.99, 1.0, 4.9, 5.0, 19.0, 20.0, 179.0, 180.0, 200.0, np.nan, np.inf]
    np.testing.assert_array_equal(hypothesis_bins(errors, EDGES),
                                  [0, 0, 1, 1, 2, 2, 3, 3, 3, 3, -1, -1])
    with pytest.raises(ValueError, match="increasing"):
        hypothesis_bins([1.0], (0.0, 5.0, 5.0))


def test_bins_are_drawn_uniformly_and_members_uniformly():
    # Heavily unbalanced pool: 1 hypothesis in bin 0, 3 in bin 1, 0 in bin 2, 96 in bin 3,
    # plus unusable NaN ones that must never be drawn.
    errors = np.array([0.5] + [2.0, 3.0, 4.0] + list(np.linspace(30, 170, 96)) + [np.nan] * 5)
    bins = hypothesis_bins(errors, EDGES)
    n = 6000
    draws = np.array([draw_hypothesis(errors, example_rng(7, k), EDGES) for k in range(n)])
    assert np.isfinite(errors[draws]).all()
    counts = np.bincount(bins[draws], minlength=4)
    assert counts[2] == 0
    # Chi-square test of uniformity over the 3 non-empty bins (df = 2; 0.999 quantile = 13.8).
    observed = counts[[0, 1, 3]]
    expected = n / 3
    chi2 = ((observed - expected) ** 2 / expected).sum()
    assert chi2 < 13.8, counts
    # Within bin 1 each of its 3 members gets a third of its draws.
    in_bin1 = draws[bins[draws] == 1]
    member_counts = np.bincount(in_bin1, minlength=4)[1:4]
    chi2_members = ((member_counts - len(in_bin1) / 3) ** 2 / (len(in_bin1) / 3)).sum()
    assert chi2_members < 13.8, member_counts
    # Without binning the good hypothesis would be drawn 1 % of the time; here a third.
    assert abs(counts[0] / n - 1 / 3) < 0.03


def test_draws_are_a_function_of_seed_and_example():
    errors = np.linspace(0, 100, 50)
    a = [draw_hypothesis(errors, example_rng(3, k)) for k in range(50)]
    b = [draw_hypothesis(errors, example_rng(3, k)) for k in range(50)]
    c = [draw_hypothesis(errors, example_rng(4, k)) for k in range(50)]
    assert a == b and a != c
    with pytest.raises(ValueError, match="finite"):
        draw_hypothesis([np.nan, np.inf], example_rng(0, 0))


def test_several_hypotheses_per_pair_come_from_distinct_uniform_bins():
    errors = np.array([0.5] + [2.0, 3.0, 4.0] + list(np.linspace(30, 170, 96)) + [np.nan] * 5)
    bins = hypothesis_bins(errors, EDGES)
    # k = 1 is the paper's single draw, from the same generator.
    for k in range(20):
        assert draw_hypotheses(errors, example_rng(7, k), 1, EDGES).tolist() == [
            draw_hypothesis(errors, example_rng(7, k), EDGES)]
    n = 3000
    draws = np.stack([draw_hypotheses(errors, example_rng(7, k), 2, EDGES) for k in range(n)])
    assert draws.shape == (n, 2) and np.isfinite(errors[draws]).all()
    assert (bins[draws[:, 0]] != bins[draws[:, 1]]).all()  # 3 non-empty bins >= 2 draws
    # Marginally every draw is still uniform over the non-empty bins (chi-square, df = 2).
    for column in draws.T:
        observed = np.bincount(bins[column], minlength=4)[[0, 1, 3]]
        assert ((observed - n / 3) ** 2 / (n / 3)).sum() < 13.8, observed
    # More draws than non-empty bins: bins repeat, every bin still appears.
    many = draw_hypotheses(errors, example_rng(0, 0), 7, EDGES)
    assert len(many) == 7 and set(bins[many]) == {0, 1, 3}
    with pytest.raises(ValueError, match="finite"):
        draw_hypotheses([np.nan], example_rng(0, 0), 3)


def test_epochs_are_shuffled_permutations():
    order = pair_order(10, seed=5)
    epoch0 = [order[k] for k in range(10)]
    epoch1 = [order[k] for k in range(10, 20)]
    assert sorted(epoch0) == list(range(10)) and sorted(epoch1) == list(range(10))
    assert epoch0 != epoch1
    # Random access (as after a resume) gives the same pairs as a sequential pass.
    assert pair_order(10, seed=5)[13] == epoch1[3]
    assert [pair_order(10, seed=6)[k] for k in range(10)] != epoch0

"""`fsnet_jax.ranking`: selection costs per loss, the one argmax, FSNet's best hypothesis."""

import jax.numpy as jnp
import numpy as np
import pytest

from fsnet_jax import ranking
from fsnet_jax.errors import InputError


def test_selection_cost():
    pred = np.array([[3.0, 1.0], [2.0, 2.5], [0.0, 9.0]])
    np.testing.assert_array_equal(ranking.selection_cost(pred, "soft_l1"), [3.0, 2.5, 9.0])
    assert int(np.argmin(ranking.selection_cost(pred, "ce"))) == 0  # highest logit
    assert int(np.argmin(ranking.selection_cost(pred, "re1"))) == 2
    assert int(np.argmin(ranking.selection_cost(jnp.asarray(pred), "l1"))) == 1


def test_best_index_counts_nan_as_worst():
    assert ranking.best_index([np.nan, 1.0, 3.0, np.inf]) == 2
    assert ranking.best_index([np.nan, -5.0]) == 1
    assert ranking.best_index([np.nan, np.nan]) == 0


def test_best_hypothesis_ignores_nan_and_names_bad_input():
    pred = np.array([[5.0, 1.0], [np.nan, np.nan], [2.0, 3.0], [4.0, 4.0]])
    best = ranking.best_hypothesis(pred)
    assert best == (2, 2.0, 3.0, 3.0)
    with pytest.raises(InputError, match="every hypothesis scored NaN"):
        ranking.best_hypothesis(np.full((3, 2), np.nan))
    with pytest.raises(InputError, match=r"\[N, 2\]"):
        ranking.best_hypothesis(np.zeros((0, 2)))

"""Sampling (`estimation.sampling`): PROSAC's schedule and draws."""

from __future__ import annotations

import numpy as np

from fsnet_jax.estimation.sampling import prosac_samples, prosac_schedule


def test_prosac_draws_from_the_best_points_first():
    schedule = prosac_schedule(100, 5)
    idx = prosac_samples(np.random.default_rng(0), schedule, 0, 5, 20)
    assert idx.shape == (20, 5)
    assert idx.max() < 30  # the first draws use a small top subset
    assert all(len(set(row)) == 5 for row in idx)
    assert idx[0].max() == 4  # the first draw is the top 5


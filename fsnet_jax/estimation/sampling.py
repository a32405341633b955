"""Minimal-sample draws for the estimator's loop: uniform, and PROSAC's (Chum and Matas 2005)
progressive order when match scores rank the correspondences.

Indices only (NumPy, one vectorised batch a call); the solvers are in `geometry.minimal_solvers`.
"""

from __future__ import annotations

import numpy as np


def uniform_samples(rng: np.random.Generator, n: int, size: int, batch: int) -> np.ndarray:
    """[batch, size] indices into n points, distinct within each row, uniformly drawn."""
    idx = rng.integers(0, n, (batch, size))
    while True:
        s = np.sort(idx, axis=1)
        bad = np.any(s[:, 1:] == s[:, :-1], axis=1)
        if not bad.any():
            return idx
        idx[bad] = rng.integers(0, n, (int(bad.sum()), size))


def prosac_schedule(n: int, size: int, max_samples: int = 200_000) -> np.ndarray:
    """Chum and Matas' PROSAC growth function T'_k for subsets k = size .. n ([n - size + 1]).

    Draw t (1-based) uses the smallest subset k with T'_k >= t: point k - 1 (in decreasing
    match-score order) and size - 1 others from the k - 1 better ones. T_N = max_samples.
    """
    k = np.arange(size, n + 1, dtype=np.float64)
    # T_k = T_N prod_{i < size} (k - i) / (n - i), built by its ratio T_{k+1} / T_k.
    t_first = float(max_samples) * np.prod((size - np.arange(size)) / (n - np.arange(size)))
    ratios = (k[1:]) / (k[1:] - size)
    t = t_first * np.concatenate([[1.0], np.cumprod(ratios)])
    return np.concatenate([[1.0], 1.0 + np.cumsum(np.ceil(np.diff(t)))])


def prosac_samples(rng: np.random.Generator, schedule: np.ndarray, start: int, size: int,
                   batch: int) -> np.ndarray:
    """[batch, size] indices into the score-sorted points for PROSAC draws start + 1 .. + batch.

    Args:
      schedule: `prosac_schedule(n, size)`; once the subset is all n points, draws are uniform.
    """
    n_all = len(schedule) + size - 1
    n_t = size + np.searchsorted(schedule, np.arange(start + 1, start + batch + 1), side="left")
    n_t = np.minimum(n_t, n_all)
    full = n_t >= n_all
    out = np.empty((batch, size), dtype=np.int64)
    if full.any():
        out[full] = uniform_samples(rng, n_all, size, int(full.sum()))
    part = ~full
    if part.any():
        m = n_t[part] - 1
        rest = np.floor(rng.random((int(part.sum()), size - 1)) * m[:, None]).astype(np.int64)
        while True:
            s = np.sort(rest, axis=1)
            bad = np.any(s[:, 1:] == s[:, :-1], axis=1)
            if not bad.any():
                break
            rest[bad] = np.floor(rng.random((int(bad.sum()), size - 1)) * m[bad, None])
        out[part] = np.concatenate([m[:, None], rest], axis=1)
    return out


def schedule_size(schedule: np.ndarray, drawn: int, s: int) -> int:
    """PROSAC's subset size after `drawn` draws."""
    return s + int(np.searchsorted(schedule, drawn, side="left"))

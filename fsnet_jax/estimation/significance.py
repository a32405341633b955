"""Model significance: could random matches have given the estimator's model its support?

An a contrario test (Moisan and Stival's ORSA, AC-RANSAC; Moisan, Moulon and Monasse 2012). The
null hypothesis: the M correspondences are unrelated (each x1 independent of its x0). Under it,
the share of correspondences within a Sampson distance eps of a model is alpha(eps), measured
for that model on re-paired correspondences (x0_i with x1_j, i != j: a permutation of the given
matches, which keeps their spatial distribution in both images). The number of false alarms of
a model with k_j correspondences within eps_j is

    NFA = N_out * C(M, s) * G * min_j P[Binomial(M - s, alpha(eps_j)) >= k_j - s]

with s the minimal sample (5 for E, 7 for F), N_out the most models a minimal sample gives (10,
3): N_out C(M, s) bounds the number of models the sampling could have tried; and G the number of
radii eps_j = `SCALES` * threshold_px (AC-RANSAC's adaptive threshold on a small grid: accurate
inliers are counted at the radius that shows them best). NFA is the expected number of models at
least this well supported by chance alone; the model is significant when NFA < max_nfa (default
1). A model fitted to random matches usually has an NFA in the thousands or more; one of a real
motion, far below 1.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaln

from fsnet_jax.geometry.two_view import sampson_signed

# The radii of the test, in threshold_px (MAGSAC++'s tau_max is 3 threshold_px).
SCALES = (0.5, 1.0, 2.0, 3.0)
# Re-paired correspondences that measure alpha (all M (M - 1) pairs when fewer).
NULL_PAIRS = 20_000
MODELS_PER_SAMPLE = {"E": 10, "F": 3}
SAMPLE_SIZE = {"E": 5, "F": 7}
_LN10 = math.log(10.0)


def null_pairs(x0h: np.ndarray, x1h: np.ndarray, count: int = NULL_PAIRS
               ) -> tuple[np.ndarray, np.ndarray]:
    """Re-paired correspondences: ([P, 3], [P, 3]) homogeneous pixels x0_i, x1_j with i != j.

    Every ordered pair when M (M - 1) <= count, else `count` pairs drawn with a fixed generator
    (the test does not depend on, nor consume, the estimator's seed). x0h, x1h: [M, 3].
    """
    m = len(x0h)
    if m * (m - 1) <= count:
        i, j = np.nonzero(~np.eye(m, dtype=bool))
    else:
        rng = np.random.default_rng(0)
        i = rng.integers(0, m, count)
        j = rng.integers(0, m - 1, count)
        j = j + (j >= i)
    return np.ascontiguousarray(x0h[i]), np.ascontiguousarray(x1h[j])


def chance_shares(F: np.ndarray, null0: np.ndarray, null1: np.ndarray,
                  radii: np.ndarray) -> np.ndarray:
    """alpha: [R] shares of the re-paired correspondences within each radius (Sampson, pixels)
    of the pixel fundamental matrix F [3, 3], as (hits + 1) / (pairs + 1) (never 0)."""
    r = np.abs(sampson_signed(np.asarray(F, np.float64), null0, null1, unit_norm=False))
    r = np.sort(r[np.isfinite(r)])
    hits = np.searchsorted(r, radii, side="left")
    return (hits + 1.0) / (len(null0) + 1.0)


def _log_tails(n: int, alpha: float) -> np.ndarray:
    """[n + 1] natural logs of P[Binomial(n, alpha) >= j] for j = 0..n (no underflow)."""
    j = np.arange(n + 1)
    logpmf = (gammaln(n + 1) - gammaln(j + 1) - gammaln(n - j + 1) + j * math.log(alpha)
              + (n - j) * math.log1p(-alpha))
    return np.logaddexp.accumulate(logpmf[::-1])[::-1]


def _log10_tests(kind: str, m: int) -> float:
    s = SAMPLE_SIZE[kind]
    log_c = gammaln(m + 1) - gammaln(s + 1) - gammaln(m - s + 1)
    return float((math.log(MODELS_PER_SAMPLE[kind]) + log_c + math.log(len(SCALES))) / _LN10)


def log10_nfa(kind: str, residuals_px: np.ndarray, alpha: np.ndarray,
              radii: np.ndarray) -> float:
    """log10 of the model's number of false alarms (lower is more significant; module doc).

    residuals_px: [M] Sampson distances of the model to the given correspondences (pixels);
    alpha, radii: [R] the chance shares (`chance_shares`) at the radii (pixels).
    """
    s = SAMPLE_SIZE[kind]
    m = len(residuals_px)
    if m <= s:
        return math.inf
    best = 0.0
    for a, eps in zip(alpha, radii, strict=True):
        k = int(np.sum(residuals_px < eps))
        if k > s:
            best = min(best, float(_log_tails(m - s, float(min(a, 1.0 - 1e-12)))[k - s]))
    return _log10_tests(kind, m) + best / _LN10


def min_significant_support(kind: str, m: int, alpha: float, max_nfa: float) -> int:
    """The fewest correspondences within one radius of chance share alpha that make a model
    significant (NFA < max_nfa) among m; m + 1 when none do."""
    s = SAMPLE_SIZE[kind]
    if m <= s:
        return m + 1
    log10_tail = _log_tails(m - s, float(min(alpha, 1.0 - 1e-12))) / _LN10
    ok = np.flatnonzero(_log10_tests(kind, m) + log10_tail < math.log10(max_nfa))
    ok = ok[ok >= 1]
    return int(ok[0]) + s if len(ok) else m + 1

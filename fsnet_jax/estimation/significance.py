"""Model significance: could random matches have given the estimator's model its support?

An a contrario test (Moisan and Stival's ORSA, AC-RANSAC; Moisan, Moulon and Monasse 2012). The
null hypothesis: the M correspondences are unrelated (each x1 independent of its x0). Under it,
the share of correspondences within a Sampson distance eps of a model is alpha(eps), measured
for that model on re-paired correspondences (x0_i with x1_j, i != j: a permutation of the given
matches, which keeps their spatial distribution in both images). The number of false alarms of
a model with k_j correspondences within eps_j is

    NFA = N_tests * G * min_j P[Binomial(M - s, alpha(eps_j)) >= k_j - s]

with s the minimal sample (5 for E, 7 for F) and G the number of radii eps_j = `SCALES` *
threshold_px (AC-RANSAC's adaptive threshold on a small grid: accurate inliers are counted at
the radius that shows them best). NFA is the expected number of models at least this well
supported by chance alone; the model is significant when NFA < max_nfa (default 1).

E: N_tests = 10 C(M, 5), every model the 5-point samples could give.

F: the support and alpha count only the correspondences of one side of the epipole
(`geometry.two_view.epipolar_orientation`, the oriented epipolar constraint: the projections
of real points all share one side; G doubles for the two sides), and the estimate's NFA is the
least of two tests, times 2 (both are run):
- the final (refined) model with N_tests = 3 C(M, 7), every model the 7-point samples could
  give (a refined model fits its support as some 7 of its points would);
- the best few sampled models of the loop (minimal-sample models, not refined:
  `SAMPLED_TESTED`) with N_tests = 3 S, the models of the S minimal samples drawn, which
  they are among.
Orientation is the stronger test: a model fitted to random matches (chosen by its unoriented
support) keeps about half of its support where its epipole is in view, a real motion all of
it. Without it and with the first test alone, F's test could not tell 15 true inliers among
60 matches from the best model of 60 random ones (log10 NFA 0.4-1.5 both; BENCHMARKS.md
"Estimator failures"). The final model with N_tests = 3 S would not be a bound: the local
optimisation fits a model to its support, and 1 of 10 inputs of 10,000 random matches came
out significant so.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gammaln

from fsnet_jax.geometry.two_view import epipolar_orientation, sampson_signed

# The radii of the test, in threshold_px (MAGSAC++'s tau_max is 3 threshold_px).
SCALES = (0.5, 1.0, 2.0, 3.0)
# Re-paired correspondences that measure alpha (all M (M - 1) pairs when fewer).
NULL_PAIRS = 20_000
MODELS_PER_SAMPLE = {"E": 10, "F": 3}
SAMPLE_SIZE = {"E": 5, "F": 7}
# The kinds whose support and chance share count one side of the epipole, and whose sampled
# models are tested too (module doc).
ORIENTED = {"E": False, "F": True}
# F: the sampled models tested, the loop's best by MAGSAC++ quality (module doc).
SAMPLED_TESTED = 10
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
                  radii: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """alpha: [R] shares of the re-paired correspondences within each radius (Sampson, pixels)
    of the pixel fundamental matrix F [3, 3], as (hits + 1) / (pairs + 1) (never 0); with
    `keep` ([P] bool), the hits only among those pairs (the share of all pairs still)."""
    r = np.abs(sampson_signed(np.asarray(F, np.float64), null0, null1, unit_norm=False))
    if keep is not None:
        r = r[keep]
    r = np.sort(r[np.isfinite(r)])
    hits = np.searchsorted(r, radii, side="left")
    return (hits + 1.0) / (len(null0) + 1.0)


def _log_tails(n: int, alpha: float) -> np.ndarray:
    """[n + 1] natural logs of P[Binomial(n, alpha) >= j] for j = 0..n (no underflow)."""
    j = np.arange(n + 1)
    logpmf = (gammaln(n + 1) - gammaln(j + 1) - gammaln(n - j + 1) + j * math.log(alpha)
              + (n - j) * math.log1p(-alpha))
    return np.logaddexp.accumulate(logpmf[::-1])[::-1]


def _log10_tests(kind: str, m: int, samples: int | None = None) -> float:
    """log10 of N_tests * G (module doc): F's models of `samples` minimal samples (None: of
    every one)."""
    s = SAMPLE_SIZE[kind]
    log_c = gammaln(m + 1) - gammaln(s + 1) - gammaln(m - s + 1)
    log_g = math.log(len(SCALES))
    if ORIENTED[kind]:
        log_g += math.log(2.0)
        if samples is not None:
            log_c = min(log_c, math.log(max(int(samples), 1)))
    return float((math.log(MODELS_PER_SAMPLE[kind]) + log_c + log_g) / _LN10)


def log10_nfa(kind: str, residuals_px: np.ndarray, alpha: np.ndarray,
              radii: np.ndarray, samples: int | None = None) -> float:
    """log10 of the model's number of false alarms (lower is more significant; module doc).

    residuals_px: [M] Sampson distances of the model to the given correspondences (pixels;
    for F inf on the other side of the epipole); alpha, radii: [R] the chance shares
    (`chance_shares`) at the radii (pixels); samples: F's minimal samples drawn (None: all).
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
    return _log10_tests(kind, m, samples) + best / _LN10


def model_log10_nfa(kind: str, F: np.ndarray, x0h: np.ndarray, x1h: np.ndarray,
                    null0: np.ndarray, null1: np.ndarray, radii: np.ndarray,
                    samples: int | None = None) -> tuple[float, float]:
    """log10 NFA of one model (module doc), and the chance share at the radius threshold_px
    (radii[SCALES.index(1.0)]) of its most significant side (F) or of all (E).

    F: [3, 3] the model's pixel fundamental matrix; x0h, x1h: [M, 3] homogeneous pixels;
    null0, null1: [P, 3] re-paired correspondences (`null_pairs`); radii: [R] pixels; samples:
    the minimal samples drawn (F's N_tests).
    """
    F = np.asarray(F, np.float64)
    r = np.abs(sampson_signed(F, x0h, x1h, unit_norm=False))
    ref = SCALES.index(1.0) if len(radii) == len(SCALES) else 0
    if not ORIENTED[kind]:
        alpha = chance_shares(F, null0, null1, radii)
        return log10_nfa(kind, r, alpha, radii), float(alpha[ref])
    side = epipolar_orientation(F, x0h, x1h)
    null_side = epipolar_orientation(F, null0, null1)
    best = (math.inf, 1.0)
    for sign in (1.0, -1.0):
        alpha = chance_shares(F, null0, null1, radii, null_side == sign)
        nfa = log10_nfa(kind, np.where(side == sign, r, np.inf), alpha, radii, samples)
        if nfa < best[0]:
            best = (nfa, float(alpha[ref]))
    return best


def estimate_log10_nfa(kind: str, final: np.ndarray, sampled: list[np.ndarray] | np.ndarray,
                       samples: int, x0h: np.ndarray, x1h: np.ndarray, null0: np.ndarray,
                       null1: np.ndarray, radii: np.ndarray) -> tuple[float, float]:
    """log10 NFA of an estimate (module doc) and the chance share at threshold_px of its final
    model (`model_log10_nfa`). E: its final model's. F: log10(2) + the least of the final
    model's (every 7-point sample as N_tests) and the `sampled` models' ([K, 3, 3] pixel
    fundamental matrices of minimal samples; N_tests from the `samples` drawn)."""
    nfa, alpha = model_log10_nfa(kind, final, x0h, x1h, null0, null1, radii)
    if not ORIENTED[kind]:
        return nfa, alpha
    for model in sampled:
        nfa = min(nfa, model_log10_nfa(kind, model, x0h, x1h, null0, null1, radii, samples)[0])
    return nfa + math.log10(2.0), alpha


def min_significant_support(kind: str, m: int, alpha: float, max_nfa: float,
                            samples: int | None = None) -> int:
    """The fewest correspondences within one radius of chance share alpha (for F on one side
    of the epipole) that make a model significant (NFA < max_nfa) among m, F's N_tests from
    `samples` (None: all); m + 1 when none do."""
    s = SAMPLE_SIZE[kind]
    if m <= s:
        return m + 1
    log10_tail = _log_tails(m - s, float(min(alpha, 1.0 - 1e-12))) / _LN10
    ok = np.flatnonzero(_log10_tests(kind, m, samples) + log10_tail < math.log10(max_nfa))
    ok = ok[ok >= 1]
    return int(ok[0]) + s if len(ok) else m + 1

"""MAGSAC++ (Barath et al., CVPR 2020): the loss, its quality table and the scorers (numba).

The one home of MAGSAC++ for every caller: `selection`'s pool scorers (RANSAC counts and MAGSAC++
quality), the estimator's loop (`BatchScorer`, `cheiral_scores`) and the robust refinement
(`geometry.refinement.robust_lm`, through `quality_tables`, `table_at` and `sampson_terms`).
Distances are Sampson distances r (`geometry.two_view.sampson_signed`; `sampson_terms` is its
compiled form for one correspondence) in the coordinates' units: pixels for F with pixel
coordinates; for E with normalised coordinates, thresholds are divided by the mean focal length
(`essential_threshold`, the LoFTR convention). Scores: higher is better.

With n degrees of freedom (4 for point correspondences), sigma_max = tau_max / k and k = 3.64 (the
sqrt of the 0.99 chi-square quantile for 4 DoF), x = r^2 / (2 sigma_max^2), the IRLS weight is
    w(r) = 2^((n+1)/2) / sigma_max * 1/2 * (uppergamma((n-1)/2, x) - uppergamma((n-1)/2, k^2/2))
and the loss is its integral rho(r) = int_0^r s w(s) ds, in closed form for r < tau_max
    rho(r) = 2^((n+1)/2) / sigma_max * [sigma_max^2 / 2 * lowergamma((n+1)/2, x)
             + r^2 / 4 * (uppergamma((n-1)/2, x) - uppergamma((n-1)/2, k^2 / 2))],
constant (= rho_max) from tau_max on. The quality of a hypothesis is the sum over correspondences
with r < tau_max of 1 - rho(r) / rho_max. lowergamma / uppergamma are the non-regularised incomplete
gamma functions (SciPy's `gammainc` / `gammaincc` times `gamma`).

The scorers interpolate q = 1 - rho / rho_max (and w) in a 4096-point table of r / tau_max (or of
(r / tau_max)^2, which spares the square root), computed once from the closed form: the incomplete
gamma functions cost ~150 ns a call, the interpolation is within 1e-6 per correspondence. The
kernels are compiled loops over (model, correspondence) rather than a jitted JAX program: with
5-point samples solved in tens of microseconds, a JAX kernel's per-batch overhead (float32 copies,
padding to powers of two, dispatch, a compilation per padded shape) was most of the estimator's
time (measured, BENCHMARKS.md). No jitted caller needs MAGSAC++, so there is no JAX version.
"""

from __future__ import annotations

import functools

import numba
import numpy as np
from scipy.special import gamma, gammainc, gammaincc

MAGSAC_K = 3.64
MAGSAC_DOF = 4
# Grid size of the tabulated MAGSAC++ quality and weight.
TABLE_SIZE = 4096


def essential_threshold(threshold_px: float, K0: np.ndarray, K1: np.ndarray) -> float:
    """A pixel threshold in normalised units: threshold_px / mean(fx0, fy0, fx1, fy1)."""
    K0 = np.asarray(K0, dtype=np.float64)
    K1 = np.asarray(K1, dtype=np.float64)
    return float(threshold_px) / float(np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]]))


def _gamma_terms(r: np.ndarray, tau_max: float, k: float, n: int):
    """(c, sigma, rc, lowergamma((n+1)/2, x), uppergamma((n-1)/2, x) - uppergamma(.., k^2/2))."""
    sigma = tau_max / k
    rc = np.minimum(np.abs(np.asarray(r, np.float64)), tau_max)  # flat from tau_max on
    x = rc**2 / (2.0 * sigma**2)
    a_lo, a_up = (n + 1) / 2, (n - 1) / 2
    upper_k = gammaincc(a_up, k**2 / 2) * gamma(a_up)
    upper = gammaincc(a_up, x) * gamma(a_up)
    lower = gammainc(a_lo, x) * gamma(a_lo)
    return 2.0 ** ((n + 1) / 2) / sigma, sigma, rc, lower, upper - upper_k


def magsac_loss(r: np.ndarray, tau_max: float, k: float = MAGSAC_K,
                n: int = MAGSAC_DOF) -> np.ndarray:
    """MAGSAC++ loss rho(r) (module docstring), exact: increasing on [0, tau_max), rho_max after.

    Args:
      r: [...] residuals (same units as tau_max; NaN stays NaN); tau_max, k, n: see module.

    Returns:
      [...] float64 losses (units of tau_max).
    """
    c, sigma, rc, lower, upper = _gamma_terms(r, tau_max, k, n)
    return c * (sigma**2 / 2 * lower + rc**2 / 4 * upper)


def magsac_weight(r: np.ndarray, tau_max: float, k: float = MAGSAC_K,
                  n: int = MAGSAC_DOF) -> np.ndarray:
    """MAGSAC++ IRLS weight w(r) (module docstring), exact; 0 from tau_max on.

    Args:
      r: [...] residuals (units of tau_max); tau_max, k, n: see module.

    Returns:
      [...] float64 weights (units 1 / tau_max).
    """
    c, _, _, _, upper = _gamma_terms(r, tau_max, k, n)
    return np.maximum(c * 0.5 * upper, 0.0)


@functools.lru_cache(maxsize=4)
def quality_tables(k: float = MAGSAC_K, n: int = MAGSAC_DOF,
                   squared: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(q, w) on u = r / tau_max in [0, 1] (float64, [TABLE_SIZE] each); with squared=True on
    a uniform grid of u^2 instead (entry i at u = sqrt(i / (TABLE_SIZE - 1))).

    q = 1 - rho / rho_max (the MAGSAC++ quality per correspondence), w = the IRLS weight times
    tau_max; both 0 at u = 1 and beyond. rho / rho_max depends on r / tau_max only, so one table
    per (k, n) serves every threshold (`magsac_loss`, `magsac_weight` with tau_max = 1).
    """
    u = np.linspace(0.0, 1.0, TABLE_SIZE)
    if squared:
        u = np.sqrt(u)
    rho = magsac_loss(u, 1.0, k, n)
    q = 1.0 - rho / rho[-1]
    w = magsac_weight(u, 1.0, k, n)
    q[-1] = w[-1] = 0.0
    return q, w


def normalized_loss(r: np.ndarray, tau_max: float) -> np.ndarray:
    """MAGSAC++ loss rho(r) / rho_max in [0, 1], interpolated in `quality_tables` (1 from tau_max
    on, and for non-finite r)."""
    u = np.abs(r) / tau_max
    u = np.where(np.isfinite(u), np.minimum(u, 1.0), 1.0)
    return 1.0 - np.interp(u, np.linspace(0.0, 1.0, TABLE_SIZE), quality_tables()[0])


@numba.njit(cache=True, nogil=True, inline="always")
def sampson_terms(f, u0, v0, u1, v1):  # pragma: no cover - compiled
    """(c, den) of one correspondence: the Sampson distance is c / sqrt(den).

    The compiled form of `two_view.sampson_signed` for one correspondence (the same products and
    sums, F not rescaled), for the numba loops here and in `geometry.refinement`.
    f: the 9 entries of a pixel fundamental matrix F, row-major (a tuple of floats); (u0, v0),
    (u1, v1): the points in pixels. c = x1^T F x0, den = |(F x0)_12|^2 + |(F^T x1)_12|^2.
    """
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = f
    l0 = f00 * u0 + f01 * v0 + f02  # F x0
    l1 = f10 * u0 + f11 * v0 + f12
    l2 = f20 * u0 + f21 * v0 + f22
    a = f00 * u1 + f10 * v1 + f20  # F^T x1
    b = f01 * u1 + f11 * v1 + f21
    return l0 * u1 + l1 * v1 + l2, l0 * l0 + l1 * l1 + a * a + b * b


@numba.njit(cache=True, nogil=True, inline="always")
def table_at(table, u):  # pragma: no cover - compiled
    """np.interp(u, linspace(0, 1, len(table)), table) for u in [0, 1] (a `quality_tables`
    table; u = r / tau_max, or (r / tau_max)^2 for the squared tables)."""
    last = table.shape[0] - 1
    pos = u * last
    i = int(pos)
    if i >= last:
        return table[last]
    return table[i] + (pos - i) * (table[i + 1] - table[i])


BAIL_BLOCK = 64
BAIL_SIGMAS = 3.0
# Bail-out pays from this many correspondences on (measured on 2000-point pairs; below, the
# check is most of the work).
BAIL_MIN_POINTS = 256


# No nnan / ninf: a non-finite residual must stay non-finite (and then count nowhere).
@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "arcp", "afn"})
def _quality_kernel(F, x0, x1, inv_tau2, table_sq, support2, bail_quality,
                    quality, support):  # pragma: no cover - compiled
    """quality[h] = sum_m q(r_hm^2 / tau^2), support[h] = #{m : r_hm^2 < support2}.

    On squared Sampson distances (no square root; table_sq is q on a grid of u^2), which with
    fastmath reductions halves the time per (model, correspondence) (measured: 24 -> 12 ns).
    With bail_quality > 0 (the best quality so far; the points in random order), a model is
    abandoned (quality -inf) after a block of BAIL_BLOCK points once its partial sum falls
    BAIL_SIGMAS standard deviations below the share a model of bail_quality would have
    there (Capel's bail-out test; each q is in [0, 1], so the partial sum's variance is at most
    its mean).
    """
    n = x0.shape[0]
    for h in range(F.shape[0]):
        f = (F[h, 0, 0], F[h, 0, 1], F[h, 0, 2], F[h, 1, 0], F[h, 1, 1], F[h, 1, 2],
             F[h, 2, 0], F[h, 2, 1], F[h, 2, 2])
        total = 0.0
        count = 0
        for m in range(n):
            if bail_quality > 0.0 and m >= 2 * BAIL_BLOCK and m % BAIL_BLOCK == 0:
                expected = bail_quality * m / n
                if total < expected - BAIL_SIGMAS * np.sqrt(expected):
                    total = -np.inf
                    break
            c, den = sampson_terms(f, x0[m, 0], x0[m, 1], x1[m, 0], x1[m, 1])
            r2 = c * c / den
            count += r2 < support2
            u = r2 * inv_tau2
            if u < 1.0:
                total += table_at(table_sq, u)
        quality[h] = total
        support[h] = count


class BatchScorer:
    """MAGSAC++ qualities of [H, 3, 3] pixel fundamental matrices against one pair's matches."""

    def __init__(self, kpts0: np.ndarray, kpts1: np.ndarray, tau_px: float,
                 support_px: float | None = None, k: float = MAGSAC_K, n: int = MAGSAC_DOF):
        """kpts0, kpts1: [M, 2] pixels (or normalised coordinates, with thresholds in their
        units); tau_px: MAGSAC++ tau_max; support_px: the threshold of the support count
        (default tau_px); k, n: see the module docstring."""
        # A fixed random order (qualities and counts do not depend on it): the bail-out test
        # sees a random subset first.
        order = np.random.default_rng(0).permutation(len(kpts0))
        self.x0 = np.ascontiguousarray(np.asarray(kpts0, np.float64)[order])
        self.x1 = np.ascontiguousarray(np.asarray(kpts1, np.float64)[order])
        self.tau = float(tau_px)
        self.support_px = float(tau_px if support_px is None else support_px)
        self.table_sq = np.ascontiguousarray(quality_tables(k, n, squared=True)[0], np.float64)

    def score(self, F: np.ndarray, bail_quality: float | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """[H, 3, 3] models (any scale; the Sampson distance is scale-free) -> quality [H]
        (higher is better) and support [H] (int: correspondences within support_px).

        bail_quality: the best quality so far; models that a bail-out test finds unlikely to
        reach it get quality -inf (only from BAIL_MIN_POINTS correspondences on).
        """
        F = np.ascontiguousarray(F, np.float64).reshape(-1, 3, 3)
        quality = np.empty(len(F))
        support = np.empty(len(F), np.int64)
        bail = (float(bail_quality) if bail_quality is not None and len(self.x0) >= BAIL_MIN_POINTS
                and np.isfinite(bail_quality) else 0.0)
        _quality_kernel(F, self.x0, self.x1, 1.0 / self.tau**2, self.table_sq,
                        self.support_px**2, bail, quality, support)
        return quality, support

    def __call__(self, F: np.ndarray) -> np.ndarray:
        """[H, 3, 3] models -> quality [H] (`score`'s first output)."""
        return self.score(F)[0]


def magsac_scores(F: np.ndarray, kpts0: np.ndarray, kpts1: np.ndarray, tau_max: float = 3.0,
                  k: float = MAGSAC_K, n: int = MAGSAC_DOF) -> np.ndarray:
    """MAGSAC++ quality per hypothesis (module docstring), higher is better.

    Args:
      F: [H, 3, 3] hypotheses (any scale); kpts0, kpts1: [M, 2] coordinates (pixels, or
        normalised for E; rows with NaN count nowhere).
      tau_max: the largest inlier threshold in the coordinates' units (pixels;
        `essential_threshold` for E); sigma_max = tau_max / k.
      k: quantile factor (3.64 for 4 DoF); n: degrees of freedom (4).

    Returns:
      [H] float64 qualities in [0, M].
    """
    return BatchScorer(kpts0, kpts1, tau_max, k=k, n=n).score(F)[0]


def ransac_scores(F: np.ndarray, kpts0: np.ndarray, kpts1: np.ndarray,
                  threshold: float = 1.0) -> np.ndarray:
    """RANSAC score: the number of correspondences with Sampson distance below the threshold
    (`BatchScorer`'s support count).

    Args:
      F: [H, 3, 3] hypotheses; kpts0, kpts1: [M, 2] coordinates (pixels, or normalised for E).
      threshold: inlier threshold in the coordinates' units (pixels; `essential_threshold`
        for E).

    Returns:
      [H] float64 inlier counts.
    """
    return BatchScorer(kpts0, kpts1, threshold).score(F)[1].astype(np.float64)


@numba.njit(cache=True, nogil=True, inline="always")
def _front(Rx0_0, Rx0_1, Rx0_2, u1, v1, t0, t1, t2):  # pragma: no cover - compiled
    """(z0, z1): the depths of one correspondence in views 0 and 1 under (R, t) (least squares
    on z1 x1 = z0 R x0 + t; `geometry.two_view.count_in_front`'s formula); the same point
    under (R, -t) has depths (-z0, -z1)."""
    a0 = v1 * Rx0_2 - Rx0_1  # x1 x R x0, x1 = (u1, v1, 1)
    a1 = Rx0_0 - u1 * Rx0_2
    a2 = u1 * Rx0_1 - v1 * Rx0_0
    b0 = v1 * t2 - t1  # x1 x t
    b1 = t0 - u1 * t2
    b2 = u1 * t1 - v1 * t0
    den = a0 * a0 + a1 * a1 + a2 * a2
    if den <= 1e-30:
        return 0.0, 0.0
    z0 = -(b0 * a0 + b1 * a1 + b2 * a2) / den
    return z0, z0 * Rx0_2 + t2


@numba.njit(cache=True, nogil=True)
def _cheiral_kernel(E, F, x0, x1, x0n, x1n, inv_tau2, table_sq, support2, front2,
                    quality, support, pose, front):  # pragma: no cover - compiled
    """MAGSAC++ quality of essential matrices counting only the correspondences that the
    model's pose puts in front of both cameras.

    For each model h: E[h] (normalised coordinates) is decomposed into its four poses
    (Ra, t), (Ra, -t), (Rb, t), (Rb, -t) (the order of `geometry.two_view`); quality[h] is the
    largest over the poses of sum_m q(r_hm^2 / tau^2) over the correspondences in front (r: the
    pixel Sampson distance to F[h]), pose[h] that pose's index, support[h] its count within
    support2, front[h] its in-front mask (False beyond front2, which is at least tau^2 and
    support2: only correspondences within it are tested, their terms being the only non-zero
    ones; the sums and counts are the same).
    """
    n = x0.shape[0]
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    q = np.empty(n)
    r2s = np.empty(n)
    fr = np.zeros((4, n), np.bool_)
    for h in range(E.shape[0]):
        U, _, Vt = np.linalg.svd(E[h])
        if np.linalg.det(U) < 0:
            U[:, 2] = -U[:, 2]
        if np.linalg.det(Vt) < 0:
            Vt[2, :] = -Vt[2, :]
        Ra = U @ W @ Vt
        Rb = U @ W.T @ Vt
        t0, t1, t2 = U[0, 2], U[1, 2], U[2, 2]
        f = (F[h, 0, 0], F[h, 0, 1], F[h, 0, 2], F[h, 1, 0], F[h, 1, 1], F[h, 1, 2],
             F[h, 2, 0], F[h, 2, 1], F[h, 2, 2])
        totals = np.zeros(4)
        for m in range(n):
            c, den = sampson_terms(f, x0[m, 0], x0[m, 1], x1[m, 0], x1[m, 1])
            r2 = c * c / den
            r2s[m] = r2
            u = r2 * inv_tau2
            q[m] = table_at(table_sq, u) if u < 1.0 else 0.0
            if not r2 < front2:
                for k in range(4):
                    fr[k, m] = False
                continue
            for k in range(2):
                R = Ra if k == 0 else Rb
                p0 = R[0, 0] * x0n[m, 0] + R[0, 1] * x0n[m, 1] + R[0, 2]
                p1 = R[1, 0] * x0n[m, 0] + R[1, 1] * x0n[m, 1] + R[1, 2]
                p2 = R[2, 0] * x0n[m, 0] + R[2, 1] * x0n[m, 1] + R[2, 2]
                z0, z1 = _front(p0, p1, p2, x1n[m, 0], x1n[m, 1], t0, t1, t2)
                fr[2 * k, m] = z0 > 0.0 and z1 > 0.0
                fr[2 * k + 1, m] = z0 < 0.0 and z1 < 0.0
                totals[2 * k] += q[m] if fr[2 * k, m] else 0.0
                totals[2 * k + 1] += q[m] if fr[2 * k + 1, m] else 0.0
        j = int(np.argmax(totals))
        quality[h] = totals[j]
        pose[h] = j
        count = 0
        for m in range(n):
            front[h, m] = fr[j, m]
            count += fr[j, m] and r2s[m] < support2
        support[h] = count


def cheiral_scores(E: np.ndarray, F: np.ndarray, kpts0: np.ndarray, kpts1: np.ndarray,
                   x0n: np.ndarray, x1n: np.ndarray, tau_px: float, support_px: float,
                   front_px: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MAGSAC++ quality of essential matrices over the correspondences in front of both cameras.

    E: [H, 3, 3] essential matrices (normalised coordinates, any scale); F: [H, 3, 3] the same
    models in pixels; kpts0, kpts1: [M, 2] pixels; x0n, x1n: [M, 2] normalised coordinates;
    tau_px: MAGSAC++ tau_max (pixels); support_px: the support count's threshold (pixels);
    front_px: the in-front test runs only for the correspondences within max(front_px, tau_px,
    support_px) of each model (pixels; the mask is False beyond; None: all). Qualities and
    counts do not depend on it; where few correspondences lie near a model (random matches),
    the test is most of the cost.

    Returns quality [H] (higher is better: `BatchScorer`'s quality, with the terms of the
    correspondences that the model's best pose puts behind a camera dropped; the pose is the
    decomposition of highest such quality), support [H] (in front and within support_px) and
    front [H, M] (bool, that pose's in-front mask). Where the inliers lie near a plane, an
    essential matrix far from the true one can fit more correspondences than the true model
    while putting many of them behind a camera (measured on rendered scenes' SIFT matches,
    BENCHMARKS.md, issue 10).
    """
    E = np.ascontiguousarray(E, np.float64).reshape(-1, 3, 3)
    F = np.ascontiguousarray(F, np.float64).reshape(-1, 3, 3)
    M = len(kpts0)
    # A non-finite model counts nowhere, as in `BatchScorer` (numba's SVD would raise on it).
    finite = np.isfinite(E).all(axis=(1, 2)) & np.isfinite(F).all(axis=(1, 2))
    quality = np.full(len(E), -np.inf)
    support = np.zeros(len(E), np.int64)
    front = np.zeros((len(E), M), np.bool_)
    if finite.any():
        E, F = np.ascontiguousarray(E[finite]), np.ascontiguousarray(F[finite])
        H = len(E)
        q, n, f = np.empty(H), np.empty(H, np.int64), np.empty((H, M), np.bool_)
        table_sq = np.ascontiguousarray(quality_tables(squared=True)[0], np.float64)
        front2 = (np.inf if front_px is None
                  else max(float(front_px), float(tau_px), float(support_px)) ** 2)
        _cheiral_kernel(E, F, np.ascontiguousarray(kpts0, np.float64),
                        np.ascontiguousarray(kpts1, np.float64),
                        np.ascontiguousarray(x0n, np.float64),
                        np.ascontiguousarray(x1n, np.float64), 1.0 / tau_px**2, table_sq,
                        support_px**2, front2, q, n, np.empty(H, np.int64), f)
        quality[finite], support[finite], front[finite] = q, n, f
    return quality, support, front

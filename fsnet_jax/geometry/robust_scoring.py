"""Correspondence-based hypothesis scores: RANSAC inlier counts and MAGSAC++ quality (JAX, jit).

Both score every hypothesis of an [H, 3, 3] batch against [M, 2] correspondences through the
Sampson distance r (see `residuals.sampson`) and return one score per hypothesis, higher is better.
Units: pixels for F with pixel coordinates. For E with normalised coordinates, thresholds are
divided by the mean focal length (`essential_threshold`, the LoFTR convention).

MAGSAC++ (Barath et al., CVPR 2020) with n degrees of freedom (4 for point correspondences),
sigma_max = tau_max / k and k = 3.64 (the sqrt of the 0.99 chi-square quantile for 4 DoF). With
x = r^2 / (2 sigma_max^2), the IRLS weight is
    w(r) = 2^((n+1)/2) / sigma_max * 1/2 * (uppergamma((n-1)/2, x) - uppergamma((n-1)/2, k^2/2))
and the loss is its integral rho(r) = int_0^r s w(s) ds, in closed form for r < tau_max
    rho(r) = 2^((n+1)/2) / sigma_max * [sigma_max^2 / 2 * lowergamma((n+1)/2, x)
             + r^2 / 4 * (uppergamma((n-1)/2, x) - uppergamma((n-1)/2, k^2 / 2))],
constant (= rho_max) from tau_max on. The quality of a hypothesis is the sum over correspondences
with r < tau_max of 1 - rho(r) / rho_max. lowergamma / uppergamma are the non-regularised incomplete
gamma functions (`gammainc` / `gammaincc` times `gamma`).

The jitted MAGSAC++ kernel interpolates q = 1 - rho / rho_max in a 4096-point table of r / tau_max
(computed once with the gamma functions; `table_size=0` evaluates them per residual instead):
~50x faster on CPU, within 1e-6 per correspondence.

Batches are padded to bucketed sizes (padding residuals are +inf and score nothing) so that pools
with different numbers of correspondences reuse a few compiled programs.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammainc, gammaincc, gammaln

from fsnet_jax.geometry.residuals import sampson

MAGSAC_K = 3.64
MAGSAC_DOF = 4
# Grid size of the tabulated MAGSAC++ quality (0 evaluates the gamma functions per residual).
MAGSAC_TABLE_SIZE = 4096


def essential_threshold(threshold_px: float, K0: np.ndarray, K1: np.ndarray) -> float:
    """A pixel threshold in normalised units: threshold_px / mean(fx0, fy0, fx1, fy1)."""
    K0 = np.asarray(K0, dtype=np.float64)
    K1 = np.asarray(K1, dtype=np.float64)
    return float(threshold_px) / float(np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]]))


def _lower_gamma(a, x):
    return gammainc(a, x) * jnp.exp(gammaln(a))


def _upper_gamma(a, x):
    return gammaincc(a, x) * jnp.exp(gammaln(a))


def magsac_loss(r: jax.Array, tau_max: float, k: float = MAGSAC_K, n: int = MAGSAC_DOF):
    """MAGSAC++ loss rho(r) (module docstring): increasing on [0, tau_max), constant after.

    Args:
      r: [...] residuals (same units as tau_max, +inf allowed); tau_max, k, n: see module.

    Returns:
      [...] losses (units tau_max).
    """
    r = jnp.asarray(r, jnp.result_type(r, jnp.float32))
    sigma = tau_max / k
    rc = jnp.minimum(r, tau_max)  # the loss is flat from tau_max on; this also tames +inf
    x = rc**2 / (2.0 * sigma**2)
    upper_k = _upper_gamma((n - 1) / 2, k**2 / 2)
    inner = sigma**2 / 2 * _lower_gamma((n + 1) / 2, x) + rc**2 / 4 * (
        _upper_gamma((n - 1) / 2, x) - upper_k
    )
    return 2.0 ** ((n + 1) / 2) / sigma * inner


@functools.lru_cache(maxsize=16)
def _quality_table(k: float, n: int, size: int) -> jax.Array:
    """Rows (q(u_i), q(u_{i+1}) - q(u_i)) of q = 1 - rho / rho_max at u = r / tau_max on [0, 1].

    rho(r) / rho_max depends on r / tau_max only (sigma_max = tau_max / k), so one table per
    (k, n) serves every threshold; it is computed once with the incomplete gamma functions.
    """
    u = jnp.linspace(0.0, 1.0, size, dtype=jnp.float32)
    q = 1.0 - magsac_loss(u, 1.0, k, n) / magsac_loss(jnp.float32(1.0), 1.0, k, n)
    q = q.at[0].set(1.0)
    return jnp.stack([q[:-1], q[1:] - q[:-1]], axis=-1)  # [size - 1, 2]


@functools.partial(jax.jit, static_argnames=("k", "n"))
def _magsac_exact_kernel(F, x0, x1, tau_max, k, n):
    r = sampson(F, x0, x1)
    rho_max = magsac_loss(jnp.asarray(tau_max, r.dtype), tau_max, k, n)
    q = 1.0 - magsac_loss(r, tau_max, k, n) / rho_max
    return jnp.sum(jnp.where(r < tau_max, q, 0.0), axis=-1)


@jax.jit
def _magsac_table_kernel(F, x0, x1, tau_max, table):
    # The incomplete gamma functions cost ~150 ns per call on CPU; a linear interpolation in a
    # fine table (error ~1e-7, below float32 noise in the sums) makes the [H, M] pass a gather.
    u = sampson(F, x0, x1) / tau_max
    inside = u < 1.0
    pos = jnp.where(inside, u, 0.0) * table.shape[0]
    i = jnp.minimum(pos.astype(jnp.int32), table.shape[0] - 1)
    row = table[i]
    q = row[..., 0] + (pos - i) * row[..., 1]
    return jnp.sum(jnp.where(inside, q, 0.0), axis=-1)


def _magsac_kernel(F, x0, x1, tau_max, k, n, table_size=MAGSAC_TABLE_SIZE):
    if table_size:
        return _magsac_table_kernel(F, x0, x1, tau_max, _quality_table(k, n, int(table_size)))
    return _magsac_exact_kernel(F, x0, x1, tau_max, k, n)


@jax.jit
def _ransac_kernel(F, x0, x1, threshold):
    return jnp.sum(sampson(F, x0, x1) < threshold, axis=-1).astype(jnp.float32)


def _bucket(n: int, minimum: int) -> int:
    """The next power of two at or above n (and minimum): few distinct compiled shapes."""
    return max(minimum, 1 << max(0, int(n - 1).bit_length()))


def _padded(F, kpts0, kpts1):
    F = np.asarray(F, dtype=np.float32).reshape(-1, 3, 3)
    kpts0 = np.asarray(kpts0, dtype=np.float32).reshape(-1, 2)
    kpts1 = np.asarray(kpts1, dtype=np.float32).reshape(-1, 2)
    if kpts0.shape != kpts1.shape:
        raise ValueError(f"kpts0 {kpts0.shape} and kpts1 {kpts1.shape} must both be [M, 2]")
    h, m = len(F), len(kpts0)
    hp, mp = _bucket(h, 8), _bucket(m, 64)
    # Zero hypotheses and NaN points both give +inf residuals, which no score counts.
    Fp = np.zeros((hp, 3, 3), np.float32)
    Fp[:h] = F
    x0 = np.full((mp, 2), np.nan, np.float32)
    x1 = np.full((mp, 2), np.nan, np.float32)
    x0[:m], x1[:m] = kpts0, kpts1
    return Fp, x0, x1, h


def ransac_scores(F, kpts0, kpts1, threshold_px: float = 1.0) -> np.ndarray:
    """RANSAC score: the number of correspondences with Sampson distance below the threshold.

    Args:
      F: [H, 3, 3] hypotheses; kpts0, kpts1: [M, 2] coordinates (pixels, or normalised for E).
      threshold_px: inlier threshold in the coordinates' units (pixels; use
        `essential_threshold` for E).

    Returns:
      [H] float32 inlier counts.
    """
    Fp, x0, x1, h = _padded(F, kpts0, kpts1)
    return np.asarray(_ransac_kernel(Fp, x0, x1, np.float32(threshold_px)))[:h]


def magsac_scores(
    F,
    kpts0,
    kpts1,
    tau_max: float = 3.0,
    k: float = MAGSAC_K,
    n: int = MAGSAC_DOF,
    table_size: int = MAGSAC_TABLE_SIZE,
) -> np.ndarray:
    """MAGSAC++ quality per hypothesis (module docstring), higher is better.

    Args:
      F: [H, 3, 3] hypotheses; kpts0, kpts1: [M, 2] coordinates (pixels, or normalised for E).
      tau_max: the largest inlier threshold (pixels; `essential_threshold` for E);
        sigma_max = tau_max / k.
      k: quantile factor (3.64 for 4 DoF); n: degrees of freedom (4).
      table_size: evaluate the loss on this many grid points in [0, tau_max] and interpolate
        linearly (0: evaluate the incomplete gamma functions for every residual).

    Returns:
      [H] float32 qualities in [0, M].
    """
    Fp, x0, x1, h = _padded(F, kpts0, kpts1)
    scores = _magsac_kernel(
        Fp, x0, x1, np.float32(tau_max), float(k), int(n), table_size=int(table_size)
    )
    return np.asarray(scores)[:h]


def inlier_mask(F, kpts0, kpts1, threshold_px: float = 1.0) -> np.ndarray:
    """Correspondences whose Sampson distance to one hypothesis is below the threshold.

    Args:
      F: [3, 3] hypothesis (typically the best-scoring one); kpts0, kpts1: [M, 2] coordinates.
      threshold_px: threshold in the coordinates' units.

    Returns:
      [M] bool.
    """
    Fp, x0, x1, _ = _padded(np.asarray(F).reshape(1, 3, 3), kpts0, kpts1)
    m = len(np.asarray(kpts0).reshape(-1, 2))
    r = np.asarray(sampson(Fp[:1], x0, x1))[0, :m]
    return r < threshold_px

"""MAGSAC++ quality of hypothesis batches for the estimator's loop (jitted JAX, float32).

The same quantity as `geometry.robust_scoring.magsac_scores` (sum over correspondences of
1 - rho(r) / rho_max, pixel Sampson r, interpolated in a table of r / tau_max). The table here is
computed with SciPy's incomplete gamma functions from the closed form documented in
`geometry.robust_scoring` (a test pins it to `robust_scoring.magsac_loss` / `magsac_weight`):
building it with the JAX functions costs 9 s of compilation (jitted) or 18 s (eager) on this CPU,
measured, which a one-pair command line would pay at every run. Shapes are padded to powers of
two so that a pair compiles few programs.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import gamma, gammainc, gammaincc

from fsnet_jax.geometry.residuals import sampson
from fsnet_jax.geometry.robust_scoring import MAGSAC_DOF, MAGSAC_K

TABLE_SIZE = 4096


@functools.lru_cache(maxsize=2)
def quality_tables(k: float = MAGSAC_K, n: int = MAGSAC_DOF) -> tuple[np.ndarray, np.ndarray]:
    """(q, w) on u = r / tau_max in [0, 1] (float64, [TABLE_SIZE] each).

    q = 1 - rho / rho_max (the MAGSAC++ quality per correspondence), w = the IRLS weight times
    tau_max; both 0 at u = 1 and beyond. Formulas: `geometry.robust_scoring`'s module docstring
    with tau_max = 1, sigma = 1 / k.
    """
    u = np.linspace(0.0, 1.0, TABLE_SIZE)
    sigma = 1.0 / k
    x = u**2 / (2.0 * sigma**2)
    a_lo, a_up = (n + 1) / 2, (n - 1) / 2
    upper_k = gammaincc(a_up, k**2 / 2) * gamma(a_up)
    upper = gammaincc(a_up, x) * gamma(a_up)
    lower = gammainc(a_lo, x) * gamma(a_lo)
    c = 2.0 ** ((n + 1) / 2) / sigma
    rho = c * (sigma**2 / 2 * lower + u**2 / 4 * (upper - upper_k))
    q = 1.0 - rho / rho[-1]
    w = np.maximum(c * 0.5 * (upper - upper_k), 0.0)
    q[-1] = w[-1] = 0.0
    return q, w


@jax.jit
def _quality_kernel(F, x0, x1, tau, table):
    u = sampson(F, x0, x1) / tau
    inside = u < 1.0
    pos = jnp.where(inside, u, 0.0) * (table.shape[0] - 1)
    i = jnp.minimum(pos.astype(jnp.int32), table.shape[0] - 2)
    q = table[i] + (pos - i) * (table[i + 1] - table[i])
    return jnp.sum(jnp.where(inside, q, 0.0), axis=-1)


def _bucket(n: int, minimum: int) -> int:
    return max(minimum, 1 << max(0, int(n - 1).bit_length()))


class BatchScorer:
    """MAGSAC++ qualities of [H, 3, 3] pixel fundamental matrices against one pair's matches."""

    def __init__(self, kpts0: np.ndarray, kpts1: np.ndarray, tau_px: float):
        m = len(kpts0)
        mp = _bucket(m, 64)
        # NaN padding gives +inf residuals, which score nothing.
        self.x0 = np.full((mp, 2), np.nan, np.float32)
        self.x1 = np.full((mp, 2), np.nan, np.float32)
        self.x0[:m], self.x1[:m] = kpts0, kpts1
        self.tau = np.float32(tau_px)
        self.table = jnp.asarray(quality_tables()[0], jnp.float32)

    def __call__(self, F: np.ndarray) -> np.ndarray:
        h = len(F)
        Fp = np.zeros((_bucket(h, 64), 3, 3), np.float32)
        # Unit norm first: pixel F entries span many orders of magnitude.
        Fp[:h] = F / np.linalg.norm(F.reshape(h, 9), axis=1)[:, None, None]
        return np.asarray(_quality_kernel(Fp, self.x0, self.x1, self.tau, self.table))[:h]

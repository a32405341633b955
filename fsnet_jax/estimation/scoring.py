"""MAGSAC++ quality of hypothesis batches for the estimator's loop (jitted JAX, float32).

The same quantity as `geometry.robust_scoring.magsac_scores` (sum over correspondences of
1 - rho(r) / rho_max, pixel Sampson r, interpolated in a table of r / tau_max), with the table
built by one jitted call of `robust_scoring.magsac_loss` instead of eagerly: the eager build
compiles every incomplete-gamma op separately (18 s on this CPU at the first call, measured),
which a one-pair command line would pay each time. Shapes are padded to powers of two so that
a pair compiles few programs.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from fsnet_jax.geometry.residuals import sampson
from fsnet_jax.geometry.robust_scoring import MAGSAC_DOF, MAGSAC_K, magsac_loss, magsac_weight

TABLE_SIZE = 4096


@functools.lru_cache(maxsize=2)
def quality_tables() -> tuple[np.ndarray, np.ndarray]:
    """(q, w) on u = r / tau_max in [0, 1]: q = 1 - rho / rho_max, w = IRLS weight * tau_max."""
    u = jnp.linspace(0.0, 1.0, TABLE_SIZE, dtype=jnp.float32)

    @jax.jit
    def tables(u):
        q = 1.0 - magsac_loss(u, 1.0, MAGSAC_K, MAGSAC_DOF) / magsac_loss(
            jnp.float32(1.0), 1.0, MAGSAC_K, MAGSAC_DOF)
        return q.at[0].set(1.0), magsac_weight(u, 1.0, MAGSAC_K, MAGSAC_DOF)

    q, w = tables(u)
    q = np.asarray(q, np.float64)
    w = np.asarray(w, np.float64)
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

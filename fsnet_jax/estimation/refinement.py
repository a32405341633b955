"""Robust refinement over all correspondences: MAGSAC++-weighted Levenberg-Marquardt (NumPy).

Both the local optimisation of the loop (sigma-consensus++ style: a few IRLS steps with
MAGSAC++ weights) and the final refinement minimise the MAGSAC++ loss of the pixel Sampson
distances of *all* correspondences, so the inlier set is re-estimated at every step rather than
fixed by one threshold. Each Levenberg-Marquardt step solves the normal equations of the
weighted residuals sqrt(w(r)) r with w the MAGSAC++ IRLS weight (`geometry.robust_scoring`), and
is kept only when the MAGSAC++ loss decreases.

Parametrisations (as `geometry.refinement`, on the manifold):
- E = U Rot(a) diag(1, 1, 0) (V Rot(b1, b2, 0))^T: 5 parameters; residuals through
  K1^-T E K0^-1 in pixels.
- F = U Rot(a) diag(1, s, 0) (V Rot(b))^T: 7 parameters.

The MAGSAC++ loss and weight are tabulated once on r / tau_max in [0, 1] from the JAX
implementations in `geometry.robust_scoring` (`estimation.scoring.quality_tables`).
"""

from __future__ import annotations

import numba
import numpy as np

from fsnet_jax.estimation.scoring import TABLE_SIZE, quality_tables, sampson_terms, table_at
from fsnet_jax.geometry.refinement import svd_rotations

_GRID = np.linspace(0.0, 1.0, TABLE_SIZE)
# LM stops once a step lowers the MAGSAC++ loss by less than this fraction (IRLS converges
# linearly; later steps move the model by far less than the noise).
REL_TOL = 1e-5


def magsac_loss_np(r: np.ndarray, tau_max: float) -> np.ndarray:
    """MAGSAC++ loss rho(r) / rho_max in [0, 1] (1 from tau_max on, and for non-finite r)."""
    u = np.abs(r) / tau_max
    u = np.where(np.isfinite(u), np.minimum(u, 1.0), 1.0)
    return 1.0 - np.interp(u, _GRID, quality_tables()[0])


def magsac_weight_np(r: np.ndarray, tau_max: float) -> np.ndarray:
    """MAGSAC++ IRLS weight (times tau_max; 0 from tau_max on and for non-finite r)."""
    u = np.abs(r) / tau_max
    u = np.where(np.isfinite(u), np.minimum(u, 1.0), 1.0)
    return np.interp(u, _GRID, quality_tables()[1])


def homogeneous(x: np.ndarray) -> np.ndarray:
    """[M, 2] -> [M, 3] with a column of ones."""
    return np.concatenate([x, np.ones((len(x), 1))], axis=1)


def sampson_signed_batch(F: np.ndarray, x0h: np.ndarray, x1h: np.ndarray) -> np.ndarray:
    """Signed Sampson distances of [P, 3, 3] models to [M, 3] homogeneous points: [P, M]."""
    # Broadcast multiply-adds over [P, M]: several times faster than einsum for 3-element sums.
    f = F.reshape(len(F), 9)[:, :, None]
    u0, v0 = x0h[None, :, 0], x0h[None, :, 1]
    u1, v1 = x1h[None, :, 0], x1h[None, :, 1]
    l1 = [f[:, 3 * i] * u0 + f[:, 3 * i + 1] * v0 + f[:, 3 * i + 2] for i in range(3)]
    a0 = f[:, 0] * u1 + f[:, 3] * v1 + f[:, 6]
    b0 = f[:, 1] * u1 + f[:, 4] * v1 + f[:, 7]
    c = l1[0] * u1 + l1[1] * v1 + l1[2]
    den = l1[0] ** 2 + l1[1] ** 2 + a0**2 + b0**2
    with np.errstate(invalid="ignore", divide="ignore"):
        return c / np.sqrt(np.maximum(den, 1e-300))


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotations exp([w]_x) for [P, 3] vectors: [P, 3, 3]."""
    theta = np.linalg.norm(w, axis=-1)
    W = np.zeros(w.shape[:-1] + (3, 3))
    W[..., 0, 1], W[..., 0, 2], W[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    W = W - np.swapaxes(W, -1, -2)
    small = theta < 1e-12
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(th) / th)[..., None, None]
    b = np.where(small, 0.5, (1.0 - np.cos(th)) / th**2)[..., None, None]
    return np.eye(3) + a * W + b * (W @ W)


class _Manifold:
    """A chart around a start model: parameters p -> [P, 3, 3] pixel-space fundamental matrices."""

    def __init__(self, model: np.ndarray, kind: str, K0: np.ndarray | None, K1: np.ndarray | None):
        self.kind = kind
        U, d, V = svd_rotations(model)
        self.U, self.V = U, V
        if kind == "E":
            self.dim = 5
            self.p0 = np.zeros(5)
            self.A1 = np.linalg.inv(K1).T
            self.A0 = np.linalg.inv(K0)
        else:
            self.dim = 7
            self.p0 = np.r_[np.zeros(6), d[1] / d[0] if d[0] > 0 else 1.0]

    def model(self, p: np.ndarray) -> np.ndarray:
        """[P, dim] -> [P, 3, 3] models (E normalised or F), unit Frobenius norm."""
        P = len(p)
        D = np.zeros((P, 3, 3))
        D[:, 0, 0] = 1.0
        if self.kind == "E":
            D[:, 1, 1] = 1.0
            b = np.concatenate([p[:, 3:5], np.zeros((P, 1))], axis=1)
        else:
            D[:, 1, 1] = p[:, 6]
            b = p[:, 3:6]
        M = self.U @ _rodrigues(p[:, :3]) @ D @ np.swapaxes(self.V @ _rodrigues(b), 1, 2)
        return M / np.linalg.norm(M.reshape(P, 9), axis=1)[:, None, None]

    def pixel(self, M: np.ndarray) -> np.ndarray:
        return self.A1 @ M @ self.A0 if self.kind == "E" else M


@numba.njit(cache=True, nogil=True, inline="always")
def _rodrigues_into(w0, w1, w2, R):  # pragma: no cover - compiled
    """R = exp([w]_x) (`_rodrigues` for one vector, written into the [3, 3] array R)."""
    theta = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if theta < 1e-12:
        a, b = 1.0, 0.5
    else:
        a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / (theta * theta)
    W = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    WW = W @ W
    for i in range(3):
        for j in range(3):
            R[i, j] = a * W[i, j] + b * WW[i, j] + (1.0 if i == j else 0.0)


@numba.njit(cache=True, nogil=True)
def _chart_residuals(U, V, A1, A0, is_e, params, x0h, x1h, out):  # pragma: no cover - compiled
    """out[p] = signed pixel Sampson distances of the chart's model at params[p] ([P, M]).

    The same model as `_Manifold.model` followed by `_Manifold.pixel` and
    `sampson_signed_batch` (the Sampson distance does not depend on the model's scale, so the
    normalisation is skipped), in one compiled pass.
    """
    R1 = np.empty((3, 3))
    R2 = np.empty((3, 3))
    for p in range(params.shape[0]):
        _rodrigues_into(params[p, 0], params[p, 1], params[p, 2], R1)
        if is_e:
            _rodrigues_into(params[p, 3], params[p, 4], 0.0, R2)
            s = 1.0
        else:
            _rodrigues_into(params[p, 3], params[p, 4], params[p, 5], R2)
            s = params[p, 6]
        L = U @ R1
        Rv = V @ R2
        M = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                M[i, j] = L[i, 0] * Rv[j, 0] + s * L[i, 1] * Rv[j, 1]
        F = A1 @ M @ A0 if is_e else M
        f = (F[0, 0], F[0, 1], F[0, 2], F[1, 0], F[1, 1], F[1, 2], F[2, 0], F[2, 1], F[2, 2])
        for m in range(x0h.shape[0]):
            c, den = sampson_terms(f, x0h[m, 0], x0h[m, 1], x1h[m, 0], x1h[m, 1])
            out[p, m] = c / np.sqrt(max(den, 1e-300))


@numba.njit(cache=True, nogil=True)
def _magsac_cost(r, inv_tau, q_table):  # pragma: no cover - compiled
    """sum(magsac_loss_np(r, tau_max)) over [M] residuals (non-finite ones count 1)."""
    total = 0.0
    for m in range(r.shape[0]):
        u = abs(r[m]) * inv_tau
        total += 1.0 - table_at(q_table, u) if u < 1.0 else 1.0
    return total


@numba.njit(cache=True, nogil=True)
def _normal_equations(r, rp, h, inv_tau, w_table, JtJ, g):  # pragma: no cover - compiled
    """J^T W J and J^T W r of the MAGSAC++-weighted residuals, J by forward differences.

    r: [M] residuals at p; rp: [dim, M] at p + h e_k. Correspondences with weight 0 (beyond
    tau_max or non-finite) are left out. Returns how many had a positive weight.
    """
    dim = rp.shape[0]
    JtJ[:] = 0.0
    g[:] = 0.0
    J = np.empty(dim)
    active = 0
    for m in range(r.shape[0]):
        u = abs(r[m]) * inv_tau
        if not u < 1.0:
            continue
        w = table_at(w_table, u)
        if w <= 0.0:
            continue
        active += 1
        for k in range(dim):
            J[k] = (rp[k, m] - r[m]) / h
        for k in range(dim):
            g[k] += w * J[k] * r[m]
            for j in range(dim):
                JtJ[k, j] += w * J[k] * J[j]
    return active


def robust_lm(
    model: np.ndarray,
    x0h: np.ndarray,
    x1h: np.ndarray,
    kind: str,
    tau_px: float,
    K0: np.ndarray | None = None,
    K1: np.ndarray | None = None,
    iterations: int = 20,
    rel_tol: float = REL_TOL,
) -> tuple[np.ndarray, int]:
    """MAGSAC++-weighted Levenberg-Marquardt (IRLS) over every correspondence.

    Args:
      model: [3, 3] start: E (normalised, kind "E") or F in pixels (kind "F").
      x0h, x1h: [M, 3] homogeneous pixel coordinates of all correspondences.
      kind: "E" or "F"; tau_px: MAGSAC++ tau_max in pixels.
      K0, K1: [3, 3] intrinsics (kind "E").
      iterations: the most LM steps.
      rel_tol: stop once a step lowers the loss by less than this fraction.

    Returns:
      The refined model ([3, 3], same kind, unit Frobenius norm) and the number of accepted steps.
    """
    chart = _Manifold(np.asarray(model, np.float64), kind, K0, K1)
    p = chart.p0.copy()
    h = 1e-6
    steps = np.eye(chart.dim) * h
    # The residuals, loss and normal equations in compiled kernels: the NumPy chain's per-call
    # overhead was most of each step (measured: 2.6 ms per F step on 200 correspondences).
    is_e = kind == "E"
    A1 = np.ascontiguousarray(chart.A1 if is_e else np.eye(3))
    A0 = np.ascontiguousarray(chart.A0 if is_e else np.eye(3))
    U, V = np.ascontiguousarray(chart.U), np.ascontiguousarray(chart.V)
    x0c, x1c = np.ascontiguousarray(x0h, np.float64), np.ascontiguousarray(x1h, np.float64)
    q_table, w_table = (np.ascontiguousarray(t, np.float64) for t in quality_tables())
    inv_tau = 1.0 / float(tau_px)

    def residuals(params: np.ndarray) -> np.ndarray:
        out = np.empty((len(params), len(x0c)))
        _chart_residuals(U, V, A1, A0, is_e, np.ascontiguousarray(params, np.float64), x0c,
                         x1c, out)
        return out

    r = residuals(p[None])[0]
    cost = _magsac_cost(r, inv_tau, q_table)
    lam = 1e-3
    accepted = 0
    JtJ = np.empty((chart.dim, chart.dim))
    g = np.empty(chart.dim)
    for _ in range(iterations):
        rp = residuals(p[None] + steps)  # forward differences, [dim, M]
        if _normal_equations(r, rp, h, inv_tau, w_table, JtJ, g) < chart.dim:
            break
        improved = False
        for _ in range(6):
            try:
                delta = -np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ) + 1e-12), g)
            except np.linalg.LinAlgError:
                break
            r_new = residuals((p + delta)[None])[0]
            cost_new = _magsac_cost(r_new, inv_tau, q_table)
            if cost_new < cost:
                p, r, improved = p + delta, r_new, True
                small = cost - cost_new < rel_tol * max(cost, 1e-12)
                cost = cost_new
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
        if not improved:
            break
        accepted += 1
        if small:
            break
    return chart.model(p[None])[0], accepted

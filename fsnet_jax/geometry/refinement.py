"""Refinement of a two-view model: two algorithms, chosen by `refine(..., method=)` (float64).

- "inliers" (`refine_fundamental`, `refine_essential`; `selection.select`'s): on a fixed inlier
  set, least squares first (the normalised 8-point algorithm; for E on normalised coordinates,
  projected onto the essential manifold), then Levenberg-Marquardt (SciPy) on the Sampson error.
- "magsac" (`robust_lm`; the estimator's local optimisation and final polish): MAGSAC++-weighted
  Levenberg-Marquardt over *all* correspondences (sigma-consensus++ style), so the inlier set is
  re-estimated at every step rather than fixed by one threshold. Each step solves the normal
  equations of the weighted residuals sqrt(w(r)) r with w the MAGSAC++ IRLS weight
  (`geometry.magsac`) and is kept only when the MAGSAC++ loss decreases; residuals, loss and
  normal equations run in compiled kernels.

Both keep the model on its manifold (`rodrigues` is the rotation of a rotation vector):
- F = U Rot(a) diag(1, s, 0) (V Rot(b))^T: rank 2, 7 parameters (a, b in R^3, s).
- E = U Rot(a) diag(1, 1, 0) (V Rot(b'))^T with b' = (b1, b2, 0): 5 parameters; the residuals of
  E are Sampson distances in pixels (through K1^-T E K0^-1) when intrinsics are given, so both
  kinds minimise the same image-space error.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.optimize import least_squares

from fsnet_jax.geometry.magsac import quality_tables, sampson_terms, table_at
from fsnet_jax.geometry.minimal_solvers import epipolar_design_matrix, hartley_normalization
from fsnet_jax.geometry.two_view import normalize_points, sampson_signed

# The "magsac" LM stops once a step lowers the MAGSAC++ loss by less than this fraction (IRLS
# converges linearly; later steps move the model by far less than the noise).
REL_TOL = 1e-5
METHODS = ("inliers", "magsac")


def eight_point(x0: np.ndarray, x1: np.ndarray) -> np.ndarray | None:
    """Least-squares fundamental matrix (normalised 8-point), rank 2 enforced.

    Args:
      x0, x1: [M, 2] coordinates (M >= 8; pixels or normalised).

    Returns:
      [3, 3] F with unit Frobenius norm, or None for fewer than 8 finite points or a
      degenerate set.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    x1 = np.asarray(x1, dtype=np.float64)
    ok = np.all(np.isfinite(x0), axis=1) & np.all(np.isfinite(x1), axis=1)
    x0, x1 = x0[ok], x1[ok]
    if len(x0) < 8:
        return None
    T0 = hartley_normalization(x0)
    T1 = hartley_normalization(x1)
    if T0 is None or T1 is None:
        return None
    A = epipolar_design_matrix(x0 @ T0[:2, :2].T + T0[:2, 2], x1 @ T1[:2, :2].T + T1[:2, 2])
    _, s, Vt = np.linalg.svd(A, full_matrices=True)
    if s[min(7, len(s) - 1)] < 1e-10 * s[0]:
        return None
    U, d, Wt = np.linalg.svd(Vt[-1].reshape(3, 3))
    Fn = U @ np.diag([d[0], d[1], 0.0]) @ Wt
    F = T1.T @ Fn @ T0
    n = np.linalg.norm(F)
    return F / n if np.isfinite(n) and n > 0 else None


def project_to_essential(E: np.ndarray) -> np.ndarray:
    """The nearest essential matrix (singular values (1, 1, 0)), unit-scaled ([3, 3])."""
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt / np.sqrt(2.0)


@numba.njit(cache=True, nogil=True, inline="always")
def _rodrigues_into(w0, w1, w2, R):  # pragma: no cover - compiled
    """R = exp([w]_x) for one rotation vector (w0, w1, w2), written into the [3, 3] array R."""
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
def _rodrigues_kernel(w, out):  # pragma: no cover - compiled
    for p in range(w.shape[0]):
        _rodrigues_into(w[p, 0], w[p, 1], w[p, 2], out[p])


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotations exp([w]_x) of rotation vectors (radians).

    Args:
      w: [..., 3] rotation vectors.

    Returns:
      [..., 3, 3] rotation matrices (float64).
    """
    w = np.asarray(w, np.float64)
    flat = np.ascontiguousarray(w.reshape(-1, 3))
    out = np.empty((len(flat), 3, 3))
    _rodrigues_kernel(flat, out)
    return out.reshape(w.shape[:-1] + (3, 3))


def svd_rotations(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SVD M = U diag(d) V^T of a [3, 3] matrix with U and V proper rotations (det +1)."""
    U, d, Vt = np.linalg.svd(M)
    # Proper rotations; the discarded third singular direction makes the sign flips harmless.
    if np.linalg.det(U) < 0:
        U[:, 2] *= -1
    if np.linalg.det(Vt) < 0:
        Vt[2] *= -1
    return U, d, Vt.T


def _levenberg_marquardt(residual_fn, p0: np.ndarray, max_iter: int) -> np.ndarray:
    try:
        result = least_squares(residual_fn, p0, method="lm", max_nfev=max_iter * (len(p0) + 1))
    except (ValueError, np.linalg.LinAlgError):
        return p0
    return result.x if np.all(np.isfinite(result.x)) else p0


def lm_fundamental(
    F: np.ndarray, x0: np.ndarray, x1: np.ndarray, max_iter: int = 50
) -> np.ndarray:
    """Levenberg-Marquardt on the Sampson error over rank-2 matrices.

    Args:
      F: [3, 3] start; x0, x1: [M, 2] inlier pixel coordinates (M >= 7 to be determined).
      max_iter: LM iteration budget.

    Returns:
      [3, 3] refined F, unit Frobenius norm (the normalised start when the problem is
      underdetermined).

    Raises:
      ValueError for a start that is zero or not finite (it has no unit-norm version).
    """
    F = np.asarray(F, dtype=np.float64)
    norm = np.linalg.norm(F)
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"lm_fundamental: the start F must be finite and non-zero, got {F}")
    F = F / norm
    if len(x0) < 7:
        return F
    U, d, V = svd_rotations(F)
    s0 = d[1] / d[0]

    def model(p):
        return U @ rodrigues(p[:3]) @ np.diag([1.0, p[6], 0.0]) @ (V @ rodrigues(p[3:6])).T

    p = _levenberg_marquardt(
        lambda p: sampson_signed(model(p), x0, x1), np.r_[np.zeros(6), s0], max_iter
    )
    Fr = model(p)
    return Fr / np.linalg.norm(Fr)


def lm_essential(
    E: np.ndarray,
    x0: np.ndarray,
    x1: np.ndarray,
    K0: np.ndarray | None = None,
    K1: np.ndarray | None = None,
    max_iter: int = 50,
) -> np.ndarray:
    """Levenberg-Marquardt on the Sampson error over essential matrices.

    Args:
      E: [3, 3] start (projected onto the manifold first).
      x0, x1: [M, 2] inliers: pixel coordinates when K0, K1 are given (residuals in pixels),
        otherwise normalised coordinates.
      K0, K1: optional [3, 3] intrinsics.
      max_iter: LM iteration budget.

    Returns:
      [3, 3] refined E on the essential manifold, unit Frobenius norm.
    """
    E = project_to_essential(np.asarray(E, dtype=np.float64))
    if len(x0) < 5:
        return E / np.linalg.norm(E)
    U, _, V = svd_rotations(E)
    D = np.diag([1.0, 1.0, 0.0])
    if K0 is not None and K1 is not None:
        A1, A0 = np.linalg.inv(np.asarray(K1, float)).T, np.linalg.inv(np.asarray(K0, float))
    else:
        A1 = A0 = np.eye(3)

    def model(p):
        return U @ rodrigues(p[:3]) @ D @ (V @ rodrigues(np.r_[p[3:5], 0.0])).T

    p = _levenberg_marquardt(
        lambda p: sampson_signed(A1 @ model(p) @ A0, x0, x1), np.zeros(5), max_iter
    )
    Er = model(p)
    return Er / np.linalg.norm(Er)


def _better_start(hypothesis, lsq, x0, x1, K0, K1) -> np.ndarray:
    """The least-squares fit unless the hypothesis already explains the inliers better.

    An 8-point fit on a slightly contaminated inlier set can start LM further away than the
    hypothesis that defined the set; the Sampson cost decides.
    """
    if lsq is None:
        return hypothesis
    if K0 is None:
        def cost(M):
            return float(np.sum(sampson_signed(M, x0, x1) ** 2))
    else:
        A1, A0 = np.linalg.inv(np.asarray(K1, float)).T, np.linalg.inv(np.asarray(K0, float))

        def cost(M):
            return float(np.sum(sampson_signed(A1 @ M @ A0, x0, x1) ** 2))
    return lsq if cost(lsq) <= cost(hypothesis) else hypothesis


def refine_fundamental(F: np.ndarray, kpts0: np.ndarray, kpts1: np.ndarray) -> np.ndarray:
    """8-point least squares on the inliers, then LM on the Sampson error.

    Args:
      F: [3, 3] selected hypothesis (pixels); kpts0, kpts1: [M, 2] its inliers, pixels.

    Returns:
      [3, 3] refined F, unit Frobenius norm; the (normalised) input when the inliers cannot
      determine a model.
    """
    F = np.asarray(F, dtype=np.float64)
    x0 = np.asarray(kpts0, dtype=np.float64).reshape(-1, 2)
    x1 = np.asarray(kpts1, dtype=np.float64).reshape(-1, 2)
    ok = np.all(np.isfinite(x0), axis=1) & np.all(np.isfinite(x1), axis=1)
    x0, x1 = x0[ok], x1[ok]
    start = _better_start(F / np.linalg.norm(F), eight_point(x0, x1), x0, x1, None, None)
    return lm_fundamental(start, x0, x1)


def refine_essential(
    E: np.ndarray,
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
) -> np.ndarray:
    """8-point least squares on normalised inliers, projected to E, then LM (pixel Sampson).

    Args:
      E: [3, 3] selected hypothesis; kpts0, kpts1: [M, 2] its inliers, pixels.
      K0, K1: [3, 3] intrinsics.

    Returns:
      [3, 3] refined E on the essential manifold, unit Frobenius norm.
    """
    x0 = np.asarray(kpts0, dtype=np.float64).reshape(-1, 2)
    x1 = np.asarray(kpts1, dtype=np.float64).reshape(-1, 2)
    ok = np.all(np.isfinite(x0), axis=1) & np.all(np.isfinite(x1), axis=1)
    x0, x1 = x0[ok], x1[ok]
    lsq = eight_point(normalize_points(x0, K0), normalize_points(x1, K1))
    start = _better_start(
        project_to_essential(np.asarray(E, np.float64)),
        None if lsq is None else project_to_essential(lsq),
        x0, x1, K0, K1,
    )
    return lm_essential(start, x0, x1, K0, K1)


# ------------------------------------------------------------------------------------------------
# MAGSAC++-weighted Levenberg-Marquardt over all correspondences ("magsac")


def homogeneous(x: np.ndarray) -> np.ndarray:
    """[M, 2] -> [M, 3] with a column of ones."""
    return np.concatenate([x, np.ones((len(x), 1))], axis=1)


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
        M = self.U @ rodrigues(p[:, :3]) @ D @ np.swapaxes(self.V @ rodrigues(b), 1, 2)
        return M / np.linalg.norm(M.reshape(P, 9), axis=1)[:, None, None]

    def pixel(self, M: np.ndarray) -> np.ndarray:
        return self.A1 @ M @ self.A0 if self.kind == "E" else M


@numba.njit(cache=True, nogil=True)
def _chart_residuals(U, V, A1, A0, is_e, params, x0h, x1h, out):  # pragma: no cover - compiled
    """out[p] = signed pixel Sampson distances of the chart's model at params[p] ([P, M]).

    The same model as `_Manifold.model` followed by `_Manifold.pixel` and
    `two_view.sampson_signed` (the Sampson distance does not depend on the model's scale, so the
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
    """sum(magsac.normalized_loss(r, tau_max)) over [M] residuals (non-finite ones count 1)."""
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


def refine(model: np.ndarray, kpts0: np.ndarray, kpts1: np.ndarray, kind: str,
           K0: np.ndarray | None = None, K1: np.ndarray | None = None, method: str = "inliers",
           tau_px: float = 3.0) -> np.ndarray:
    """Refines a model with one of the two algorithms (module docstring).

    Args:
      model: [3, 3] start: E (normalised coordinates, kind "E") or F in pixels (kind "F").
      kpts0, kpts1: [M, 2] pixels: the model's inliers for "inliers", all correspondences for
        "magsac".
      kind: "E" (needs K0, K1) or "F".
      K0, K1: [3, 3] intrinsics, pixels.
      method: "inliers" (8-point + LM on the Sampson error) or "magsac" (MAGSAC++-weighted LM,
        `robust_lm` with its defaults).
      tau_px: "magsac": MAGSAC++ tau_max, pixels.

    Returns:
      [3, 3] refined model of the same kind, unit Frobenius norm.
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if kind not in ("E", "F"):
        raise ValueError(f"kind: expected 'E' or 'F', got {kind!r}")
    if kind == "E" and (K0 is None or K1 is None):
        raise ValueError("kind 'E' needs the intrinsics K0 and K1")
    if method == "magsac":
        x0 = homogeneous(np.asarray(kpts0, np.float64).reshape(-1, 2))
        x1 = homogeneous(np.asarray(kpts1, np.float64).reshape(-1, 2))
        return robust_lm(model, x0, x1, kind, tau_px, K0, K1)[0]
    if kind == "E":
        return refine_essential(model, kpts0, kpts1, K0, K1)
    return refine_fundamental(model, kpts0, kpts1)

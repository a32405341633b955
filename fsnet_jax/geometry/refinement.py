"""Refinement of a selected hypothesis on its inliers (NumPy / SciPy, float64).

Least squares first (the normalised 8-point algorithm; for E on normalised coordinates, projected
onto the essential manifold), then Levenberg-Marquardt on the Sampson error. Both parametrisations
keep the model on its manifold during LM:
- F = U Rot(a) diag(1, s, 0) (V Rot(b))^T: rank 2, 7 parameters (a, b in R^3, s).
- E = U Rot(a) diag(1, 1, 0) (V Rot(b'))^T with b' = (b1, b2, 0): 5 parameters; the residuals of
  E are Sampson distances in pixels (through K1^-T E K0^-1) when intrinsics are given, so both
  kinds minimise the same image-space error.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from fsnet_jax.geometry.minimal_solvers import (
    epipolar_design_matrix,
    hartley_normalization,
)
from fsnet_jax.geometry.two_view import normalize_points, sampson_signed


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


def _rot(w: np.ndarray) -> np.ndarray:
    """The rotation exp([w]_x) of a rotation vector w [3]: [3, 3]."""
    return Rotation.from_rotvec(w).as_matrix()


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
        return U @ _rot(p[:3]) @ np.diag([1.0, p[6], 0.0]) @ (V @ _rot(p[3:6])).T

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
        return U @ _rot(p[:3]) @ D @ (V @ _rot(np.r_[p[3:5], 0.0])).T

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

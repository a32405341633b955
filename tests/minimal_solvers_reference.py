"""Reference minimal solvers for the tests: per-sample 7-point F (NumPy) and 5-point E (OpenCV).

Independent of the package's numba solvers (`fsnet_jax.geometry.minimal_solvers`): an SVD null
space and `numpy.roots` for the 7-point cubic, OpenCV's polynomial solver for the 5-point one.

Both take one minimal sample and return every real solution, stacked [k, 3, 3], each scaled to unit
Frobenius norm with its largest-magnitude entry positive (so equal models compare equal). A
degenerate sample (non-finite, repeated, collinear or, for F, coplanar points, or an ill-posed
polynomial) returns an empty [0, 3, 3] array; these functions never raise on bad samples.
Convention: x1^T F x0 = 0 (and x1n^T E x0n = 0).
"""

from __future__ import annotations

import cv2
import numpy as np

from fsnet_jax.geometry.minimal_solvers import epipolar_design_matrix, hartley_normalization

# Relative smallest singular value below which a sample's constraint matrix counts as rank
# deficient: exact degeneracies land at ~1e-16, real noisy samples far above.
_RANK_TOL = 1e-10
EMPTY = np.zeros((0, 3, 3))


def _canonical(models: np.ndarray) -> np.ndarray:
    """Unit Frobenius norm, largest-magnitude entry positive; drops non-finite models."""
    if len(models) == 0:
        return EMPTY.copy()
    flat = models.reshape(len(models), 9)
    norm = np.linalg.norm(flat, axis=1)
    ok = np.isfinite(norm) & (norm > 0)
    flat = flat[ok] / norm[ok, None]
    sign = np.sign(flat[np.arange(len(flat)), np.argmax(np.abs(flat), axis=1)])
    return (flat * sign[:, None]).reshape(-1, 3, 3)


def _normalized_design(x0, x1, n: int):
    """(x0, x1, T0, T1, A) of an [n, 2] sample: Hartley transforms and the normalised epipolar
    design matrix; None for a sample that is not [n, 2], not finite or all one point."""
    x0 = np.asarray(x0, dtype=np.float64)
    x1 = np.asarray(x1, dtype=np.float64)
    if x0.shape != (n, 2) or x1.shape != (n, 2) or not np.all(np.isfinite(x0 + x1)):
        return None
    T0, T1 = hartley_normalization(x0), hartley_normalization(x1)
    if T0 is None or T1 is None:
        return None
    A = epipolar_design_matrix(x0 @ T0[:2, :2].T + T0[:2, 2], x1 @ T1[:2, :2].T + T1[:2, 2])
    return x0, x1, T0, T1, A


def seven_point(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Fundamental matrices through seven correspondences (Hartley-normalised 7-point algorithm).

    The two-dimensional null space {F1, F2} of the constraints is intersected with det(F) = 0, a
    cubic in lambda for F = lambda F1 + (1 - lambda) F2; each real root is one solution.

    Args:
      x0, x1: [7, 2] pixel coordinates in views 0 and 1.

    Returns:
      [k, 3, 3] fundamental matrices for pixel coordinates, k in 0..3 (0: degenerate sample).
    """
    sample = _normalized_design(x0, x1, 7)
    if sample is None:
        return EMPTY.copy()
    x0, x1, T0, T1, A = sample
    _, s, Vt = np.linalg.svd(A, full_matrices=True)
    # Rank < 7 means a null space of dimension > 2: coplanar points (a homography), collinear or
    # repeated points. The pencil is then not a finite set of solutions.
    if s[6] < _RANK_TOL * s[0]:
        return EMPTY.copy()
    F1 = Vt[7].reshape(3, 3)
    F2 = Vt[8].reshape(3, 3)
    # det(lambda F1 + (1 - lambda) F2) is a cubic; four samples determine it exactly.
    lam = np.array([-1.0, 0.0, 1.0, 2.0])
    dets = np.linalg.det(lam[:, None, None] * F1 + (1.0 - lam)[:, None, None] * F2)
    coeffs = np.linalg.solve(np.vander(lam, 4), dets)
    if not np.all(np.isfinite(coeffs)) or np.abs(coeffs).max() == 0:
        return EMPTY.copy()
    roots = np.roots(coeffs)
    real = np.sort(roots[np.abs(roots.imag) <= 1e-8 * (1.0 + np.abs(roots.real))].real)
    if len(real) == 0:
        return EMPTY.copy()
    Fn = real[:, None, None] * F1 + (1.0 - real)[:, None, None] * F2
    F = T1.T @ Fn @ T0
    return _canonical(F)


def five_point(x0n: np.ndarray, x1n: np.ndarray) -> np.ndarray:
    """Essential matrices through five correspondences in normalised coordinates (5-point).

    Runs OpenCV's five-point solver (`cv2.findEssentialMat` on exactly five points returns every
    solution stacked) behind our own degeneracy checks; solutions that are non-finite or that do not
    satisfy the five constraints are dropped.

    Args:
      x0n, x1n: [5, 2] normalised camera coordinates (K^-1 applied) in views 0 and 1.

    Returns:
      [k, 3, 3] essential matrices, k in 0..10 (0: degenerate sample).
    """
    sample = _normalized_design(x0n, x1n, 5)
    if sample is None:
        return EMPTY.copy()
    x0n, x1n, _, _, A = sample
    s = np.linalg.svd(A, compute_uv=False)
    if s[4] < _RANK_TOL * s[0]:
        return EMPTY.copy()
    try:
        E, _ = cv2.findEssentialMat(
            x0n.reshape(-1, 1, 2), x1n.reshape(-1, 1, 2), np.eye(3),
            method=cv2.RANSAC, prob=0.99, threshold=1e-3,
        )
    except cv2.error:
        # OpenCV asserts on some ill-posed polynomials instead of returning no solution.
        return EMPTY.copy()
    if E is None or E.size == 0 or E.shape[0] % 3 or E.shape[1] != 3:
        return EMPTY.copy()
    E = _canonical(E.reshape(-1, 3, 3))
    if len(E) == 0:
        return E
    x0h = np.hstack([x0n, np.ones((5, 1))])
    x1h = np.hstack([x1n, np.ones((5, 1))])
    alg = np.abs(np.einsum("mi,kij,mj->km", x1h, E, x0h))
    scale = np.linalg.norm(x1h, axis=1) * np.linalg.norm(x0h, axis=1)
    return E[np.all(alg <= 1e-6 * scale, axis=1)]

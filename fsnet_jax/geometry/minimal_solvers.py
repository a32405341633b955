"""Minimal solvers: the 5-point essential and 7-point fundamental matrix (numba, float64).

The one implementation, for pool generation (`hypotheses.generation`) and the estimator's loop.
A whole batch [B, s, 2] of samples is solved in one compiled loop with the small dense algebra
written out (no LAPACK and no general eigen-solver: a per-sample OpenCV / NumPy solver costs
about 2 ms a call in Python and OpenCV overhead, a stacked 10x10 `numpy.linalg.eig` 200-300 us a
sample; these take tens of microseconds, BENCHMARKS.md). The per-sample OpenCV / NumPy solvers
survive as test references (`tests/minimal_solvers_reference.py`).
Models come in a padded layout: [B, k, 3, 3] with a validity mask [B, k] (k = 10 for E, 3 for F),
each sample's real solutions first.

- `five_point_batch`: Nister's 5-point algorithm (Nister 2004, with Stewenius' constraint
  form): E = x N0 + y N1 + z N2 + N3 spans the null space of the five epipolar constraints
  (Householder QR); det(E) = 0 and 2 E E^T E - tr(E E^T) E = 0 are 10 cubics in (x, y, z);
  Gauss-Jordan elimination of the 10 monomials {x^3, y^3, x^2 y, x y^2, x^2 z, x^2, y^2 z, y^2,
  x y z, x y} leaves three pairs of rows whose differences (row(x^2 z) - z row(x^2), ...) are
  linear in (x, y, 1) with coefficients polynomial in z: a 3x3 matrix B(z) whose determinant is
  of degree 10. Its real roots are bracketed by a Sturm sequence and polished by safeguarded
  Newton steps; (x, y) come from the null vector of B(z).
- `seven_point_batch`: the Hartley-normalised 7-point algorithm; the real roots of the cubic
  det(l F1 + (1 - l) F2) by the same Sturm bracketing; with `oriented`, only the roots whose
  sample lies on one side of their epipole (the estimator's loop; pools keep every root).

Convention as everywhere: x1^T F x0 = 0 (x1n^T E x0n = 0 for normalised coordinates).
"""

from __future__ import annotations

import numba
import numpy as np

from fsnet_jax.geometry.polynomial_roots import poly_eval, real_roots

# Relative smallest pivot below which a sample's constraint matrix counts as rank deficient:
# exact degeneracies land at ~1e-16, real noisy samples far above.
_RANK_TOL = 1e-10


def _monomial_tables() -> tuple[np.ndarray, np.ndarray]:
    """Index tables of products of linear forms in (x, y, z, 1).

    Returns:
      quad [4, 4]: the quadratic monomial (index into 10) of variable a times variable b;
      cubic [10, 4]: the monomial (index into the 20 of degree <= 3, Nister's order: the 10
      eliminated ones first) of quadratic monomial i times variable a.
    """
    unit = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]
    quads = [(2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2),
             (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]
    monomials = [(3, 0, 0), (0, 3, 0), (2, 1, 0), (1, 2, 0), (2, 0, 1), (2, 0, 0), (0, 2, 1),
                 (0, 2, 0), (1, 1, 1), (1, 1, 0),  # eliminated
                 (1, 0, 2), (1, 0, 1), (1, 0, 0), (0, 1, 2), (0, 1, 1), (0, 1, 0), (0, 0, 3),
                 (0, 0, 2), (0, 0, 1), (0, 0, 0)]

    def add(a, b):
        return tuple(i + j for i, j in zip(a, b, strict=True))

    quad = np.array([[quads.index(add(unit[a], unit[b])) for b in range(4)] for a in range(4)])
    cubic = np.array([[monomials.index(add(q, unit[a])) for a in range(4)] for q in quads])
    return quad, cubic


_QUAD, _CUBIC = _monomial_tables()
# Rows (leading monomials) paired as row(m z) - z row(m): x^2 z / x^2, y^2 z / y^2, x y z / x y.
_PAIRS = np.array([[4, 5], [6, 7], [8, 9]])


def hartley_normalization(x: np.ndarray) -> np.ndarray | None:
    """Similarity T with T [x, 1] centred at the origin and at mean distance sqrt(2).

    Args:
      x: [N, 2] points.

    Returns:
      [3, 3] T, or None when all points coincide.
    """
    c = x.mean(axis=0)
    d = np.mean(np.linalg.norm(x - c, axis=1))
    if not np.isfinite(d) or d <= 1e-12 * max(1.0, float(np.abs(c).max())):
        return None
    s = np.sqrt(2.0) / d
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def epipolar_design_matrix(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Rows kron([x1, 1], [x0, 1]) so that A @ F.ravel() = x1^T F x0 per correspondence ([N, 9])."""
    ones = np.ones((len(x0), 1))
    x0h = np.hstack([x0, ones])
    x1h = np.hstack([x1, ones])
    return (x1h[:, :, None] * x0h[:, None, :]).reshape(len(x0), 9)


# ------------------------------------------------------------------------------------------------
# Per-sample kernels (numba): small dense linear algebra written out, no LAPACK calls.

_NJIT = dict(cache=True, nogil=True)


@numba.njit(**_NJIT)
def _householder_null(A, Q):  # pragma: no cover - compiled
    """Orthonormal basis of the null space of A [n, 9] (n < 9) in Q[:, n:] (Q [9, 9] scratch).

    Householder QR of A^T; False when A is not finite or not of full row rank.
    """
    n = A.shape[0]
    R = np.empty((9, n))  # A^T
    for i in range(9):
        for j in range(n):
            R[i, j] = A[j, i]
    for i in range(9):
        for j in range(9):
            Q[i, j] = 1.0 if i == j else 0.0
    diag_max = 0.0
    diag_min = np.inf
    v = np.empty(9)
    for k in range(n):
        norm = 0.0
        for i in range(k, 9):
            norm += R[i, k] * R[i, k]
        norm = np.sqrt(norm)
        if not np.isfinite(norm):
            return False
        alpha = -norm if R[k, k] >= 0.0 else norm
        diag_max = max(diag_max, norm)
        diag_min = min(diag_min, norm)
        vnorm = 0.0
        for i in range(9):
            v[i] = R[i, k] if i >= k else 0.0
        v[k] -= alpha
        for i in range(k, 9):
            vnorm += v[i] * v[i]
        if vnorm == 0.0:
            return False
        # R <- (I - 2 v v^T / v^T v) R, Q <- Q (I - 2 v v^T / v^T v)
        for j in range(k, n):
            d = 0.0
            for i in range(k, 9):
                d += v[i] * R[i, j]
            d *= 2.0 / vnorm
            for i in range(k, 9):
                R[i, j] -= d * v[i]
        for i in range(9):
            d = 0.0
            for j in range(k, 9):
                d += Q[i, j] * v[j]
            d *= 2.0 / vnorm
            for j in range(k, 9):
                Q[i, j] -= d * v[j]
    return diag_min > _RANK_TOL * diag_max


@numba.njit(**_NJIT)
def _cofactor(i):  # pragma: no cover - compiled
    """The two other indices of 3 and the sign of the cofactor expansion along index i."""
    return (1 if i == 0 else 0), (1 if i == 2 else 2), (-1.0 if i == 1 else 1.0)


@numba.njit(**_NJIT)
def _append_unit(M, models, valid, count):  # pragma: no cover - compiled
    """models[count] <- M / |M|_F and valid[count] <- True when finite; the new count."""
    nrm = 0.0
    for r in range(3):
        for c in range(3):
            nrm += M[r, c] * M[r, c]
    nrm = np.sqrt(nrm)
    if not (np.isfinite(nrm) and nrm > 0.0):
        return count
    for r in range(3):
        for c in range(3):
            models[count, r, c] = M[r, c] / nrm
    valid[count] = True
    return count + 1


@numba.njit(**_NJIT)
def _lin_lin(a, b, quad, out):  # pragma: no cover - compiled
    for i in range(10):
        out[i] = 0.0
    for i in range(4):
        for j in range(4):
            out[quad[i, j]] += a[i] * b[j]


@numba.njit(**_NJIT)
def _quad_lin(q, b, cubic, out, sign):  # pragma: no cover - compiled
    """out += sign * q * b (out: [20] cubic coefficients)."""
    for i in range(10):
        for j in range(4):
            out[cubic[i, j]] += sign * q[i] * b[j]


@numba.njit(**_NJIT)
def _poly_mul(a, da, b, db, out):  # pragma: no cover - compiled
    for k in range(da + db + 1):
        out[k] = 0.0
    for i in range(da + 1):
        for j in range(db + 1):
            out[i + j] += a[i] * b[j]


@numba.njit(**_NJIT)
def _five_point_one(x0, x1, quad, cubic, pairs, E_out, valid_out):  # pragma: no cover
    """One sample: x0, x1 [5, 2] normalised points -> E_out [10, 3, 3], valid_out [10]."""
    A = np.empty((5, 9))
    for i in range(5):
        for r in range(3):
            a1 = x1[i, r] if r < 2 else 1.0
            for c in range(3):
                a0 = x0[i, c] if c < 2 else 1.0
                A[i, 3 * r + c] = a1 * a0
    Q = np.empty((9, 9))
    if not _householder_null(A, Q):
        return
    L = np.empty((3, 3, 4))  # E_rc as a linear form in (x, y, z, 1)
    for r in range(3):
        for c in range(3):
            for a in range(4):
                L[r, c, a] = Q[3 * r + c, 5 + a]
    C = np.zeros((10, 20))
    tmp = np.empty(10)
    EEt = np.zeros((3, 3, 10))
    for i in range(3):
        for j in range(i, 3):
            for k in range(3):
                _lin_lin(L[i, k], L[j, k], quad, tmp)
                for m in range(10):
                    EEt[i, j, m] += tmp[m]
            for m in range(10):
                EEt[j, i, m] = EEt[i, j, m]
    M = np.empty((3, 3, 10))  # 2 E E^T - tr(E E^T) I
    for i in range(3):
        for j in range(3):
            for m in range(10):
                M[i, j, m] = 2.0 * EEt[i, j, m]
    for m in range(10):
        trace = EEt[0, 0, m] + EEt[1, 1, m] + EEt[2, 2, m]
        for i in range(3):
            M[i, i, m] -= trace
    for i in range(3):
        for j in range(3):
            for k in range(3):
                _quad_lin(M[i, k], L[k, j], cubic, C[3 * i + j], 1.0)
    minor = np.empty(10)
    tmp2 = np.empty(10)
    for col in range(3):
        a, b, sign = _cofactor(col)  # (-1)^col E_0col (E_1a E_2b - E_1b E_2a)
        _lin_lin(L[1, a], L[2, b], quad, tmp)
        _lin_lin(L[1, b], L[2, a], quad, tmp2)
        for m in range(10):
            minor[m] = tmp[m] - tmp2[m]
        _quad_lin(minor, L[0, col], cubic, C[9], sign)
    # Gauss-Jordan elimination of the first 10 columns, partial pivoting.
    scale = 0.0
    for i in range(10):
        for j in range(10):
            scale = max(scale, abs(C[i, j]))
    if not np.isfinite(scale) or scale == 0.0:
        return
    for col in range(10):
        piv = col
        for r in range(col + 1, 10):
            if abs(C[r, col]) > abs(C[piv, col]):
                piv = r
        if abs(C[piv, col]) <= 1e-14 * scale:
            return
        if piv != col:
            for j in range(col, 20):
                C[col, j], C[piv, j] = C[piv, j], C[col, j]
        inv = 1.0 / C[col, col]
        for j in range(col, 20):
            C[col, j] *= inv
        for r in range(10):
            if r != col:
                f = C[r, col]
                if f != 0.0:
                    for j in range(col, 20):
                        C[r, j] -= f * C[col, j]
    # B(z): rows row(a) - z row(b) over columns (x: deg 3, y: deg 3, 1: deg 4), low degree first.
    Bx = np.zeros((3, 4))
    By = np.zeros((3, 4))
    B1 = np.zeros((3, 5))
    for r in range(3):
        a, b = pairs[r, 0], pairs[r, 1]
        for d in range(3):  # x z^d: columns 12, 11, 10; y z^d: 15, 14, 13
            Bx[r, d] += C[a, 12 - d]
            Bx[r, d + 1] -= C[b, 12 - d]
            By[r, d] += C[a, 15 - d]
            By[r, d + 1] -= C[b, 15 - d]
        for d in range(4):  # z^d: columns 19, 18, 17, 16
            B1[r, d] += C[a, 19 - d]
            B1[r, d + 1] -= C[b, 19 - d]
    m1 = np.empty(7)
    m2 = np.empty(7)
    t10 = np.empty(11)
    det = np.zeros(11)
    for r in range(3):
        s, u, sign = _cofactor(r)  # (-1)^r B1[r] (Bx[s] By[u] - By[s] Bx[u])
        _poly_mul(Bx[s], 3, By[u], 3, m1)
        _poly_mul(By[s], 3, Bx[u], 3, m2)
        for k in range(7):
            m1[k] -= m2[k]
        _poly_mul(m1, 6, B1[r], 4, t10)
        for k in range(11):
            det[k] += sign * t10[k]
    roots = np.empty(10)
    n_roots = real_roots(det, roots)
    out = 0
    for k in range(n_roots):
        z = roots[k]
        rows = np.empty((3, 3))
        for r in range(3):
            rows[r, 0] = poly_eval(Bx[r], 3, z)
            rows[r, 1] = poly_eval(By[r], 3, z)
            rows[r, 2] = poly_eval(B1[r], 4, z)
        best = -1.0
        v = np.zeros(3)
        for pq in range(3):
            p = 0 if pq < 2 else 1
            q = 1 if pq == 0 else 2
            c0 = rows[p, 1] * rows[q, 2] - rows[p, 2] * rows[q, 1]
            c1 = rows[p, 2] * rows[q, 0] - rows[p, 0] * rows[q, 2]
            c2 = rows[p, 0] * rows[q, 1] - rows[p, 1] * rows[q, 0]
            nrm = c0 * c0 + c1 * c1 + c2 * c2
            if nrm > best:
                best = nrm
                v[0], v[1], v[2] = c0, c1, c2
        if not (abs(v[2]) > 1e-12 * np.sqrt(best)):
            continue
        x = v[0] / v[2]
        y = v[1] / v[2]
        for r in range(3):
            for c in range(3):
                rows[r, c] = x * L[r, c, 0] + y * L[r, c, 1] + z * L[r, c, 2] + L[r, c, 3]
        out = _append_unit(rows, E_out, valid_out, out)


@numba.njit(**_NJIT)
def _five_point_kernel(x0n, x1n, quad, cubic, pairs, E, valid):  # pragma: no cover - compiled
    for b in range(x0n.shape[0]):
        _five_point_one(x0n[b], x1n[b], quad, cubic, pairs, E[b], valid[b])


def _sample_arrays(x0, x1, size: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    x0 = np.ascontiguousarray(x0, np.float64)
    x1 = np.ascontiguousarray(x1, np.float64)
    if x0.ndim != 3 or x0.shape[1:] != (size, 2) or x1.shape != x0.shape:
        raise ValueError(f"{name}: expected two [B, {size}, 2] arrays, got {x0.shape} and "
                         f"{x1.shape}")
    return x0, x1


def five_point_batch(x0n: np.ndarray, x1n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Essential matrices through batches of five normalised correspondences.

    Args:
      x0n, x1n: [B, 5, 2] normalised camera coordinates (K^-1 applied).

    Returns:
      E [B, 10, 3, 3] (unit Frobenius norm) and valid [B, 10] bool: the real solutions of each
      sample first (valid), zeros after; a degenerate sample (non-finite, rank-deficient) has
      none.
    """
    x0n, x1n = _sample_arrays(x0n, x1n, 5, "five_point_batch")
    E = np.zeros((len(x0n), 10, 3, 3))
    valid = np.zeros((len(x0n), 10), np.bool_)
    _five_point_kernel(x0n, x1n, _QUAD, _CUBIC, _PAIRS, E, valid)
    return E, valid


@numba.njit(**_NJIT)
def _hartley_one(x, T):  # pragma: no cover - compiled
    """T [3, 3] <- the similarity centring x [n, 2] at mean distance sqrt(2) (False: degenerate)."""
    n = x.shape[0]
    cx = 0.0
    cy = 0.0
    for i in range(n):
        cx += x[i, 0]
        cy += x[i, 1]
    cx /= n
    cy /= n
    d = 0.0
    for i in range(n):
        d += np.sqrt((x[i, 0] - cx) ** 2 + (x[i, 1] - cy) ** 2)
    d /= n
    if not (np.isfinite(d) and d > 1e-12 * max(1.0, abs(cx), abs(cy))):
        return False
    s = np.sqrt(2.0) / d
    for i in range(3):
        for j in range(3):
            T[i, j] = 0.0
    T[0, 0] = T[1, 1] = s
    T[0, 2] = -s * cx
    T[1, 2] = -s * cy
    T[2, 2] = 1.0
    return True


@numba.njit(**_NJIT)
def _det3(M):  # pragma: no cover - compiled
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
            - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


@numba.njit(**_NJIT)
def _seven_point_one(x0, x1, vander_inv, F_out, valid_out):  # pragma: no cover - compiled
    """One sample: x0, x1 [7, 2] pixels -> F_out [3, 3, 3], valid_out [3]."""
    T0 = np.empty((3, 3))
    T1 = np.empty((3, 3))
    if not (_hartley_one(x0, T0) and _hartley_one(x1, T1)):
        return
    A = np.empty((7, 9))
    for i in range(7):
        for r in range(3):
            a1 = T1[r, 0] * x1[i, 0] + T1[r, 1] * x1[i, 1] + T1[r, 2]
            for c in range(3):
                a0 = T0[c, 0] * x0[i, 0] + T0[c, 1] * x0[i, 1] + T0[c, 2]
                A[i, 3 * r + c] = a1 * a0
    Q = np.empty((9, 9))
    if not _householder_null(A, Q):
        return
    F1 = np.empty((3, 3))
    F2 = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            F1[r, c] = Q[3 * r + c, 7]
            F2[r, c] = Q[3 * r + c, 8]
    dets = np.empty(4)
    Fl = np.empty((3, 3))
    for k in range(4):
        lam = k - 1.0  # -1, 0, 1, 2
        for r in range(3):
            for c in range(3):
                Fl[r, c] = lam * F1[r, c] + (1.0 - lam) * F2[r, c]
        dets[k] = _det3(Fl)
    coeffs = np.zeros(4)  # low degree first
    for d in range(4):
        for k in range(4):
            coeffs[3 - d] += vander_inv[d, k] * dets[k]
    roots = np.empty(3)
    F = np.empty((3, 3))
    n_roots = real_roots(coeffs, roots)
    out = 0
    for k in range(n_roots):
        lam = roots[k]
        # F = T1^T (lam F1 + (1 - lam) F2) T0
        for r in range(3):
            for c in range(3):
                Fl[r, c] = lam * F1[r, c] + (1.0 - lam) * F2[r, c]
        for r in range(3):
            for c in range(3):
                f = 0.0
                for i in range(3):
                    for j in range(3):
                        f += T1[i, r] * Fl[i, j] * T0[j, c]
                F[r, c] = f
        out = _append_unit(F, F_out, valid_out, out)


@numba.njit(**_NJIT)
def _seven_point_kernel(x0, x1, vander_inv, F, valid):  # pragma: no cover - compiled
    for b in range(x0.shape[0]):
        _seven_point_one(x0[b], x1[b], vander_inv, F[b], valid[b])


@numba.njit(**_NJIT)
def _one_side(x0, x1, F):  # pragma: no cover - compiled
    """Whether the [n, 2] pixel correspondences x0, x1 lie on one side of the epipole of the
    rank-2 F [3, 3] (`two_view.epipolar_orientation`; zeros, points on the epipole, count for
    either side). The epipole e1 (F^T e1 = 0) is the cross product of two columns of F, the
    pair with the longest one."""
    e = np.zeros(3)
    best = -1.0
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        c0 = F[1, j] * F[2, k] - F[2, j] * F[1, k]
        c1 = F[2, j] * F[0, k] - F[0, j] * F[2, k]
        c2 = F[0, j] * F[1, k] - F[1, j] * F[0, k]
        n = c0 * c0 + c1 * c1 + c2 * c2
        if n > best:
            best = n
            e[0], e[1], e[2] = c0, c1, c2
    pos = False
    neg = False
    for i in range(x0.shape[0]):
        u, v = x1[i, 0], x1[i, 1]
        # e1 x (u, v, 1)
        a0 = e[1] - e[2] * v
        a1 = e[2] * u - e[0]
        a2 = e[0] * v - e[1] * u
        side = 0.0
        for r in range(3):
            side += (a0, a1, a2)[r] * (F[r, 0] * x0[i, 0] + F[r, 1] * x0[i, 1] + F[r, 2])
        pos |= side > 0.0
        neg |= side < 0.0
    return not (pos and neg)


@numba.njit(**_NJIT)
def _orient_kernel(x0, x1, F, valid):  # pragma: no cover - compiled
    """Drops the roots whose own sample is not on one side of their epipole, the kept roots
    first."""
    for b in range(x0.shape[0]):
        out = 0
        for k in range(3):
            if valid[b, k] and _one_side(x0[b], x1[b], F[b, k]):
                if out != k:
                    F[b, out] = F[b, k]
                valid[b, out] = True
                out += 1
        for k in range(out, 3):
            valid[b, k] = False
            F[b, k] = 0.0


# Cubic coefficients (highest degree first) from its values at -1, 0, 1, 2.
_VANDER_INV = np.linalg.inv(np.vander(np.array([-1.0, 0.0, 1.0, 2.0]), 4))


def seven_point_batch(x0: np.ndarray, x1: np.ndarray, oriented: bool = False
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Fundamental matrices through batches of seven correspondences.

    Args:
      x0, x1: [B, 7, 2] pixel coordinates in views 0 and 1.
      oriented: keep only the roots whose seven correspondences lie on one side of the epipole
        (the oriented epipolar constraint, `two_view.epipolar_orientation`, which the
        projections of points in front of both cameras satisfy; Chum, Werner and Matas 2004).

    Returns:
      F [B, 3, 3, 3] (unit Frobenius norm) and valid [B, 3] bool: the real (and, with
      `oriented`, oriented) roots of each sample first (valid), zeros after.
    """
    x0, x1 = _sample_arrays(x0, x1, 7, "seven_point_batch")
    F = np.zeros((len(x0), 3, 3, 3))
    valid = np.zeros((len(x0), 3), np.bool_)
    _seven_point_kernel(x0, x1, _VANDER_INV, F, valid)
    if oriented:
        _orient_kernel(x0, x1, F, valid)
    return F, valid

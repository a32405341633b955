"""Batched minimal solvers and minimal-sample draws for the adaptive estimator (NumPy, float64).

`fsnet_jax.geometry.minimal_solvers` solves one sample per call (about 2 ms each on this CPU,
mostly Python and OpenCV overhead); an adaptive RANSAC draws thousands of samples per pair, so
these solve a whole batch [B, s, 2] with stacked LAPACK calls (SVD, solve, eig) instead. They
return the same solutions as the per-sample solvers (tests compare them) in a padded layout:
models [B, k, 3, 3] with a validity mask [B, k] (k = 10 for E, 3 for F).

- `five_point_batch`: Stewenius' Groebner-basis formulation of the 5-point problem. E is
  x E1 + y E2 + z E3 + E4 in the null space of the 5 epipolar constraints; det(E) = 0 and
  2 E E^T E - tr(E E^T) E = 0 are 10 cubics in (x, y, z). Eliminating the 10 cubic monomials
  leaves the 10 monomials of degree <= 2 as a basis of the quotient ring, and the eigenvectors of
  the action matrix of multiplication by x hold (x, y, z) of every solution.
- `seven_point_batch`: the Hartley-normalised 7-point algorithm; the cubic det(l F1 + (1-l) F2)
  is solved through its companion matrix.

Convention as everywhere: x1^T F x0 = 0 (x1n^T E x0n = 0 for normalised coordinates).
"""

from __future__ import annotations

import itertools

import numpy as np

_RANK_TOL = 1e-10  # as in geometry.minimal_solvers: exact degeneracies land at ~1e-16

# Monomials in (x, y, z) as exponent triples: the 10 cubics first (the ones eliminated), then the
# quotient basis, the 10 monomials of degree <= 2.
_CUBICS = [(3, 0, 0), (2, 1, 0), (2, 0, 1), (1, 2, 0), (1, 1, 1), (1, 0, 2),
           (0, 3, 0), (0, 2, 1), (0, 1, 2), (0, 0, 3)]
_BASIS = [(2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2),
          (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]
_MONOMIALS = _CUBICS + _BASIS


def _triple_product_map() -> np.ndarray:
    """[64, 20]: the monomial of a product of three linear forms in the basis (x, y, z, 1)."""
    unit = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]
    out = np.zeros((64, 20))
    for n, (p, q, r) in enumerate(itertools.product(range(4), repeat=3)):
        e = tuple(unit[p][i] + unit[q][i] + unit[r][i] for i in range(3))
        out[n, _MONOMIALS.index(e)] = 1.0
    return out


def _action_rows() -> tuple[np.ndarray, np.ndarray]:
    """For each basis monomial b_i, x * b_i: either a cubic (index >= 0) or a basis monomial."""
    cubic = np.full(10, -1)
    basis = np.full(10, -1)
    for i, (a, b, c) in enumerate(_BASIS):
        e = (a + 1, b, c)
        if e in _CUBICS:
            cubic[i] = _CUBICS.index(e)
        else:
            basis[i] = _BASIS.index(e)
    return cubic, basis


_PRODUCT_MAP = _triple_product_map()
_ACTION_CUBIC, _ACTION_BASIS = _action_rows()


def design_matrices(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Rows kron([x1, 1], [x0, 1]) per sample: [B, n, 2] x 2 -> [B, n, 9]."""
    ones = np.ones(x0.shape[:-1] + (1,))
    x0h = np.concatenate([x0, ones], axis=-1)
    x1h = np.concatenate([x1, ones], axis=-1)
    return (x1h[..., :, None] * x0h[..., None, :]).reshape(x0.shape[:-1] + (9,))


def _null_space(A: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """The last `dim` right singular vectors of [B, n, 9] and whether the rank is full."""
    finite = np.all(np.isfinite(A), axis=(1, 2))
    A = np.where(finite[:, None, None], A, 0.0)
    _, s, Vt = np.linalg.svd(A, full_matrices=True)
    n = A.shape[1]
    ok = finite & (s[:, n - 1] > _RANK_TOL * s[:, 0])
    return Vt[:, 9 - dim:], ok


def _safe_solve(A: np.ndarray, b: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched solve that marks singular systems instead of failing the whole batch."""
    A = np.where(ok[:, None, None], A, np.eye(A.shape[-1]))
    try:
        return np.linalg.solve(A, b), ok
    except np.linalg.LinAlgError:
        out = np.zeros(b.shape)
        ok = ok.copy()
        for i in np.flatnonzero(ok):
            try:
                out[i] = np.linalg.solve(A[i], b[i])
            except np.linalg.LinAlgError:
                ok[i] = False
        return out, ok


def five_point_batch(x0n: np.ndarray, x1n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Essential matrices through batches of five normalised correspondences.

    Args:
      x0n, x1n: [B, 5, 2] normalised camera coordinates (K^-1 applied).

    Returns:
      E [B, 10, 3, 3] (unit Frobenius norm) and valid [B, 10] bool: the real solutions of each
      sample; a degenerate sample (non-finite, rank-deficient) has none.
    """
    x0n = np.asarray(x0n, np.float64)
    x1n = np.asarray(x1n, np.float64)
    B = len(x0n)
    basis, ok = _null_space(design_matrices(x0n, x1n), 4)  # [B, 4, 9]
    L = np.moveaxis(basis.reshape(B, 4, 3, 3), 1, -1)  # E_ij as a linear form in (x, y, z, 1)
    # Products of linear forms as batched matmuls (einsum over these shapes is ~5x slower).
    Lipk = np.swapaxes(L, 2, 3).reshape(B, 12, 3)  # rows (i, p), columns k
    EEt = (Lipk @ np.swapaxes(Lipk, 1, 2)).reshape(B, 3, 4, 3, 4)  # (i, p, j, q)
    EEt = EEt.transpose(0, 1, 3, 2, 4)  # (i, j, p, q)
    EEtE = (EEt.transpose(0, 1, 3, 4, 2).reshape(B, 48, 3) @ L.reshape(B, 3, 12))
    EEtE = EEtE.reshape(B, 3, 4, 4, 3, 4).transpose(0, 1, 4, 2, 3, 5)  # (i, j, p, q, r)
    trace = EEt[:, 0, 0] + EEt[:, 1, 1] + EEt[:, 2, 2]  # (p, q)
    cubic9 = 2.0 * EEtE - trace[:, None, None, :, :, None] * L[:, :, :, None, None, :]
    r0, r1, r2 = L[:, 0], L[:, 1], L[:, 2]  # rows of E, [B, 3, 4]

    def outer(a, b):
        return a[:, :, None] * b[:, None, :]

    cross = [outer(r1[:, 1], r2[:, 2]) - outer(r1[:, 2], r2[:, 1]),
             outer(r1[:, 2], r2[:, 0]) - outer(r1[:, 0], r2[:, 2]),
             outer(r1[:, 0], r2[:, 1]) - outer(r1[:, 1], r2[:, 0])]
    det = sum(r0[:, i, :, None, None] * cross[i][:, None] for i in range(3))  # (p, q, r)
    C = np.concatenate([cubic9.reshape(B, 9, 64), det.reshape(B, 1, 64)], axis=1) @ _PRODUCT_MAP
    G, ok = _safe_solve(C[:, :, :10], C[:, :, 10:], ok)  # cubic monomials = -G @ basis
    action = np.zeros((B, 10, 10))
    rows = _ACTION_CUBIC >= 0
    action[:, rows] = -G[:, _ACTION_CUBIC[rows]]
    action[:, ~rows, _ACTION_BASIS[~rows]] = 1.0
    action = np.where(ok[:, None, None] & np.all(np.isfinite(action), axis=(1, 2))[:, None, None],
                      action, 0.0)
    eigvals, V = np.linalg.eig(action)  # V[b, :, k] = basis monomials at solution k
    w = V[:, 9, :]
    real = (np.abs(eigvals.imag) <= 1e-8 * (1.0 + np.abs(eigvals.real))) & (np.abs(w) > 1e-12)
    with np.errstate(invalid="ignore", divide="ignore"):
        xyz = (V[:, 6:9, :] / np.where(real, w, 1.0)[:, None, :]).real  # [B, 3, 10]
    E = np.einsum("bks,bkij->bsij", np.concatenate([xyz, np.ones((B, 1, 10))], axis=1),
                  basis.reshape(B, 4, 3, 3))
    norm = np.linalg.norm(E.reshape(B, 10, 9), axis=-1)
    valid = real & ok[:, None] & np.isfinite(norm) & (norm > 0)
    E = E / np.where(valid, norm, 1.0)[..., None, None]
    return np.where(valid[..., None, None], E, 0.0), valid


def _hartley_batch(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample similarity T ([B, 3, 3]) centring [B, n, 2] points at mean distance sqrt(2)."""
    c = x.mean(axis=1)
    d = np.mean(np.linalg.norm(x - c[:, None], axis=-1), axis=1)
    ok = np.isfinite(d) & (d > 1e-12 * np.maximum(1.0, np.abs(c).max(axis=1)))
    s = np.sqrt(2.0) / np.where(ok, d, 1.0)
    T = np.zeros((len(x), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, :2, 2] = -s[:, None] * c
    T[:, 2, 2] = 1.0
    return T, ok


_VANDER_INV = np.linalg.inv(np.vander(np.array([-1.0, 0.0, 1.0, 2.0]), 4))


def seven_point_batch(x0: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fundamental matrices through batches of seven correspondences.

    Args:
      x0, x1: [B, 7, 2] pixel coordinates in views 0 and 1.

    Returns:
      F [B, 3, 3, 3] (unit Frobenius norm) and valid [B, 3] bool: the real roots per sample.
    """
    x0 = np.asarray(x0, np.float64)
    x1 = np.asarray(x1, np.float64)
    B = len(x0)
    T0, ok0 = _hartley_batch(x0)
    T1, ok1 = _hartley_batch(x1)
    y0 = x0 @ np.swapaxes(T0[:, :2, :2], 1, 2) + T0[:, None, :2, 2]
    y1 = x1 @ np.swapaxes(T1[:, :2, :2], 1, 2) + T1[:, None, :2, 2]
    null, ok = _null_space(design_matrices(y0, y1), 2)
    ok &= ok0 & ok1
    F1 = null[:, 0].reshape(B, 3, 3)
    F2 = null[:, 1].reshape(B, 3, 3)
    lam = np.array([-1.0, 0.0, 1.0, 2.0])
    dets = np.linalg.det(lam[None, :, None, None] * F1[:, None] + (1.0 - lam)[None, :, None, None]
                         * F2[:, None])
    coeffs = dets @ _VANDER_INV.T  # highest degree first
    lead = coeffs[:, 0]
    ok &= np.isfinite(coeffs).all(axis=1) & (np.abs(lead) > 1e-12 * np.abs(coeffs).max(axis=1))
    monic = coeffs[:, 1:] / np.where(ok, lead, 1.0)[:, None]
    companion = np.zeros((B, 3, 3))
    companion[:, 0, :] = -monic
    companion[:, 1, 0] = companion[:, 2, 1] = 1.0
    companion = np.where(ok[:, None, None], companion, 0.0)
    roots = np.linalg.eigvals(companion)
    real = ok[:, None] & (np.abs(roots.imag) <= 1e-8 * (1.0 + np.abs(roots.real)))
    r = roots.real[:, :, None, None]
    Fn = r * F1[:, None] + (1.0 - r) * F2[:, None]
    F = np.swapaxes(T1, 1, 2)[:, None] @ Fn @ T0[:, None]
    norm = np.linalg.norm(F.reshape(B, 3, 9), axis=-1)
    valid = real & np.isfinite(norm) & (norm > 0)
    F = F / np.where(valid, norm, 1.0)[..., None, None]
    return np.where(valid[..., None, None], F, 0.0), valid


def uniform_samples(rng: np.random.Generator, n: int, size: int, batch: int) -> np.ndarray:
    """[batch, size] indices into n points, distinct within each row, uniformly drawn."""
    idx = rng.integers(0, n, (batch, size))
    while True:
        s = np.sort(idx, axis=1)
        bad = np.any(s[:, 1:] == s[:, :-1], axis=1)
        if not bad.any():
            return idx
        idx[bad] = rng.integers(0, n, (int(bad.sum()), size))


def prosac_schedule(n: int, size: int, max_samples: int = 200_000) -> np.ndarray:
    """Chum and Matas' PROSAC growth function T'_k for subsets k = size .. n ([n - size + 1]).

    Draw t (1-based) uses the smallest subset k with T'_k >= t: point k - 1 (in decreasing
    match-score order) and size - 1 others from the k - 1 better ones. T_N = max_samples.
    """
    k = np.arange(size, n + 1, dtype=np.float64)
    # T_k = T_N prod_{i < size} (k - i) / (n - i), built by its ratio T_{k+1} / T_k.
    t_first = float(max_samples) * np.prod((size - np.arange(size)) / (n - np.arange(size)))
    ratios = (k[1:]) / (k[1:] - size)
    t = t_first * np.concatenate([[1.0], np.cumprod(ratios)])
    return np.concatenate([[1.0], 1.0 + np.cumsum(np.ceil(np.diff(t)))])


def prosac_samples(rng: np.random.Generator, schedule: np.ndarray, start: int, size: int,
                   batch: int) -> np.ndarray:
    """[batch, size] indices into the score-sorted points for PROSAC draws start + 1 .. + batch.

    Args:
      schedule: `prosac_schedule(n, size)`; once the subset is all n points, draws are uniform.
    """
    n_all = len(schedule) + size - 1
    n_t = size + np.searchsorted(schedule, np.arange(start + 1, start + batch + 1), side="left")
    n_t = np.minimum(n_t, n_all)
    full = n_t >= n_all
    out = np.empty((batch, size), dtype=np.int64)
    if full.any():
        out[full] = uniform_samples(rng, n_all, size, int(full.sum()))
    part = ~full
    if part.any():
        m = n_t[part] - 1
        rest = np.floor(rng.random((int(part.sum()), size - 1)) * m[:, None]).astype(np.int64)
        while True:
            s = np.sort(rest, axis=1)
            bad = np.any(s[:, 1:] == s[:, :-1], axis=1)
            if not bad.any():
                break
            rest[bad] = np.floor(rng.random((int(bad.sum()), size - 1)) * m[bad, None])
        out[part] = np.concatenate([m[:, None], rest], axis=1)
    return out

"""Two-view relations: F <-> E, point normalisation, E -> (R, t) with cheirality, pose errors.

Conventions: `T_0to1` maps camera-0 coordinates to camera-1 coordinates, x1 = R x0 + t; a
fundamental matrix satisfies x1^T F x0 = 0 for pixel coordinates, an essential matrix the same for
normalised camera coordinates (K^-1 applied). All angles are in degrees.

The functions dispatch on their inputs: JAX arrays in, JAX arrays out (jit-able); anything else goes
through NumPy. Leading batch dimensions are broadcast where the docstring says [..., 3, 3].
"""

from __future__ import annotations

from typing import Any

import numpy as np

Array = Any  # np.ndarray or jax.Array


def _xp(*arrays: Any):
    """NumPy or jax.numpy, whichever the inputs belong to."""
    for a in arrays:
        if type(a).__module__.startswith(("jax", "jaxlib")):
            import jax.numpy as jnp

            return jnp
    return np


def _mT(a: Array) -> Array:
    return a.swapaxes(-1, -2)


def epipolar_lines(F: Array, x0: Array, x1: Array,
                   unit_norm: bool = True) -> tuple[list, list, Array]:
    """Epipolar lines F x0 in image 1, F^T x1 in image 0 and the constraint x1^T F x0 (NumPy or
    JAX, whichever the inputs are).

    F is scaled to unit Frobenius norm first unless `unit_norm` is False (every residual built on
    these is scale-invariant, and unit norm keeps float32 sums well scaled; float64 callers with
    unit-scale models skip it). Written as broadcast multiply-adds rather than einsums: XLA fuses
    them into one pass over the [..., M] grid, where a contraction over 3 elements would run as a
    slow batched matmul (and NumPy's einsum is several times slower for 3-element sums).

    Args:
      F: [..., 3, 3] hypotheses; x0, x1: [M, 2] coordinates in F's units ([M, 3] homogeneous
        rows are accepted, their last column is not read).
      unit_norm: scale F to unit Frobenius norm first.

    Returns:
      (l1, l0, c): l1 and l0 lists of the 3 line coefficients, each [..., M]; c [..., M].
    """
    xp = _xp(F, x0, x1)
    F = xp.asarray(F)
    dtype = xp.result_type(F.dtype, xp.float32)
    F = F.astype(dtype)
    if unit_norm:
        norm = xp.sqrt(xp.sum(F * F, axis=(-2, -1), keepdims=True))
        F = F / xp.where(norm > 0, norm, 1.0)
    x0 = xp.asarray(x0, dtype)
    x1 = xp.asarray(x1, dtype)
    u0, v0, u1, v1 = x0[:, 0], x0[:, 1], x1[:, 0], x1[:, 1]

    def f(i, j):
        return F[..., i, j][..., None]

    l1 = [f(i, 0) * u0 + f(i, 1) * v0 + f(i, 2) for i in range(3)]
    l0 = [f(0, j) * u1 + f(1, j) * v1 + f(2, j) for j in range(3)]
    c = l1[0] * u1 + l1[1] * v1 + l1[2]
    return l1, l0, c


def sampson_signed(F: Array, x0: Array, x1: Array, unit_norm: bool = True) -> Array:
    """Signed Sampson distance (x1^T F x0) / sqrt((F x0)_1^2 + (F x0)_2^2 + (F^T x1)_1^2 +
    (F^T x1)_2^2): the one Sampson implementation (NumPy or JAX; `residuals.sampson` is its
    batched, jit-compiled absolute value, the refinements' least squares use it signed, and
    `magsac.sampson_terms` is the same arithmetic for one correspondence in compiled loops).

    Args:
      F: [..., 3, 3] hypotheses; x0, x1: [M, 2] coordinates in F's units (or [M, 3]
        homogeneous rows).
      unit_norm: scale F to unit norm first (`epipolar_lines`); the distance does not depend
        on it beyond rounding.

    Returns:
      [..., M] distances in the coordinates' units; NaN where undefined (non-finite points or
      hypotheses, zero epipolar lines).
    """
    xp = _xp(F, x0, x1)
    # Non-finite points give NaN residuals, which callers filter; no warning for them.
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        l1, l0, c = epipolar_lines(F, x0, x1, unit_norm)
        den = l1[0] ** 2 + l1[1] ** 2 + l0[0] ** 2 + l0[1] ** 2
        ok = den > 0
        return xp.where(ok, c / xp.sqrt(xp.where(ok, den, 1.0)), xp.nan)


def epipolar_orientation(F: Array, x0: Array, x1: Array) -> Array:
    """The side of the epipole each correspondence is on: sign((e1 x x1) . (F x0)), e1 the
    epipole of view 1 (F^T e1 = 0). Correspondences of points in front of both cameras share
    one sign (the oriented epipolar constraint; Chum, Werner and Matas 2004), which one
    depending on the arbitrary signs of F and e1; a random correspondence near its epipolar line
    has either sign where the epipole is in view, mostly the same one where it is far away.

    Args:
      F: [3, 3] one fundamental matrix; x0, x1: [M, 3] homogeneous rows with positive last
        coordinate (pixels with a 1 appended).

    Returns:
      [M] -1.0, 0.0 or +1.0.
    """
    xp = _xp(F, x0, x1)
    e1 = xp.linalg.svd(F)[0][:, 2]
    return xp.sign(xp.sum(_cross(xp.broadcast_to(e1, x1.shape), x1, xp) * (x0 @ F.T), axis=-1))


def essential_from_pose(R: Array, t: Array) -> Array:
    """E = [t]_x R, so that x1n^T E x0n = 0 for normalised points of a pose x1 = R x0 + t.

    Args:
      R: [..., 3, 3] rotations; t: [..., 3] translations (any scale; E has the same scale).

    Returns:
      [..., 3, 3] essential matrices.
    """
    xp = _xp(R, t)
    R, t = xp.asarray(R), xp.asarray(t)
    z = xp.zeros_like(t[..., 0])
    tx = xp.stack([xp.stack([z, -t[..., 2], t[..., 1]], axis=-1),
                   xp.stack([t[..., 2], z, -t[..., 0]], axis=-1),
                   xp.stack([-t[..., 1], t[..., 0], z], axis=-1)], axis=-2)
    return tx @ R


def fundamental_from_essential(E: Array, K0: Array, K1: Array) -> Array:
    """F = K1^-T E K0^-1.

    Args:
      E: [..., 3, 3] essential matrices (normalised coordinates).
      K0, K1: [3, 3] (or [..., 3, 3]) intrinsics of views 0 and 1, pixels.

    Returns:
      [..., 3, 3] fundamental matrices for pixel coordinates (same scale as E, not normalised).
    """
    xp = _xp(E, K0, K1)
    E, K0, K1 = xp.asarray(E), xp.asarray(K0), xp.asarray(K1)
    return _mT(xp.linalg.inv(K1)) @ E @ xp.linalg.inv(K0)


def essential_from_fundamental(F: Array, K0: Array, K1: Array) -> Array:
    """E = K1^T F K0.

    Args:
      F: [..., 3, 3] fundamental matrices (pixel coordinates).
      K0, K1: [3, 3] (or [..., 3, 3]) intrinsics, pixels.

    Returns:
      [..., 3, 3] essential matrices for normalised coordinates (not projected onto the manifold).
    """
    xp = _xp(F, K0, K1)
    F, K0, K1 = xp.asarray(F), xp.asarray(K0), xp.asarray(K1)
    return _mT(K1) @ F @ K0


def normalize_points(kpts: Array, K: Array) -> Array:
    """Pixel coordinates -> normalised camera coordinates, (K^-1 [x, y, 1]^T)[:2].

    Args:
      kpts: [M, 2] pixel coordinates (x, y).
      K: [3, 3] intrinsics, pixels.

    Returns:
      [M, 2] normalised coordinates (unitless, z = 1 plane).
    """
    xp = _xp(kpts, K)
    kpts, K = xp.asarray(kpts), xp.asarray(K)
    Kinv = xp.linalg.inv(K)
    # Non-finite keypoints stay non-finite (inf * 0 = NaN); callers filter them.
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        h = kpts @ _mT(Kinv[:, :2]) + Kinv[:, 2]
        return h[..., :2] / h[..., 2:3]


def _decompose_essential(E: Array, xp) -> tuple[Array, Array]:
    """The four (R, t) candidates of E: R [..., 4, 3, 3], t [..., 4, 3] (unit norm)."""
    U, _, Vt = xp.linalg.svd(E)
    # E's third singular value is zero, so flipping U's or V's last column leaves E unchanged
    # (up to sign) and makes both proper rotations.
    fix_u = xp.where(xp.linalg.det(U) < 0, -1.0, 1.0)[..., None]
    fix_v = xp.where(xp.linalg.det(Vt) < 0, -1.0, 1.0)[..., None]
    U = xp.concatenate([U[..., :, :2], U[..., :, 2:] * fix_u[..., None]], axis=-1)
    Vt = xp.concatenate([Vt[..., :2, :], Vt[..., 2:, :] * fix_v[..., None]], axis=-2)
    W = xp.asarray([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=U.dtype)
    Ra = U @ W @ Vt
    Rb = U @ _mT(W) @ Vt
    t = U[..., :, 2]
    R4 = xp.stack([Ra, Ra, Rb, Rb], axis=-3)
    t4 = xp.stack([t, -t, t, -t], axis=-2)
    return R4, t4


def _cross(a: Array, b: Array, xp) -> Array:
    return xp.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def count_in_front(R: Array, t: Array, x0n: Array, x1n: Array) -> Array:
    """Correspondences triangulated in front of both cameras by the pose (R, t).

    Depth along the ray of view 0 solves z1 x1 = z0 R x0 + t in the least-squares sense
    (z0 = -(x1 x t).(x1 x R x0) / |x1 x R x0|^2); a point counts when z0 > 0 and its depth in
    camera 1 is positive. Non-finite points never count.

    Args:
      R: [..., 3, 3] rotations; t: [..., 3] translations.
      x0n, x1n: [M, 2] normalised coordinates.

    Returns:
      [...] integer counts.
    """
    xp = _xp(R, t, x0n, x1n)
    ones = xp.ones_like(x0n[:, :1])
    x0h = xp.concatenate([x0n, ones], axis=-1)  # [M, 3]
    x1h = xp.concatenate([x1n, ones], axis=-1)
    Rx0 = xp.einsum("...ij,mj->...mi", R, x0h)  # [..., M, 3]
    a = _cross(x1h, Rx0, xp)
    b = _cross(x1h, t[..., None, :], xp)
    denom = xp.sum(a * a, axis=-1)
    safe = xp.where(denom > 1e-30, denom, 1.0)
    z0 = xp.where(denom > 1e-30, -xp.sum(b * a, axis=-1) / safe, 0.0)
    z1 = z0 * Rx0[..., 2] + t[..., None, 2]
    good = (z0 > 0) & (z1 > 0)
    return xp.sum(good, axis=-1)


def pose_from_essential(E: Array, x0n: Array, x1n: Array) -> tuple[Array, Array, Array]:
    """Decomposes E into (R, t) and keeps the candidate that puts the most points in front.

    Ties keep the first candidate in the order (Ra, t), (Ra, -t), (Rb, t), (Rb, -t).

    Args:
      E: [..., 3, 3] essential matrices (need not be exactly on the manifold; SVD projects them).
      x0n, x1n: [M, 2] normalised coordinates of the pair's correspondences.

    Returns:
      R [..., 3, 3], t [..., 3] (unit norm; x1 = R x0 + t up to scale), num_in_front [...].
    """
    xp = _xp(E, x0n, x1n)
    E, x0n, x1n = xp.asarray(E), xp.asarray(x0n), xp.asarray(x1n)
    R4, t4 = _decompose_essential(E, xp)
    counts = count_in_front(R4, t4, x0n, x1n)  # [..., 4]
    best = xp.argmax(counts, axis=-1)
    R = xp.take_along_axis(R4, best[..., None, None, None], axis=-3)[..., 0, :, :]
    t = xp.take_along_axis(t4, best[..., None, None], axis=-2)[..., 0, :]
    n = xp.take_along_axis(counts, best[..., None], axis=-1)[..., 0]
    return R, t, n


def rotation_error_deg(R: Array, R_gt: Array) -> Array:
    """The angle of R_gt^T R, degrees in [0, 180].

    Computed as atan2(sin, cos) of the relative rotation, which stays accurate near 0 degrees where
    arccos((trace - 1) / 2) loses half the digits.

    Args:
      R, R_gt: [..., 3, 3] rotations (broadcast).

    Returns:
      [...] degrees.
    """
    xp = _xp(R, R_gt)
    Q = _mT(xp.asarray(R_gt)) @ xp.asarray(R)
    cos = (Q[..., 0, 0] + Q[..., 1, 1] + Q[..., 2, 2] - 1.0) / 2.0
    skew = xp.stack(
        [Q[..., 2, 1] - Q[..., 1, 2], Q[..., 0, 2] - Q[..., 2, 0], Q[..., 1, 0] - Q[..., 0, 1]],
        axis=-1,
    )
    sin = xp.sqrt(xp.sum(skew * skew, axis=-1)) / 2.0
    return xp.degrees(xp.arctan2(sin, cos))


def translation_error_deg(t: Array, t_gt: Array) -> Array:
    """Angle between t and t_gt with the sign folded, min(a, 180 - a): degrees in [0, 90].

    E fixes t only up to sign (SuperGlue / LoFTR convention). A zero t or t_gt gives 0 degrees
    (atan2(0, 0)); callers that must treat pure rotations specially check |t_gt| themselves.

    Args:
      t, t_gt: [..., 3] translations (any scale, broadcast).

    Returns:
      [...] degrees.
    """
    xp = _xp(t, t_gt)
    t, t_gt = xp.asarray(t), xp.asarray(t_gt)
    c = _cross(t, t_gt, xp)
    a = xp.degrees(xp.arctan2(xp.sqrt(xp.sum(c * c, axis=-1)), xp.sum(t * t_gt, axis=-1)))
    return xp.minimum(a, 180.0 - a)


def pose_from_essential_and_matches(
    E: Array, kpts0: Array, kpts1: Array, K0: Array, K1: Array
) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of essential matrices, decomposed with the cheirality test on a pair's finite
    correspondences: the one "finite mask -> normalise -> `pose_from_essential`" path of pool
    errors, `selection.select` and the analyses (NumPy, float64).

    Args:
      E: [..., 3, 3] essential matrices, any (non-zero, finite) scale.
      kpts0, kpts1: [M, 2] correspondences, pixels (non-finite rows are ignored).
      K0, K1: [3, 3] intrinsics, pixels.

    Returns:
      (R [..., 3, 3], t [..., 3] unit), x1 = R x0 + t.
    """
    E = np.asarray(E, dtype=np.float64)
    # Unit scale keeps the SVD well conditioned whatever the hypothesis' arbitrary scale.
    E = E / np.linalg.norm(E, axis=(-2, -1), keepdims=True)
    kpts0 = np.asarray(kpts0, dtype=np.float64).reshape(-1, 2)
    kpts1 = np.asarray(kpts1, dtype=np.float64).reshape(-1, 2)
    finite = np.all(np.isfinite(kpts0), axis=1) & np.all(np.isfinite(kpts1), axis=1)
    R, t, _ = pose_from_essential(E, normalize_points(kpts0[finite], K0),
                                  normalize_points(kpts1[finite], K1))
    return np.asarray(R), np.asarray(t)


def pose_errors_of_fundamentals(
    F: Array, K0: Array, K1: Array, kpts0: Array, kpts1: Array, T_0to1: Array
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth pose errors of a batch of fundamental matrices (NumPy, float64).

    E = K1^T F K0 is decomposed with the cheirality test on the pair's correspondences, then
    compared with the ground-truth pose. Non-finite or all-zero hypotheses get 180 degrees for
    both errors (the worst possible), so they rank last without NaNs.

    Args:
      F: [H, 3, 3] fundamental matrices (pixels).
      K0, K1: [3, 3] intrinsics, pixels.
      kpts0, kpts1: [M, 2] correspondences, pixels (non-finite rows are ignored).
      T_0to1: [4, 4] ground-truth relative pose.

    Returns:
      (err_R [H], err_t [H]) in degrees.
    """
    F = np.asarray(F, dtype=np.float64).reshape(-1, 3, 3)
    K0 = np.asarray(K0, dtype=np.float64)
    K1 = np.asarray(K1, dtype=np.float64)
    T = np.asarray(T_0to1, dtype=np.float64)
    E = essential_from_fundamental(F, K0, K1)
    scale = np.linalg.norm(E.reshape(len(E), 9), axis=-1)
    valid = np.isfinite(scale) & (scale > 0)
    err_R = np.full(len(F), 180.0)
    err_t = np.full(len(F), 180.0)
    if valid.any():
        R, t = pose_from_essential_and_matches(E[valid], kpts0, kpts1, K0, K1)
        err_R[valid] = rotation_error_deg(R, T[:3, :3])
        err_t[valid] = translation_error_deg(t, T[:3, 3])
    return err_R, err_t

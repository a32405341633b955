"""Residuals of two-view hypotheses against correspondences, batched: [H, 3, 3] x [M, 2] -> [H, M].

All residuals are distances in the units of the coordinates (pixels for F; normalised units for E
with normalised coordinates), for the constraint x1^T F x0 = 0:
- `sampson`: the Sampson distance (RE1), the first-order approximation of `reprojection_optimal`.
- `symmetric_epipolar`: SED, sqrt(d(x1, F x0)^2 + d(x0, F^T x1)^2).
- `epipolar`: d(x1, F x0), the distance to the epipolar line in image 1.
- `reprojection_optimal`: RE, sqrt(|x0 - x0'|^2 + |x1 - x1'|^2) for the smallest correction
  (x0', x1') that satisfies the constraint exactly (Lindstrom's two-iteration method, "niter2").

JAX, jit-able; NaN-safe: a residual that cannot be computed (non-finite keypoints or hypotheses, a
zero epipolar line) is +inf, so it is an outlier for every threshold.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _lines(F: jax.Array, x0: jax.Array, x1: jax.Array):
    """Epipolar lines F x0 in image 1 and F^T x1 in image 0 and the constraint x1^T F x0.

    Returns (F normalised [H, 3, 3], l1 [3 x [H, M]], l0 [3 x [H, M]], c [H, M]). Written as
    broadcast multiply-adds rather than einsums: XLA fuses them into one pass over the [H, M]
    grid, where a contraction over 3 elements would run as a slow batched matmul.
    """
    F = jnp.asarray(F)
    dtype = jnp.result_type(F.dtype, jnp.float32)
    F = F.astype(dtype)
    # Residuals are invariant to F's scale; unit Frobenius norm keeps float32 sums well scaled.
    norm = jnp.sqrt(jnp.sum(F * F, axis=(-2, -1), keepdims=True))
    F = F / jnp.where(norm > 0, norm, 1.0)
    x0 = jnp.asarray(x0, dtype)
    x1 = jnp.asarray(x1, dtype)
    u0, v0 = x0[None, :, 0], x0[None, :, 1]  # [1, M]
    u1, v1 = x1[None, :, 0], x1[None, :, 1]
    f = F.reshape(-1, 9)[:, :, None]  # f[:, 3 * i + j] = F_ij, [H, 9, 1]
    l1 = [f[:, 3 * i] * u0 + f[:, 3 * i + 1] * v0 + f[:, 3 * i + 2] for i in range(3)]
    l0 = [f[:, j] * u1 + f[:, 3 + j] * v1 + f[:, 6 + j] for j in range(3)]
    c = l1[0] * u1 + l1[1] * v1 + l1[2]
    return F, l1, l0, c


def _finite_or_inf(r: jax.Array) -> jax.Array:
    return jnp.where(jnp.isfinite(r), r, jnp.inf)


def _safe_div(num: jax.Array, den: jax.Array) -> jax.Array:
    ok = den > 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), jnp.inf)


@jax.jit
def sampson(F: jax.Array, x0: jax.Array, x1: jax.Array) -> jax.Array:
    """Sampson distance |x1^T F x0| / sqrt((F x0)_1^2 + (F x0)_2^2 + (F^T x1)_1^2 + (F^T x1)_2^2).

    Args:
      F: [H, 3, 3] hypotheses; x0, x1: [M, 2] coordinates (pixels or normalised).

    Returns:
      [H, M] distances in the coordinates' units; +inf where undefined.
    """
    _, l1, l0, c = _lines(F, x0, x1)
    den = l1[0] ** 2 + l1[1] ** 2 + l0[0] ** 2 + l0[1] ** 2
    return _finite_or_inf(jnp.sqrt(_safe_div(c * c, den)))


@jax.jit
def symmetric_epipolar(F: jax.Array, x0: jax.Array, x1: jax.Array) -> jax.Array:
    """Symmetric epipolar distance sqrt(d(x1, F x0)^2 + d(x0, F^T x1)^2).

    Args:
      F: [H, 3, 3] hypotheses; x0, x1: [M, 2] coordinates.

    Returns:
      [H, M] distances; +inf where undefined.
    """
    _, l1, l0, c = _lines(F, x0, x1)
    d1 = _safe_div(c * c, l1[0] ** 2 + l1[1] ** 2)
    d0 = _safe_div(c * c, l0[0] ** 2 + l0[1] ** 2)
    return _finite_or_inf(jnp.sqrt(d0 + d1))


@jax.jit
def epipolar(F: jax.Array, x0: jax.Array, x1: jax.Array) -> jax.Array:
    """Distance from x1 to its epipolar line F x0 in image 1.

    Args:
      F: [H, 3, 3] hypotheses; x0, x1: [M, 2] coordinates.

    Returns:
      [H, M] distances; +inf where undefined.
    """
    _, l1, _, c = _lines(F, x0, x1)
    return _finite_or_inf(jnp.sqrt(_safe_div(c * c, l1[0] ** 2 + l1[1] ** 2)))


@jax.jit
def optimal_correction(
    F: jax.Array, x0: jax.Array, x1: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """The smallest correction of each correspondence onto the epipolar geometry (Lindstrom 2010).

    Two iterations of Lindstrom's method; they reach the Hartley-Sturm optimum to near machine
    precision except in contrived configurations, with no polynomial root finding, so it jits.

    Args:
      F: [H, 3, 3] hypotheses; x0, x1: [M, 2] coordinates.

    Returns:
      (x0c [H, M, 2], x1c [H, M, 2]) corrected coordinates with x1c^T F x0c ~ 0 (NaN where the
      residual is undefined).
    """
    Fn, l1, l0, c = _lines(F, x0, x1)
    # The 2x2 block of F that couples the two corrections, each entry [H, 1].
    e00, e01, e10, e11 = Fn[:, 0, 0, None], Fn[:, 0, 1, None], Fn[:, 1, 0, None], Fn[:, 1, 1, None]
    n1x, n1y = l1[0], l1[1]  # gradient of the constraint w.r.t. x1
    n0x, n0y = l0[0], l0[1]  # gradient w.r.t. x0
    a = n1x * (e00 * n0x + e01 * n0y) + n1y * (e10 * n0x + e11 * n0y)
    b = 0.5 * (n1x**2 + n1y**2 + n0x**2 + n0y**2)
    d = jnp.sqrt(jnp.maximum(b * b - a * c, 0.0))
    lam = _safe_div(c, b + d)
    dx1x, dx1y, dx0x, dx0y = lam * n1x, lam * n1y, lam * n0x, lam * n0y
    n1x, n1y = n1x - (e00 * dx0x + e01 * dx0y), n1y - (e10 * dx0x + e11 * dx0y)
    n0x, n0y = n0x - (e00 * dx1x + e10 * dx1y), n0y - (e01 * dx1x + e11 * dx1y)
    lam = lam * _safe_div(2.0 * d, n1x**2 + n1y**2 + n0x**2 + n0y**2)
    x0 = jnp.asarray(x0, Fn.dtype)
    x1 = jnp.asarray(x1, Fn.dtype)
    x0c = jnp.stack([x0[None, :, 0] - lam * n0x, x0[None, :, 1] - lam * n0y], axis=-1)
    x1c = jnp.stack([x1[None, :, 0] - lam * n1x, x1[None, :, 1] - lam * n1y], axis=-1)
    return x0c, x1c


@jax.jit
def reprojection_optimal(F: jax.Array, x0: jax.Array, x1: jax.Array) -> jax.Array:
    """Reprojection error after optimal correction, sqrt(|x0 - x0c|^2 + |x1 - x1c|^2).

    Args:
      F: [H, 3, 3] hypotheses; x0, x1: [M, 2] coordinates.

    Returns:
      [H, M] distances; +inf where undefined.
    """
    x0c, x1c = optimal_correction(F, x0, x1)
    dtype = x0c.dtype
    d0 = x0c - jnp.asarray(x0, dtype)[None]
    d1 = x1c - jnp.asarray(x1, dtype)[None]
    return _finite_or_inf(jnp.sqrt(jnp.sum(d0 * d0, -1) + jnp.sum(d1 * d1, -1)))

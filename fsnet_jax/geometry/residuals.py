"""Residuals of two-view hypotheses against correspondences, batched: [H, 3, 3] x [M, 2] -> [H, M].

All residuals are distances in the units of the coordinates (pixels for F; normalised units for E
with normalised coordinates), for the constraint x1^T F x0 = 0:
- `sampson`: the Sampson distance (RE1), the first-order approximation of the reprojection error
  (|`two_view.sampson_signed`|).
- `symmetric_epipolar`: SED, sqrt(d(x1, F x0)^2 + d(x0, F^T x1)^2).
- `epipolar`: d(x1, F x0), the distance to the epipolar line in image 1.

JAX, jit-able; NaN-safe: a residual that cannot be computed (non-finite keypoints or hypotheses, a
zero epipolar line) is +inf, so it is an outlier for every threshold.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from fsnet_jax.geometry.two_view import epipolar_lines, sampson_signed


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
    return _finite_or_inf(jnp.abs(sampson_signed(jnp.asarray(F), x0, x1)))


def _squared_line_distance(c: jax.Array, line: list) -> jax.Array:
    """d^2 of a point to a line (a, b, .) given c = the line at the point: c^2 / (a^2 + b^2)."""
    return _safe_div(c * c, line[0] ** 2 + line[1] ** 2)


@jax.jit
def symmetric_epipolar(F: jax.Array, x0: jax.Array, x1: jax.Array) -> jax.Array:
    """SED sqrt(d(x1, F x0)^2 + d(x0, F^T x1)^2) of [H, 3, 3] hypotheses at [M, 2] coordinates:
    [H, M] distances in the coordinates' units, +inf where undefined."""
    l1, l0, c = epipolar_lines(jnp.asarray(F), x0, x1)
    return _finite_or_inf(jnp.sqrt(_squared_line_distance(c, l0)
                                   + _squared_line_distance(c, l1)))


@jax.jit
def epipolar(F: jax.Array, x0: jax.Array, x1: jax.Array) -> jax.Array:
    """d(x1, F x0), the distance from x1 to its epipolar line in image 1, of [H, 3, 3] hypotheses
    at [M, 2] coordinates: [H, M] distances in the coordinates' units, +inf where undefined."""
    l1, _, c = epipolar_lines(jnp.asarray(F), x0, x1)
    return _finite_or_inf(jnp.sqrt(_squared_line_distance(c, l1)))

"""Dense ground-truth correspondences from a depth map, intrinsics and the relative pose.

Pixel convention (OpenCV, LoFTR): integer pixel coordinates are pixel centres, x to the right,
y down; `depth[v, u]` is the depth (along the optical axis) at pixel (u, v). Depth units must
match the units of the translation in `T_0to1` (metres for ScanNet: its millimetres / 1000).
A depth of 0, a negative depth or NaN means "no depth".
"""

from __future__ import annotations

import numpy as np

# The chunk sizes of `mean_dense_residual`: powers of two from MIN to MAX correspondences, so
# that a whole job compiles each residual a handful of times.
MIN_RESIDUAL_CHUNK = 1024
MAX_RESIDUAL_CHUNK = 16384


def _check_matrix(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    value = np.asarray(value, dtype=np.float64)
    if value.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {value.shape}")
    return value


def _check_depth(name: str, value: np.ndarray) -> np.ndarray:
    value = np.asarray(value, dtype=np.float64)
    if value.ndim != 2:
        raise ValueError(f"{name}: expected a [H, W] depth map, got shape {value.shape}")
    return value


def dense_correspondences(depth0: np.ndarray, K0: np.ndarray, K1: np.ndarray,
                          T_0to1: np.ndarray, depth1: np.ndarray | None = None, step: int = 8,
                          rel_depth_tol: float = 0.2, image_shape1: tuple[int, int] | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Warps a regular grid of view-0 pixels with depth into view 1.

    Each grid pixel with valid depth is back-projected, moved by `T_0to1` (x1 = R x0 + t) and
    projected with `K1`. It is kept when it lands in front of camera 1 and inside view 1 and, if
    `depth1` is given, when view 1's depth at the nearest pixel agrees with the warped depth:
    |z_warped - depth1| / depth1 < `rel_depth_tol` (the LoFTR occlusion check, tolerance 0.2).

    Args:
      depth0: [H0, W0] depth of view 0 (0 / NaN = no depth).
      K0, K1: [3, 3] intrinsics in pixels.
      T_0to1: [4, 4] (or [3, 4]) relative pose, camera-0 to camera-1 coordinates.
      depth1: optional [H1, W1] depth of view 1 for the consistency check.
      step: grid spacing in pixels; the grid starts at step // 2 in both axes.
      rel_depth_tol: relative depth tolerance of the consistency check (unitless).
      image_shape1: (H1, W1) of view 1; defaults to depth1's shape, else depth0's.

    Returns:
      (kpts0 [M, 2], kpts1 [M, 2]) float64 pixel coordinates (x, y); M may be 0.
    """
    depth0 = _check_depth("depth0", depth0)
    if int(step) < 1:
        raise ValueError(f"step: expected a positive integer, got {step}")
    h0, w0 = depth0.shape
    step = int(step)
    vs, us = np.meshgrid(
        np.arange(step // 2, h0, step), np.arange(step // 2, w0, step), indexing="ij"
    )
    grid = np.stack([us.ravel(), vs.ravel()], axis=1).astype(np.float64)
    warped = warp_pixels(grid, depth0, K0, K1, T_0to1, depth1, rel_depth_tol, image_shape1)
    keep = np.isfinite(warped[:, 0])
    return grid[keep], warped[keep]


def warp_pixels(pixels0: np.ndarray, depth0: np.ndarray, K0: np.ndarray, K1: np.ndarray,
                T_0to1: np.ndarray, depth1: np.ndarray | None = None, rel_depth_tol: float = 0.2,
                image_shape1: tuple[int, int] | None = None) -> np.ndarray:
    """Where view-0 pixels land in view 1, through view 0's depth at the nearest pixel.

    The rules of `dense_correspondences` (in front of camera 1, inside view 1, and with `depth1`
    the LoFTR depth-consistency check), for any points instead of a grid.

    Args:
      pixels0: [M, 2] (x, y) view-0 pixels; points off view 0 have no depth.
      depth0, K0, K1, T_0to1, depth1, rel_depth_tol, image_shape1: as `dense_correspondences`.

    Returns:
      [M, 2] float64 view-1 pixels (x, y), NaN rows for points without a correspondence.

    Raises:
      ValueError naming the argument whose shape is wrong.
    """
    depth0 = _check_depth("depth0", depth0)
    K0 = _check_matrix("K0", K0, (3, 3))
    K1 = _check_matrix("K1", K1, (3, 3))
    T = np.asarray(T_0to1, dtype=np.float64)
    if T.shape not in ((4, 4), (3, 4)):
        raise ValueError(f"T_0to1: expected shape (4, 4) or (3, 4), got {T.shape}")
    if depth1 is not None:
        depth1 = _check_depth("depth1", depth1)
    R, t = T[:3, :3], T[:3, 3]
    if image_shape1 is None:
        image_shape1 = depth1.shape if depth1 is not None else depth0.shape
    h1, w1 = int(image_shape1[0]), int(image_shape1[1])
    h0, w0 = depth0.shape
    pixels0 = np.asarray(pixels0, dtype=np.float64).reshape(-1, 2)
    out = np.full(pixels0.shape, np.nan)
    with np.errstate(invalid="ignore"):
        ui0, vi0 = np.rint(pixels0[:, 0]), np.rint(pixels0[:, 1])
        on_view = (ui0 >= 0) & (ui0 < w0) & (vi0 >= 0) & (vi0 < h0)
    z0 = np.zeros(len(pixels0))
    z0[on_view] = depth0[vi0[on_view].astype(np.int64), ui0[on_view].astype(np.int64)]
    # `> 0` is False for NaN, so NaN depth is dropped here too.
    has_depth = on_view & (z0 > 0)
    us, vs, z0 = pixels0[has_depth, 0], pixels0[has_depth, 1], z0[has_depth]

    pix0 = np.stack([us, vs, np.ones_like(us)], axis=0).astype(np.float64)
    X0 = np.linalg.solve(K0, pix0) * z0  # [3, M] camera-0 coordinates
    X1 = R @ X0 + t[:, None]
    z1 = X1[2]
    in_front = z1 > 1e-9
    proj = K1 @ X1
    with np.errstate(divide="ignore", invalid="ignore"):
        u1 = proj[0] / proj[2]
        v1 = proj[1] / proj[2]
    # Inside means the nearest pixel exists, so that the depth look-up below is defined.
    inside = in_front & (u1 > -0.5) & (u1 < w1 - 0.5) & (v1 > -0.5) & (v1 < h1 - 0.5)
    keep = inside
    if depth1 is not None:
        ui = np.clip(np.rint(np.where(inside, u1, 0)), 0, w1 - 1).astype(np.int64)
        vi = np.clip(np.rint(np.where(inside, v1, 0)), 0, h1 - 1).astype(np.int64)
        d1 = depth1[vi, ui]
        with np.errstate(divide="ignore", invalid="ignore"):
            consistent = (d1 > 0) & (np.abs(z1 - d1) < rel_depth_tol * d1)
        keep = keep & consistent
    rows = np.flatnonzero(has_depth)[keep]
    out[rows, 0], out[rows, 1] = u1[keep], v1[keep]
    return out


def mean_dense_residual(residual, fundamentals: np.ndarray, dense0: np.ndarray,
                        dense1: np.ndarray) -> np.ndarray:
    """Mean of a residual over dense ground-truth correspondences, per hypothesis: RE1 with
    `residuals.sampson` (the pools' `re1`), or SED / epipolar distance for the analyses.

    Args:
      residual: a `fsnet_jax.geometry.residuals` function ([H, 3, 3], [M, 2], [M, 2] -> [H, M]).
      fundamentals: [H, 3, 3] hypotheses, pixels.
      dense0, dense1: [M, 2] dense correspondences (`dense_correspondences`), pixels.

    Returns:
      [H] float64 pixels: the mean over the finite residuals; +inf when none is finite or there
      is no dense correspondence.
    """
    if len(dense0) == 0 or len(fundamentals) == 0:
        return np.full(len(fundamentals), np.inf)
    # The residuals are jit-compiled per shape and every pair has its own M (a compilation,
    # ~0.1 s, a pair): they run on chunks of a few fixed sizes instead, NaN-padded (residual
    # +inf, left out), which also bounds the memory of large images to [H, MAX_CHUNK].
    m = len(dense0)
    chunk = min(MAX_RESIDUAL_CHUNK, max(MIN_RESIDUAL_CHUNK, 1 << (m - 1).bit_length()))
    padded = -(-m // chunk) * chunk
    x0 = np.full((padded, 2), np.nan, np.float32)
    x1 = np.full((padded, 2), np.nan, np.float32)
    x0[:m], x1[:m] = dense0, dense1
    F = np.asarray(fundamentals, np.float32)
    total = np.zeros(len(F))
    count = np.zeros(len(F), np.int64)
    for start in range(0, padded, chunk):
        r = np.asarray(residual(F, x0[start:start + chunk], x1[start:start + chunk]),
                       dtype=np.float64)[:, :m - start]
        finite = np.isfinite(r)
        count += finite.sum(axis=1)
        total += np.where(finite, r, 0.0).sum(axis=1)
    return np.where(count > 0, total / np.maximum(count, 1), np.inf)

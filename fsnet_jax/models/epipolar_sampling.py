"""Where FSNet samples image B's feature map along the epipolar line of each query point of image A.

Coordinates: "feature-map pixels" index the 1/4-resolution map (x right, y down); "original pixels"
are those of the image before centre crop and resize. A feature-map point p maps to the original
image as p / s + disp and back as (q - disp) * s, with s = (network scale) / 4 per axis, the crop
offset `disp` and the resize factor `scale` in the official convention (see
`fsnet_jax.preprocessing`).

The official rule (reproduced here wherever it is well conditioned): intersect the line with the
four borders of the map, start at the left-most intersection that lies on the map (x in [0, W) for
the top/bottom borders, y in [0, H) for the left/right ones), and walk D points to the right with a
fixed step length along the line. The official code computes the points as y = m x + k, which loses
all precision for (near-)vertical lines; here the start point and the walking direction come from
the line's homogeneous coordinates instead, so vertical lines are sampled along their direction
(top to bottom when exactly vertical) and stay finite. Lines that meet no border on the map start
at x = 2W, off the map, and sample zeros.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def query_grid(map_size: int, step: int) -> np.ndarray:
    """Query points of the epipolar attention.

    Args:
      map_size: side of the (square) feature map, feature-map pixels.
      step: grid step, feature-map pixels.
    Returns:
      [(map_size // step) ** 2, 2] float32 (x, y) feature-map pixels, x varying fastest.
    """
    idx = np.arange(0, map_size, step, dtype=np.float32)[: map_size // step]
    ys, xs = np.meshgrid(idx, idx, indexing="ij")
    return np.stack([xs.ravel(), ys.ravel()], axis=-1)


def epipolar_line_samples(fundamental: jnp.ndarray, query_xy: jnp.ndarray, disp_a: jnp.ndarray,
                          map_scale_a: jnp.ndarray, disp_b: jnp.ndarray, map_scale_b: jnp.ndarray,
                          map_hw: tuple[int, int], num_samples: int, spacing: jnp.ndarray
                          ) -> jnp.ndarray:
    """Sampling positions along the epipolar lines l = F x_A in image B.

    Args:
      fundamental: [3, 3] F mapping original-pixel points of A to lines in original pixels of B.
      query_xy: [Q, 2] query points, feature-map pixels of A.
      disp_a, disp_b: [2] crop offsets (x, y), original pixels.
      map_scale_a, map_scale_b: [2] feature-map pixels per original pixel (image scale / 4).
      map_hw: (H, W) of B's feature map.
      num_samples: D.
      spacing: scalar step between samples, original pixels of B.
    Returns:
      [Q, D, 2] (x, y) positions in B's feature map, feature-map pixels. Finite whenever F is.
    """
    h, w = map_hw
    dtype = jnp.result_type(fundamental, jnp.float32)
    fundamental = fundamental.astype(dtype)
    pa = query_xy.astype(dtype) / map_scale_a + disp_a
    lines = pa @ fundamental[:, :2].T + fundamental[:, 2]  # [Q, 3]: rows (a, b, c) of F [x, y, 1]
    a, b, c = lines[:, 0], lines[:, 1], lines[:, 2]

    sx, sy = map_scale_b[0], map_scale_b[1]
    dx, dy = disp_b[0], disp_b[1]
    # The map's borders, in original pixels of B.
    x_left, x_right = dx, w / sx + dx
    y_top, y_bottom = dy, h / sy + dy

    # Division by zero gives inf or NaN, which the range checks below reject.
    y_at_left = -(a * x_left + c) / b
    y_at_right = -(a * x_right + c) / b
    x_at_top = -(b * y_top + c) / a
    x_at_bottom = -(b * y_bottom + c) / a

    # Candidate start points, feature-map pixels: [Q, 4, 2].
    def to_map_x(x):
        return (x - dx) * sx

    def to_map_y(y):
        return (y - dy) * sy

    cand_x = jnp.stack([jnp.zeros_like(a), jnp.full_like(a, float(w)), to_map_x(x_at_top),
                        to_map_x(x_at_bottom)], axis=-1)
    cand_y = jnp.stack([to_map_y(y_at_left), to_map_y(y_at_right), jnp.zeros_like(a),
                        jnp.full_like(a, float(h))], axis=-1)
    on_x_border = (cand_y[:, :2] >= 0) & (cand_y[:, :2] < h)
    on_y_border = (cand_x[:, 2:] >= 0) & (cand_x[:, 2:] < w)
    valid = jnp.concatenate([on_x_border, on_y_border], axis=-1)

    # Walking direction in original pixels: the line's direction, oriented left to right as in the
    # official code; straight down for an exactly vertical line (b == 0), so that F and -F agree.
    norm = jnp.sqrt(a * a + b * b)
    sign = jnp.where(b < 0, -1.0, 1.0).astype(dtype)
    safe_norm = jnp.where(norm > 0, norm, 1.0)
    dir_x = jnp.where(b == 0, 0.0, sign * b / safe_norm)
    dir_y = jnp.where(b == 0, 1.0, -sign * a / safe_norm)

    # Among the valid intersections the start is the first one met walking along the line. For
    # lines that are not vertical this is the official smallest-x rule; for vertical ones it is its
    # well-conditioned limit.
    along = cand_x * (dir_x * sx)[:, None] + cand_y * (dir_y * sy)[:, None]
    along = jnp.where(valid, jnp.nan_to_num(along, nan=jnp.inf), jnp.inf)
    first = jnp.argmin(along, axis=-1)
    any_valid = valid.any(axis=-1)
    take = lambda v: jnp.take_along_axis(v, first[:, None], axis=-1)[:, 0]  # noqa: E731
    x0 = jnp.where(any_valid, take(cand_x), 2.0 * w)
    y0 = jnp.where(any_valid, take(cand_y), 0.0)

    steps = jnp.arange(num_samples, dtype=dtype) * spacing
    xs = x0[:, None] + steps[None, :] * (dir_x * sx)[:, None]
    ys = y0[:, None] + steps[None, :] * (dir_y * sy)[:, None]
    return jnp.stack([xs, ys], axis=-1)


def bilinear_taps(positions: jnp.ndarray, map_hw: tuple[int, int]
                  ) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The four bilinear taps (align_corners=True, zero padding) of each position.

    Args:
      positions: [..., 2] (x, y) feature-map pixels; NaN or far-away points sample zeros.
      map_hw: (H, W) of the sampled map.
    Returns:
      (indices, weights), each [..., 4]: flat indices y * W + x into the map (clipped into range)
      and the bilinear weights, zero for taps outside the map.
    """
    h, w = map_hw
    x, y = positions[..., 0], positions[..., 1]
    # Same clamp as grid_sample's normalised coordinates in [-2, 2]: only affects points far off
    # the map (which sample zeros anyway) and keeps inf out of the integer conversion.
    x = jnp.clip(jnp.nan_to_num(x, nan=-w), -(w - 1) / 2.0, 1.5 * (w - 1))
    y = jnp.clip(jnp.nan_to_num(y, nan=-h), -(h - 1) / 2.0, 1.5 * (h - 1))
    x0, y0 = jnp.floor(x), jnp.floor(y)
    fx, fy = x - x0, y - y0
    x0i, y0i = x0.astype(jnp.int32), y0.astype(jnp.int32)
    idx, wts = [], []
    for oy, wy in ((0, 1.0 - fy), (1, fy)):
        for ox, wx in ((0, 1.0 - fx), (1, fx)):
            xi, yi = x0i + ox, y0i + oy
            inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            idx.append(jnp.clip(yi, 0, h - 1) * w + jnp.clip(xi, 0, w - 1))
            wts.append(jnp.where(inside, wx * wy, 0.0))
    return jnp.stack(idx, axis=-1), jnp.stack(wts, axis=-1)

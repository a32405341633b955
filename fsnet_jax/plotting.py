"""Pictures of two-view geometry on an image pair, side by side (BGR canvases for `cv2.imwrite`).

- `draw_epipolar_lines`: grid points of each image and their epipolar lines in the other
  (`fsnet-jax score --plot`).
- `draw_estimate`: an estimate's inlier matches, outliers and the epipolar lines of some inliers
  (`fsnet-jax estimate --plot`).
Lines are clipped to the image by `_line_endpoints`, the one clipping routine.
"""

from __future__ import annotations

import cv2
import numpy as np

from fsnet_jax.deprecations import renamed_keywords


def _line_endpoints(line: np.ndarray, width: int, height: int) -> tuple[tuple, tuple] | None:
    """Where the line a x + b y + c = 0 crosses the image rectangle (pixels), or None."""
    a, b, c = (float(v) for v in line)
    pts = []
    if abs(b) > 1e-12:
        for x in (0.0, width - 1.0):
            y = -(a * x + c) / b
            if 0 <= y <= height - 1:
                pts.append((x, y))
    if abs(a) > 1e-12:
        for y in (0.0, height - 1.0):
            x = -(b * y + c) / a
            if 0 <= x <= width - 1:
                pts.append((x, y))
    if len(pts) < 2:
        return None
    pts.sort()
    return pts[0], pts[-1]


def _side_by_side(a: np.ndarray, b: np.ndarray, gap: int) -> tuple[np.ndarray, int, int, int]:
    """(canvas, row offset of a, row offset of b, column of b): a and b (BGR) on a white canvas,
    vertically centred, `gap` white columns apart."""
    h = max(a.shape[0], b.shape[0])
    off_a, off_b, dx = (h - a.shape[0]) // 2, (h - b.shape[0]) // 2, a.shape[1] + gap
    canvas = np.full((h, dx + b.shape[1], 3), 255, np.uint8)
    canvas[off_a:off_a + a.shape[0], :a.shape[1]] = a
    canvas[off_b:off_b + b.shape[0], dx:] = b
    return canvas, off_a, off_b, dx


@renamed_keywords(image_a="image0", image_b="image1")
def draw_epipolar_lines(image0: np.ndarray, image1: np.ndarray, fundamental: np.ndarray,
                        grid: tuple[int, int] = (4, 3), gap: int = 20) -> np.ndarray:
    """Both images side by side: grid points of each image and their epipolar lines in the other.

    Args:
      image0, image1: HxWx3 uint8 RGB.
      fundamental: [3, 3] with x1^T F x0 = 0, pixels.
      grid: (columns, rows) of query points per image.
      gap: white pixels between the two images.
    Returns:
      HxWx3 uint8 BGR canvas (ready for `cv2.imwrite`). Points in A and their lines in B are drawn
      with filled circles; points in B and their lines in A with hollow ones, same colour per pair.
    """
    fundamental = np.asarray(fundamental, np.float64)
    a = cv2.cvtColor(np.ascontiguousarray(image0), cv2.COLOR_RGB2BGR)
    b = cv2.cvtColor(np.ascontiguousarray(image1), cv2.COLOR_RGB2BGR)
    rng = np.random.default_rng(0)  # fixed colours: the same picture for the same input
    thickness = max(1, round(max(a.shape[:2] + b.shape[:2]) / 400))

    def draw(src, dst, mat, filled):
        h, w = src.shape[:2]
        xs = (np.arange(grid[0]) + 0.5) * w / grid[0]
        ys = (np.arange(grid[1]) + 0.5) * h / grid[1]
        for y in ys:
            for x in xs:
                colour = tuple(int(v) for v in rng.integers(40, 230, 3))
                cv2.circle(src, (int(x), int(y)), 4 * thickness, colour,
                           -1 if filled else thickness, cv2.LINE_AA)
                ends = _line_endpoints(mat @ np.array([x, y, 1.0]), dst.shape[1], dst.shape[0])
                if ends is not None:
                    p0, p1 = ((int(round(u)), int(round(v))) for u, v in ends)
                    cv2.line(dst, p0, p1, colour, thickness, cv2.LINE_AA)

    if np.all(np.isfinite(fundamental)):
        draw(a, b, fundamental, True)
        draw(b, a, fundamental.T, False)
    return _side_by_side(a, b, gap)[0]


@renamed_keywords(image_a="image0", image_b="image1")
def draw_estimate(image0: np.ndarray, image1: np.ndarray, kpts0: np.ndarray,
                  kpts1: np.ndarray, inlier_mask: np.ndarray, fundamental: np.ndarray | None,
                  max_lines: int = 12, gap: int = 20) -> np.ndarray:
    """Both images side by side: inlier matches (green), outliers (red dots), epipolar lines.

    Args:
      image0, image1: HxWx3 uint8 RGB.
      kpts0, kpts1: [M, 2] matches, pixels; inlier_mask: [M] bool.
      fundamental: [3, 3] x1^T F x0 = 0 in pixels, or None (no lines, e.g. a failed estimate).
      max_lines: inliers (evenly spread over the list) whose epipolar lines are drawn in the other
        image, in the colour of their point.

    Returns:
      HxWx3 uint8 BGR canvas for `atomic_io.write_image`.
    """
    a = cv2.cvtColor(np.ascontiguousarray(image0), cv2.COLOR_RGB2BGR)
    b = cv2.cvtColor(np.ascontiguousarray(image1), cv2.COLOR_RGB2BGR)
    canvas, off_a, off_b, dx = _side_by_side(a, b, gap)
    thickness = max(1, round(max(canvas.shape[:2]) / 800))
    inl = np.flatnonzero(inlier_mask)
    out = np.flatnonzero(~np.asarray(inlier_mask, bool))

    def pa(p):
        return int(round(p[0])), int(round(p[1])) + off_a

    def pb(p):
        return int(round(p[0])) + dx, int(round(p[1])) + off_b

    for i in out:
        cv2.circle(canvas, pa(kpts0[i]), 2 * thickness, (0, 0, 220), -1, cv2.LINE_AA)
        cv2.circle(canvas, pb(kpts1[i]), 2 * thickness, (0, 0, 220), -1, cv2.LINE_AA)
    for i in inl:
        cv2.line(canvas, pa(kpts0[i]), pb(kpts1[i]), (0, 180, 0), thickness, cv2.LINE_AA)
    if fundamental is not None and len(inl):
        F = np.asarray(fundamental, np.float64)
        rng = np.random.default_rng(0)  # fixed colours: the same picture for the same input
        chosen = inl[np.linspace(0, len(inl) - 1, min(max_lines, len(inl))).astype(int)]
        for i in chosen:
            colour = tuple(int(v) for v in rng.integers(40, 230, 3))
            line_b = _line_endpoints(F @ np.r_[kpts0[i], 1.0], b.shape[1], b.shape[0])
            line_a = _line_endpoints(F.T @ np.r_[kpts1[i], 1.0], a.shape[1], a.shape[0])
            if line_b is not None:
                cv2.line(canvas, pb(line_b[0]), pb(line_b[1]), colour, thickness, cv2.LINE_AA)
            if line_a is not None:
                cv2.line(canvas, pa(line_a[0]), pa(line_a[1]), colour, thickness, cv2.LINE_AA)
            cv2.circle(canvas, pa(kpts0[i]), 4 * thickness, colour, -1, cv2.LINE_AA)
            cv2.circle(canvas, pb(kpts1[i]), 4 * thickness, colour, -1, cv2.LINE_AA)
    return canvas

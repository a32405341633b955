"""Pictures of epipolar geometry: the lines of a fundamental matrix drawn on an image pair."""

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
    h = max(a.shape[0], b.shape[0])
    canvas = np.full((h, a.shape[1] + gap + b.shape[1], 3), 255, np.uint8)
    canvas[(h - a.shape[0]) // 2:(h - a.shape[0]) // 2 + a.shape[0], :a.shape[1]] = a
    canvas[(h - b.shape[0]) // 2:(h - b.shape[0]) // 2 + b.shape[0], a.shape[1] + gap:] = b
    return canvas

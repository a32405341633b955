"""Picture of a two-view estimate: inlier matches and their epipolar lines on both images."""

from __future__ import annotations

import numpy as np

from fsnet_jax.deprecations import renamed_keywords


def _clipped_line(line: np.ndarray, width: int, height: int):
    """Endpoints of a x + b y + c = 0 inside a width x height image, or None."""
    import cv2

    a, b, c = (float(v) for v in line)
    n = np.hypot(a, b)
    if n < 1e-12:
        return None
    # The foot of the perpendicular from the centre plus/minus a long direction, then clipped.
    cx, cy = width / 2.0, height / 2.0
    d = (a * cx + b * cy + c) / n
    px, py = cx - d * a / n, cy - d * b / n
    span = 4.0 * (width + height)
    p0 = (int(round(px - span * b / n)), int(round(py + span * a / n)))
    p1 = (int(round(px + span * b / n)), int(round(py - span * a / n)))
    ok, q0, q1 = cv2.clipLine((0, 0, width, height), p0, p1)
    return (q0, q1) if ok else None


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
    import cv2

    a = cv2.cvtColor(np.ascontiguousarray(image0), cv2.COLOR_RGB2BGR)
    b = cv2.cvtColor(np.ascontiguousarray(image1), cv2.COLOR_RGB2BGR)
    h = max(a.shape[0], b.shape[0])
    off_a = (h - a.shape[0]) // 2
    off_b = (h - b.shape[0]) // 2
    dx = a.shape[1] + gap
    canvas = np.full((h, a.shape[1] + gap + b.shape[1], 3), 255, np.uint8)
    canvas[off_a:off_a + a.shape[0], :a.shape[1]] = a
    canvas[off_b:off_b + b.shape[0], dx:] = b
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
            line_b = _clipped_line(F @ np.r_[kpts0[i], 1.0], b.shape[1], b.shape[0])
            line_a = _clipped_line(F.T @ np.r_[kpts1[i], 1.0], a.shape[1], a.shape[0])
            if line_b is not None:
                cv2.line(canvas, pb(line_b[0]), pb(line_b[1]), colour, thickness, cv2.LINE_AA)
            if line_a is not None:
                cv2.line(canvas, pa(line_a[0]), pa(line_a[1]), colour, thickness, cv2.LINE_AA)
            cv2.circle(canvas, pa(kpts0[i]), 4 * thickness, colour, -1, cv2.LINE_AA)
            cv2.circle(canvas, pb(kpts1[i]), 4 * thickness, colour, -1, cv2.LINE_AA)
    return canvas

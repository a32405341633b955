"""`fsnet_jax.plotting`: the line clipping both pictures use, and the pictures' layout."""

import numpy as np
import pytest

from fsnet_jax.plotting import _line_endpoints, draw_epipolar_lines, draw_estimate


def test_lines_are_clipped_to_the_image():
    # x = 10 (vertical), y = x (diagonal), a line outside the image, and no line at all.
    assert _line_endpoints(np.array([1.0, 0.0, -10.0]), 64, 48) == ((10.0, 0.0), (10.0, 47.0))
    (x0, y0), (x1, y1) = _line_endpoints(np.array([1.0, -1.0, 0.0]), 64, 48)
    assert (x0, y0) == (0.0, 0.0) and (x1, y1) == pytest.approx((47.0, 47.0))
    assert _line_endpoints(np.array([0.0, 1.0, 100.0]), 64, 48) is None
    assert _line_endpoints(np.array([0.0, 0.0, 1.0]), 64, 48) is None


def test_pictures_put_both_images_side_by_side():
    a = np.zeros((48, 64, 3), np.uint8)
    b = np.zeros((40, 50, 3), np.uint8)
    F = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # rectified: y1 = y0
    assert draw_epipolar_lines(a, b, F, gap=10).shape == (48, 64 + 10 + 50, 3)
    k = np.array([[10.0, 20.0], [30.0, 25.0], [5.0, 5.0]])
    canvas = draw_estimate(a, b, k, k, np.array([True, True, False]), F, gap=10)
    assert canvas.shape == (48, 124, 3)
    assert draw_estimate(a, b, k, k, np.zeros(3, bool), None).shape == (48, 134, 3)

"""Line coverage and the depth-derived feature-map matches, on a pair whose lines are known."""

import numpy as np
import pytest

from fsnet_jax.config import official_model_config
from fsnet_jax.training.line_coverage import (
    feature_map_matches,
    flat_match_indices,
    line_coverage,
    warn_if_low,
)

SIZE = 64  # original images are 64 x 64: scale 1, no crop, so map pixel p is original pixel 4p
FOCAL, DEPTH = 64.0, 2.0
# The second camera moves sideways so that every point moves 4 original pixels = 1 map pixel
# to the left: horizontal epipolar lines through each query's row.
BASELINE = 4.0 * DEPTH / FOCAL


def sideways_pair() -> dict:
    K = np.array([[FOCAL, 0, 31.5], [0, FOCAL, 31.5], [0, 0, 1]])
    T = np.eye(4)
    T[0, 3] = -BASELINE  # x_b = x_a - baseline: the camera moved +baseline along x
    depth = np.full((SIZE, SIZE), DEPTH, np.float32)
    return {"K0": K, "K1": K, "T_0to1": T, "depth0": depth, "depth1": depth}


def model_config(num_samples: int, spacing: float):
    c = official_model_config()
    c.image_size, c.num_samples, c.sample_spacing = SIZE, num_samples, spacing
    return c


def test_feature_map_matches_follow_the_disparity():
    p = sideways_pair()
    disp, scale = np.zeros(2, np.float32), np.ones(2, np.float32)
    points = np.array([[0.0, 3.0], [5.0, 7.0], [15.0, 0.0]])
    m = feature_map_matches(points, p["depth0"], p["K0"], p["K1"], p["T_0to1"], disp, scale,
                            disp, scale, 16, p["depth1"])
    assert np.isnan(m[0]).all()  # its match lands left of the image
    np.testing.assert_allclose(m[1:], [[4.0, 7.0], [14.0, 0.0]], atol=1e-9)
    np.testing.assert_array_equal(flat_match_indices(m, 16), [-1, 7 * 16 + 4, 14])


def test_occluded_matches_are_dropped():
    p = sideways_pair()
    disp, scale = np.zeros(2, np.float32), np.ones(2, np.float32)
    occluder = np.full((SIZE, SIZE), 0.5 * DEPTH, np.float32)  # B sees something much closer
    m = feature_map_matches(np.array([[5.0, 7.0]]), p["depth0"], p["K0"], p["K1"], p["T_0to1"],
                            disp, scale, disp, scale, 16, occluder)
    assert np.isnan(m).all()


def test_coverage_of_short_and_long_sampling():
    # 15 samples 8 official pixels apart at 64 px: steps of 0.5 map pixels from x = 0 to x = 7,
    # so matches up to x = 8 are within 1 map pixel. A -> B: queries x = 0, 2, .., 14 match at
    # x - 1 (x = -1 is off the map): 4 of 7 per row covered; B -> A: matches x + 1 = 1, .., 15,
    # 4 of 8 covered. 8 rows each: (32 + 32) / (56 + 64).
    short = line_coverage(model_config(15, 8.0), [sideways_pair()])
    assert (short["covered"], short["matches"]) == (64, 120)
    assert short["coverage"] == pytest.approx(64 / 120)
    # 16 samples 24 pixels apart: steps of 1.5 map pixels to x = 22.5, every match covered.
    long = line_coverage(model_config(16, 24.0), [sideways_pair()])
    assert (long["covered"], long["matches"]) == (120, 120)


def test_low_coverage_warns_and_full_coverage_does_not():
    with pytest.warns(UserWarning, match="num_samples"):
        assert warn_if_low({"coverage": 0.5}, "configs/x.py")
    assert not warn_if_low({"coverage": 0.99}, "configs/x.py")
    assert not warn_if_low({"coverage": float("nan")}, "configs/x.py")


def test_official_sampling_is_unchanged():
    c = official_model_config()
    assert (c.image_size, c.num_samples, c.sample_spacing, c.resize) == (256, 45, 8.0, "bilinear")

"""Overlap from depth: handcrafted geometry with known answers, occlusion, direction, filtering."""

import numpy as np
import pytest

from fsnet_jax.data.overlap import overlap_from_depth, pair_overlap
from fsnet_jax.data.pair import PairRecord

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
H, W = 48, 64


def _translation(tx, ty=0.0, tz=0.0):
    T = np.eye(4)
    T[:3, 3] = tx, ty, tz
    return T


def test_identity_pose_sees_everything_and_no_depth_sees_nothing():
    depth = np.full((H, W), 3.0)
    assert overlap_from_depth(depth, depth, K, K, np.eye(4)) == 1.0
    assert overlap_from_depth(np.zeros((H, W)), depth, K, K, np.eye(4)) == 0.0


def test_sideways_translation_gives_the_visible_fraction_of_columns():
    # A fronto-parallel wall at 2 m; moving camera 1 by +0.5 m in x shifts view 0's pixels by
    # -f * 0.5 / 2 = -25 px in view 1: columns u < 25 fall outside (u - 25 <= -0.5).
    depth = np.full((H, W), 2.0)
    T = _translation(-0.5)  # x1 = x0 - 0.5: camera 1 sits 0.5 m to the right
    expected = (W - 25) / W
    assert overlap_from_depth(depth, depth, K, K, T) == pytest.approx(expected)
    # Without view 1's depth only the image bounds count: the same answer for a plain wall.
    assert overlap_from_depth(depth, None, K, K, T) == pytest.approx(expected)


def test_unknown_depth_pixels_are_not_counted_in_the_denominator():
    depth = np.full((H, W), 2.0)
    depth[:, : W // 2] = 0.0  # left half has no depth
    depth[0, -1] = np.nan
    T = _translation(-0.5)
    # Columns 32..63 with depth all land inside view 1 (32 - 25 > -0.5); the NaN pixel is not
    # counted at all, so every counted pixel is seen.
    assert overlap_from_depth(depth, np.full((H, W), 2.0), K, K, T) == pytest.approx(1.0)
    # View 1's own missing depth hides what lands there (columns 32..56 land on u1 < 32).
    # (7 columns of 48 rows, less the NaN pixel) / (32 columns of 48 rows, less the NaN pixel).
    assert overlap_from_depth(depth, depth, K, K, T) == pytest.approx((7 * H - 1) / (32 * H - 1))


def test_occluder_in_view_1_removes_hidden_points():
    depth0 = np.full((H, W), 2.0)
    depth1 = np.full((H, W), 2.0)
    depth1[:, 40:] = 1.0  # something 1 m in front of the wall covers view 1's right side
    ov = overlap_from_depth(depth0, depth1, K, K, np.eye(4))
    assert ov == pytest.approx(40 / W)
    # A looser tolerance than the 50 % depth gap accepts the occluded points again.
    assert overlap_from_depth(depth0, depth1, K, K, np.eye(4), rel_depth_tol=1.5) == 1.0


def test_overlap_is_directional():
    # View 1 zooms in (double focal length): it sees the central half of view 0 in each axis,
    # while all of view 1 is seen by view 0.
    depth = np.full((H, W), 2.0)
    K1 = K.copy()
    K1[0, 0] = K1[1, 1] = 200.0
    forward = overlap_from_depth(depth, depth, K, K1, np.eye(4))
    backward = overlap_from_depth(depth, depth, K1, K, np.eye(4))
    assert backward == 1.0
    assert forward == pytest.approx(0.25, abs=0.03)


def test_step_subsamples_the_grid():
    depth = np.full((H, W), 2.0)
    T = _translation(-0.5)
    coarse = overlap_from_depth(depth, depth, K, K, T, step=4)
    # Grid columns 2, 6, ..., 62: those >= 25 survive.
    cols = np.arange(2, W, 4)
    assert coarse == pytest.approx(np.mean(cols >= 25))


def _record(tmp_path, name, overlap, tx):
    from fsnet_jax.atomic_io import write_image

    depth_mm = np.full((H, W), 2000, np.uint16)
    write_image(tmp_path / f"{name}_d0.png", depth_mm)
    write_image(tmp_path / f"{name}_d1.png", depth_mm)
    return PairRecord(
        name=name, image0_path="unused0.jpg", image1_path="unused1.jpg", K0=K, K1=K,
        T_0to1=_translation(tx), depth0_path=str(tmp_path / f"{name}_d0.png"),
        depth1_path=str(tmp_path / f"{name}_d1.png"), overlap=overlap,
    )


def test_pair_overlap(tmp_path):
    a = _record(tmp_path, "a", 0.9, -0.5)  # true overlap 39/64 ~ 0.61, index says 0.9
    b = _record(tmp_path, "b", None, -1.0)  # 50 px shift: 14/64 ~ 0.22, no index score
    assert pair_overlap(a, step=1) == pytest.approx(39 / 64)
    assert pair_overlap(b, step=1) == pytest.approx(14 / 64)

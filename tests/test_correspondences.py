"""SIFT correspondences on a synthetic textured pair, and loading external matches."""

import cv2
import numpy as np
import pytest

from fsnet_jax.correspondences import (
    SiftConfig,
    load_matches,
    sift_correspondences,
)
from fsnet_jax.errors import InputError

H = np.array([[0.95, 0.05, 12.0], [-0.04, 1.0, 6.0], [1e-5, 2e-5, 1.0]])


def _textured_pair(size=(240, 320)):
    rng = np.random.default_rng(0)
    noise = rng.uniform(0, 255, (size[0] // 4, size[1] // 4)).astype(np.float32)
    image = cv2.resize(noise, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    image = cv2.GaussianBlur(image, (0, 0), 1.0)
    image = np.clip(image, 0, 255).astype(np.uint8)
    warped = cv2.warpPerspective(image, H, (size[1], size[0]), flags=cv2.INTER_LINEAR)
    return image, warped


def test_sift_matches_follow_the_known_homography():
    a, b = _textured_pair()
    k0, k1, scores = sift_correspondences(a, b, SiftConfig(max_keypoints=500))
    assert k0.shape == k1.shape and k0.shape[1] == 2 and len(k0) >= 50
    assert scores.shape == (len(k0),) and np.all((scores > 0) & (scores <= 1))
    proj = cv2.perspectiveTransform(k0.reshape(-1, 1, 2), H).reshape(-1, 2)
    err = np.linalg.norm(proj - k1, axis=1)
    assert np.mean(err < 2.0) > 0.9


def test_sift_settings_cap_and_filter():
    a, b = _textured_pair()
    few, _, _ = sift_correspondences(a, b, SiftConfig(max_keypoints=40))
    many, _, _ = sift_correspondences(a, b, SiftConfig(max_keypoints=500))
    assert len(few) <= 40 < len(many)
    strict, _, s_strict = sift_correspondences(a, b, SiftConfig(max_keypoints=500, ratio=0.5))
    assert len(strict) < len(many) and np.all(s_strict > 0.5)
    loose, _, _ = sift_correspondences(a, b, SiftConfig(max_keypoints=500, mutual=False))
    assert len(loose) >= len(many)
    # Colour and float inputs go through the same path; a blank image has no matches.
    color = np.repeat(a[..., None], 3, axis=2)
    k_col, _, _ = sift_correspondences(color, b.astype(np.float32) / 255.0)
    assert len(k_col) > 0
    k0, k1, s = sift_correspondences(np.zeros((64, 64), np.uint8), b)
    assert k0.shape == (0, 2) and k1.shape == (0, 2) and s.shape == (0,)
    with pytest.raises(InputError, match="image0"):
        sift_correspondences(np.zeros((4, 4, 2)), b)


def test_load_matches_round_trip_and_errors(tmp_path):
    good = tmp_path / "m.npz"
    k0 = np.random.default_rng(0).uniform(0, 100, (9, 2)).astype(np.float32)
    np.savez(good, keypoints0=k0, keypoints1=k0 + 1, scores=np.arange(9.0))
    a, b, s = load_matches(good)
    assert a.dtype == np.float64 and np.allclose(b, a + 1) and np.array_equal(s, np.arange(9.0))
    no_scores = tmp_path / "n.npz"
    np.savez(no_scores, keypoints0=k0, keypoints1=k0)
    assert load_matches(no_scores)[2] is None

    cases = {
        "missing_key.npz": dict(keypoints0=k0),
        "bad_shape.npz": dict(keypoints0=k0[:, :1], keypoints1=k0[:, :1]),
        "mismatch.npz": dict(keypoints0=k0, keypoints1=k0[:5]),
        "strings.npz": dict(keypoints0=np.array([["a", "b"]]), keypoints1=np.array([["a", "b"]])),
        "bad_scores.npz": dict(keypoints0=k0, keypoints1=k0, scores=np.ones(3)),
    }
    for name, arrays in cases.items():
        np.savez(tmp_path / name, **arrays)
        with pytest.raises(InputError, match=name):
            load_matches(tmp_path / name)
    with pytest.raises(InputError, match="absent.npz"):
        load_matches(tmp_path / "absent.npz")
    (tmp_path / "junk.npz").write_text("hello")
    with pytest.raises(InputError, match="junk.npz"):
        load_matches(tmp_path / "junk.npz")

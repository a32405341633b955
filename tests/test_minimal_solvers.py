"""7-point and 5-point solvers: the true model among the roots; degenerate samples give nothing."""

import cv2
import numpy as np
import pytest
from geometry_synthetic import make_scene, model_distance

from fsnet_jax.geometry.minimal_solvers import five_point, seven_point
from fsnet_jax.geometry.two_view import normalize_points


@pytest.mark.parametrize("seed", range(8))
def test_seven_point_recovers_true_fundamental_among_roots(seed):
    s = make_scene(seed, n=7)
    Fs = seven_point(s.kpts0, s.kpts1)
    assert Fs.shape[1:] == (3, 3) and len(Fs) in (1, 3)
    assert min(model_distance(F, s.F) for F in Fs) < 1e-7
    np.testing.assert_allclose(np.linalg.norm(Fs.reshape(len(Fs), -1), axis=1), 1.0)
    # Every root is rank 2 and fits the seven points.
    np.testing.assert_allclose(np.linalg.det(Fs), 0.0, atol=1e-9)
    x0h, x1h = np.c_[s.kpts0, np.ones(7)], np.c_[s.kpts1, np.ones(7)]
    assert np.abs(np.einsum("mi,kij,mj->km", x1h, Fs, x0h)).max() < 1e-8


def test_seven_point_agrees_with_opencv():
    s = make_scene(11, n=7, noise_px=1.0)
    ours = seven_point(s.kpts0, s.kpts1)
    F_cv, _ = cv2.findFundamentalMat(s.kpts0, s.kpts1, cv2.FM_7POINT)
    theirs = F_cv.reshape(-1, 3, 3)
    assert len(ours) == len(theirs)
    for F in theirs:
        assert min(model_distance(F, G) for G in ours) < 1e-6


@pytest.mark.parametrize("seed", range(8))
def test_five_point_recovers_true_essential_among_roots(seed):
    s = make_scene(seed, n=5)
    x0n, x1n = normalize_points(s.kpts0, s.K0), normalize_points(s.kpts1, s.K1)
    Es = five_point(x0n, x1n)
    assert Es.shape[1:] == (3, 3) and 1 <= len(Es) <= 10
    # OpenCV's polynomial solver is accurate to ~1e-5 on this model distance.
    assert min(model_distance(E, s.E) for E in Es) < 1e-4
    sv = np.linalg.svd(Es, compute_uv=False)
    np.testing.assert_allclose(sv[:, 0], sv[:, 1], atol=1e-6)
    np.testing.assert_allclose(sv[:, 2], 0.0, atol=1e-6)


def test_five_point_is_not_degenerate_for_a_plane():
    s = make_scene(3, n=5, planar=True)
    Es = five_point(normalize_points(s.kpts0, s.K0), normalize_points(s.kpts1, s.K1))
    assert min(model_distance(E, s.E) for E in Es) < 1e-4


def test_degenerate_samples_give_empty_arrays():
    s = make_scene(0, n=7)
    planar = make_scene(1, n=7, planar=True)
    line = np.c_[np.linspace(10, 300, 7), np.linspace(20, 200, 7)]
    dup0, dup1 = s.kpts0.copy(), s.kpts1.copy()
    dup0[1], dup1[1] = dup0[0], dup1[0]
    dup0[3], dup1[3] = dup0[2], dup1[2]
    nan0 = s.kpts0.copy()
    nan0[2, 0] = np.nan
    cases7 = {
        "coplanar": (planar.kpts0, planar.kpts1),
        "collinear": (line, line + [5.0, 3.0]),
        "repeated": (dup0, dup1),
        "nan": (nan0, s.kpts1),
        "all equal": (np.zeros((7, 2)), np.ones((7, 2))),
        "wrong shape": (s.kpts0[:6], s.kpts1[:6]),
    }
    for name, (a, b) in cases7.items():
        out = seven_point(a, b)
        assert out.shape == (0, 3, 3), name
    x0n, x1n = normalize_points(s.kpts0[:5], s.K0), normalize_points(s.kpts1[:5], s.K1)
    ln = normalize_points(line[:5], s.K0)
    cases5 = {
        "collinear": (ln, ln + 0.01),
        "repeated": (np.repeat(x0n[:1], 5, 0), np.repeat(x1n[:1], 5, 0)),
        "two repeated": (np.r_[x0n[:4], x0n[:1]], np.r_[x1n[:4], x1n[:1]]),
        "nan": (np.r_[x0n[:4], [[np.nan, 0.0]]], x1n),
        "zeros": (np.zeros((5, 2)), np.zeros((5, 2))),
        "wrong shape": (x0n[:4], x1n[:4]),
    }
    for name, (a, b) in cases5.items():
        out = five_point(a, b)
        assert out.shape == (0, 3, 3), name

"""7-point and 5-point solvers: the true model among the roots; degenerate samples give nothing."""

import cv2
import numpy as np
import pytest
from geometry_synthetic import _same_up_to_sign, make_scene, model_distance
from minimal_solvers_reference import five_point, seven_point

from fsnet_jax.data.synthetic_matches import synthetic_pair
from fsnet_jax.geometry.minimal_solvers import five_point_batch, seven_point_batch
from fsnet_jax.geometry.two_view import epipolar_orientation, normalize_points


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


# The package's batched solvers (numba; `geometry.minimal_solvers`) against the references.


def test_batched_five_point_recovers_true_essential_on_noise_free_samples():
    scenes = [make_scene(seed, n=5) for seed in range(16)] + [make_scene(3, n=5, planar=True)]
    x0n = np.stack([normalize_points(s.kpts0, s.K0) for s in scenes])
    x1n = np.stack([normalize_points(s.kpts1, s.K1) for s in scenes])
    E, valid = five_point_batch(x0n, x1n)
    assert E.shape == (len(scenes), 10, 3, 3) and valid.shape == (len(scenes), 10)
    for b, s in enumerate(scenes):
        sols = E[b][valid[b]]
        assert valid[b, : len(sols)].all()  # valid solutions come first
        assert min(model_distance(e, s.E) for e in sols) < 1e-8
        sv = np.linalg.svd(sols, compute_uv=False)
        np.testing.assert_allclose(sv[:, 0], sv[:, 1], atol=1e-8)
        np.testing.assert_allclose(sv[:, 2], 0.0, atol=1e-8)


def test_batched_five_point_gives_opencvs_solutions_on_noisy_samples():
    # Every real solution of an independent implementation (OpenCV's) is among ours and the
    # numbers agree: the Sturm bracketing neither loses nor invents roots.
    rng = np.random.default_rng(0)
    s = make_scene(5, n=60, noise_px=1.0, outlier_ratio=0.5)
    x0n, x1n = normalize_points(s.kpts0, s.K0), normalize_points(s.kpts1, s.K1)
    idx = np.stack([rng.choice(60, 5, replace=False) for _ in range(60)])
    E, valid = five_point_batch(x0n[idx], x1n[idx])
    for b in range(len(idx)):
        ref = five_point(x0n[idx[b]], x1n[idx[b]])
        assert valid[b].sum() == len(ref)
        for e in ref:
            assert min(model_distance(e, f) for f in E[b][valid[b]]) < 1e-5


def test_batched_seven_point_recovers_true_fundamental_and_agrees_with_opencv():
    scenes = [make_scene(seed, n=7) for seed in range(8)]
    F, valid = seven_point_batch(np.stack([s.kpts0 for s in scenes]),
                                 np.stack([s.kpts1 for s in scenes]))
    for b, s in enumerate(scenes):
        assert min(model_distance(f, s.F) for f in F[b][valid[b]]) < 1e-8
    noisy = make_scene(11, n=7, noise_px=1.0)
    F, valid = seven_point_batch(noisy.kpts0[None], noisy.kpts1[None])
    F_cv, _ = cv2.findFundamentalMat(noisy.kpts0, noisy.kpts1, cv2.FM_7POINT)
    theirs = F_cv.reshape(-1, 3, 3)
    assert valid[0].sum() == len(theirs)
    for f in theirs:
        assert min(model_distance(f, g) for g in F[0][valid[0]]) < 1e-6


def test_oriented_seven_point_keeps_the_true_root_and_drops_random_ones():
    # Samples of points in front of both cameras keep the true root, first.
    scenes = [make_scene(seed, n=7) for seed in range(8)]
    x0, x1 = np.stack([s.kpts0 for s in scenes]), np.stack([s.kpts1 for s in scenes])
    F, valid = seven_point_batch(x0, x1)
    Fo, valid_o = seven_point_batch(x0, x1, oriented=True)
    for b, s in enumerate(scenes):
        assert min(model_distance(f, s.F) for f in Fo[b][valid_o[b]]) < 1e-8
    # The kept roots are the oriented ones among all, in order, with zeros after.
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0, [640, 480], (400, 7, 2))
    x1 = rng.uniform(0, [640, 480], (400, 7, 2))
    F, valid = seven_point_batch(x0, x1)
    Fo, valid_o = seven_point_batch(x0, x1, oriented=True)
    ones = np.ones((7, 1))
    for b in range(len(x0)):
        kept = [f for f in F[b][valid[b]]
                if abs(epipolar_orientation(f, np.c_[x0[b], ones], np.c_[x1[b], ones]).sum()) == 7]
        assert valid_o[b].sum() == len(kept) and not valid_o[b][len(kept):].any()
        np.testing.assert_array_equal(Fo[b][: len(kept)], np.array(kept).reshape(-1, 3, 3))
        assert not Fo[b][len(kept):].any()
    # Most models of random samples put their own sample on both sides of the epipole.
    assert valid_o.sum() < 0.2 * valid.sum()


def test_batched_solvers_match_per_sample_solvers():
    rng = np.random.default_rng(0)
    for _ in range(5):
        pair = synthetic_pair(rng, 12, 0.0, noise_px=0.5)
        x0n = normalize_points(pair["kpts0"], pair["K0"])
        x1n = normalize_points(pair["kpts1"], pair["K1"])
        E, valid = five_point_batch(x0n[None, :5], x1n[None, :5])
        ref = five_point(x0n[:5], x1n[:5])
        assert valid[0].sum() == len(ref)
        for e in ref:
            assert min(_same_up_to_sign(e, b) for b in E[0][valid[0]]) < 1e-6
        F, valid = seven_point_batch(pair["kpts0"][None, :7], pair["kpts1"][None, :7])
        ref = seven_point(pair["kpts0"][:7], pair["kpts1"][:7])
        assert valid[0].sum() == len(ref)
        for f in ref:
            assert min(_same_up_to_sign(f, b) for b in F[0][valid[0]]) < 1e-6


def test_batched_solvers_mark_degenerate_samples():
    x = np.zeros((2, 5, 2))
    x[1] = np.random.default_rng(0).normal(size=(5, 2))
    y = x.copy()
    y[1, 0, 0] = np.nan
    _, valid = five_point_batch(x, y)
    assert not valid.any()
    _, valid = seven_point_batch(np.zeros((1, 7, 2)), np.zeros((1, 7, 2)))
    assert not valid.any()

"""Batched residuals: agreement with float64 references, optimal correction, NaN safety."""

import jax
import numpy as np
from geometry_synthetic import make_scene
from scipy.optimize import minimize_scalar

from fsnet_jax.geometry.residuals import (
    epipolar,
    optimal_correction,
    reprojection_optimal,
    sampson,
    symmetric_epipolar,
)


def _lines64(F, x0, x1):
    x0h = np.c_[x0, np.ones(len(x0))]
    x1h = np.c_[x1, np.ones(len(x1))]
    l1, l0 = x0h @ F.T, x1h @ F
    return l1, l0, np.sum(l1 * x1h, axis=1)


def _point_line_distance(p, line):
    return np.abs(line[:, 0] * p[:, 0] + line[:, 1] * p[:, 1] + line[:, 2]) / np.hypot(
        line[:, 0], line[:, 1]
    )


def _noisy_pair(seed=0, noise=1.5):
    s = make_scene(seed, n=120, noise_px=noise)
    rng = np.random.default_rng(seed)
    F_other = s.F + rng.normal(0, 0.02 * np.abs(s.F).max(), (3, 3))
    return s, np.stack([s.F, F_other])


def test_residuals_match_float64_definitions():
    s, F = _noisy_pair()
    rs, rsed, repi = (np.asarray(f(F, s.kpts0, s.kpts1)) for f in (sampson, symmetric_epipolar,
                                                                     epipolar))
    assert rs.shape == rsed.shape == repi.shape == (2, 120)
    for h in range(2):
        l1, l0, c = _lines64(F[h], s.kpts0, s.kpts1)
        ref_s = np.abs(c) / np.sqrt(l1[:, 0] ** 2 + l1[:, 1] ** 2 + l0[:, 0] ** 2 + l0[:, 1] ** 2)
        d1 = _point_line_distance(s.kpts1, l1)
        d0 = _point_line_distance(s.kpts0, l0)
        np.testing.assert_allclose(rs[h], ref_s, rtol=1e-3, atol=1e-3)
        np.testing.assert_allclose(repi[h], d1, rtol=1e-3, atol=1e-3)
        np.testing.assert_allclose(rsed[h], np.hypot(d0, d1), rtol=1e-3, atol=1e-3)


def test_residuals_vanish_for_exact_correspondences_and_are_scale_invariant():
    s = make_scene(1, n=50)
    for f in (sampson, symmetric_epipolar, epipolar, reprojection_optimal):
        r = np.asarray(f(np.stack([s.F, -1e-8 * s.F]), s.kpts0, s.kpts1))
        assert np.abs(r).max() < 5e-3, f.__name__
        np.testing.assert_allclose(r[0], r[1], atol=1e-3)


def test_optimal_correction_satisfies_constraint_and_is_minimal():
    s, F = _noisy_pair(2, noise=2.0)
    x0c, x1c = (np.asarray(a, np.float64) for a in optimal_correction(F[:1], s.kpts0, s.kpts1))
    _, _, c = _lines64(F[0], x0c[0], x1c[0])
    l1, l0, _ = _lines64(F[0], x0c[0], x1c[0])
    # The corrected points lie on each other's epipolar lines (to float32 precision).
    assert np.abs(c / np.hypot(l1[:, 0], l1[:, 1])).max() < 1e-2
    re = np.asarray(reprojection_optimal(F[:1], s.kpts0, s.kpts1))[0]
    np.testing.assert_allclose(
        re, np.sqrt(np.sum((x0c[0] - s.kpts0) ** 2 + (x1c[0] - s.kpts1) ** 2, axis=1)), atol=1e-3
    )
    # Brute force over the pencil of epipolar lines: the optimum of Hartley-Sturm's problem.
    Fm = F[0]
    e0 = np.linalg.svd(Fm)[2][-1]
    e0 = e0[:2] / e0[2]
    for i in range(0, 120, 12):
        def cost(theta, i=i):
            p = np.r_[e0 + np.array([np.cos(theta), np.sin(theta)]), 1.0]
            l0 = np.cross(np.r_[e0, 1.0], p)  # line through the epipole in image 0
            l1 = Fm @ p  # its epipolar line in image 1
            d0 = _point_line_distance(s.kpts0[i : i + 1], l0[None])[0]
            d1 = _point_line_distance(s.kpts1[i : i + 1], l1[None])[0]
            return d0**2 + d1**2

        grid = np.linspace(0, np.pi, 4001)
        best = grid[np.argmin([cost(g) for g in grid])]
        res = minimize_scalar(cost, bounds=(best - 1e-3, best + 1e-3), method="bounded",
                              options={"xatol": 1e-12})
        assert abs(re[i] - np.sqrt(res.fun)) < 2e-3 * max(1.0, re[i])


def test_reprojection_error_is_close_to_sampson_for_small_noise():
    s = make_scene(3, n=100, noise_px=0.5)
    rs = np.asarray(sampson(s.F[None], s.kpts0, s.kpts1))
    re = np.asarray(reprojection_optimal(s.F[None], s.kpts0, s.kpts1))
    np.testing.assert_allclose(re, rs, rtol=1e-2, atol=1e-3)
    # SED adds the image-0 distance to the image-1 one, so it is never below it.
    sed = np.asarray(symmetric_epipolar(s.F[None], s.kpts0, s.kpts1))
    epi = np.asarray(epipolar(s.F[None], s.kpts0, s.kpts1))
    assert np.all(sed >= epi - 1e-5)


def test_residuals_are_nan_safe_and_jittable():
    s = make_scene(4, n=10)
    k0 = s.kpts0.copy()
    k0[0] = np.nan
    k0[1] = np.inf
    F = np.stack([s.F, np.full((3, 3), np.nan), np.zeros((3, 3))])
    for f in (sampson, symmetric_epipolar, epipolar, reprojection_optimal):
        r = np.asarray(jax.jit(f)(F, k0, s.kpts1))
        assert r.shape == (3, 10)
        assert not np.any(np.isnan(r)), f.__name__
        assert np.all(np.isinf(r[0, :2])) and np.all(np.isinf(r[1:])), f.__name__
        assert np.all(np.isfinite(r[0, 2:])), f.__name__
    # Duplicate correspondences simply give equal residuals.
    r = np.asarray(sampson(s.F[None], np.repeat(s.kpts0[:1], 3, 0), np.repeat(s.kpts1[:1], 3, 0)))
    assert np.ptp(r) == 0

"""Batched residuals: agreement with float64 references, one Sampson for NumPy and JAX, NaN
safety."""

import jax
import numpy as np
from geometry_synthetic import make_scene

from fsnet_jax.geometry.residuals import epipolar, sampson, symmetric_epipolar
from fsnet_jax.geometry.two_view import sampson_signed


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
    for f in (sampson, symmetric_epipolar, epipolar):
        r = np.asarray(f(np.stack([s.F, -1e-8 * s.F]), s.kpts0, s.kpts1))
        assert np.abs(r).max() < 5e-3, f.__name__
        np.testing.assert_allclose(r[0], r[1], atol=1e-3)


def test_one_sampson_for_numpy_and_jax():
    s, F = _noisy_pair(3, noise=1.0)
    signed = sampson_signed(F[0], s.kpts0, s.kpts1)  # NumPy in, float64 NumPy out
    assert isinstance(signed, np.ndarray) and signed.dtype == np.float64
    l1, l0, c = _lines64(F[0], s.kpts0, s.kpts1)
    ref = c / np.sqrt(l1[:, 0] ** 2 + l1[:, 1] ** 2 + l0[:, 0] ** 2 + l0[:, 1] ** 2)
    np.testing.assert_allclose(signed, ref, rtol=1e-10, atol=1e-12)
    assert (signed < 0).any() and (signed > 0).any()
    # The batched JAX residual is its absolute value (float32).
    np.testing.assert_allclose(np.asarray(sampson(F, s.kpts0, s.kpts1))[0], np.abs(ref),
                               rtol=1e-3, atol=1e-3)
    batched = sampson_signed(F, s.kpts0, s.kpts1)
    assert batched.shape == (2, 120)
    np.testing.assert_allclose(batched[0], signed)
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
    for f in (sampson, symmetric_epipolar, epipolar):
        r = np.asarray(jax.jit(f)(F, k0, s.kpts1))
        assert r.shape == (3, 10)
        assert not np.any(np.isnan(r)), f.__name__
        assert np.all(np.isinf(r[0, :2])) and np.all(np.isinf(r[1:])), f.__name__
        assert np.all(np.isfinite(r[0, 2:])), f.__name__
    # Duplicate correspondences simply give equal residuals.
    r = np.asarray(sampson(s.F[None], np.repeat(s.kpts0[:1], 3, 0), np.repeat(s.kpts1[:1], 3, 0)))
    assert np.ptp(r) == 0

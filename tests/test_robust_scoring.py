"""RANSAC and MAGSAC++ scores: ranking on pools with outliers, and the MAGSAC++ loss itself."""

import numpy as np
import pytest
import scipy.special as sp
from geometry_synthetic import make_scene, model_distance
from scipy.integrate import quad

from fsnet_jax.geometry.residuals import sampson
from fsnet_jax.geometry.robust_scoring import (
    MAGSAC_K,
    essential_threshold,
    inlier_mask,
    magsac_loss,
    magsac_scores,
    ransac_scores,
)
from fsnet_jax.geometry.two_view import normalize_points
from fsnet_jax.hypotheses import generate_pool

TAU = 3.0


def _pool_with_outliers(kind, seed=0):
    s = make_scene(seed, n=150, outlier_ratio=0.3)
    pool = generate_pool(s.kpts0, s.kpts1, kind=kind, num=60, seed=seed, K0=s.K0, K1=s.K1,
                         T_0to1=s.T, add_ground_truth=True)
    return s, pool


@pytest.mark.parametrize("kind", ["fundamental", "essential"])
def test_true_model_has_the_best_ransac_and_magsac_scores(kind):
    s, pool = _pool_with_outliers(kind)
    gt = pool["gt_index"]
    if kind == "fundamental":
        models, x0, x1 = pool["fundamentals"], s.kpts0, s.kpts1
        thr, tau, truth = 1.0, TAU, s.F
    else:
        models = pool["essentials"]
        x0, x1 = normalize_points(s.kpts0, s.K0), normalize_points(s.kpts1, s.K1)
        thr, tau = (essential_threshold(v, s.K0, s.K1) for v in (1.0, TAU))
        truth = s.E
    for scores in (ransac_scores(models, x0, x1, thr), magsac_scores(models, x0, x1, tau)):
        assert scores.shape == (len(models),)
        best = scores.max()
        assert scores[gt] >= best - 1e-3
        # Noise-free clean samples reproduce the true model exactly; nothing else may tie with it.
        for i in np.flatnonzero(scores >= best - 1e-3):
            assert model_distance(models[i], truth) < 1e-3
        assert scores[gt] >= s.inlier.sum() - 1e-2
    mask = inlier_mask(models[gt], x0, x1, thr)
    np.testing.assert_array_equal(mask[s.inlier], True)
    assert mask[~s.inlier].mean() < 0.2


def test_ransac_counts_match_brute_force_and_padding_is_invisible():
    s = make_scene(1, n=97, noise_px=1.0, outlier_ratio=0.2)
    rng = np.random.default_rng(0)
    F = np.stack([s.F] + [s.F * (1 + rng.normal(0, 1e-3, (3, 3))) for _ in range(4)])
    r = np.asarray(sampson(F, s.kpts0, s.kpts1))
    for thr in (0.5, 1.0, 2.0):
        np.testing.assert_array_equal(ransac_scores(F, s.kpts0, s.kpts1, thr), (r < thr).sum(1))
    # 97 points run padded to 128; adding 40 NaN correspondences must change nothing.
    k0 = np.r_[s.kpts0, np.full((40, 2), np.nan)]
    k1 = np.r_[s.kpts1, np.full((40, 2), np.nan)]
    np.testing.assert_allclose(
        magsac_scores(F, k0, k1), magsac_scores(F, s.kpts0, s.kpts1), rtol=1e-5
    )
    assert magsac_scores(np.zeros((0, 3, 3)), s.kpts0, s.kpts1).shape == (0,)


def test_magsac_matches_scipy_reference_formula():
    s = make_scene(2, n=200, noise_px=1.0, outlier_ratio=0.3)
    rng = np.random.default_rng(1)
    F = np.stack([s.F] + [s.F * (1 + rng.normal(0, 1e-3, (3, 3))) for _ in range(6)])
    r = np.asarray(sampson(F, s.kpts0, s.kpts1), np.float64)
    sigma = TAU / MAGSAC_K

    def loss(x):
        u = x**2 / (2 * sigma**2)
        upper = (sp.gammaincc(1.5, u) - sp.gammaincc(1.5, MAGSAC_K**2 / 2)) * sp.gamma(1.5)
        return 2**2.5 / sigma * (sigma**2 / 2 * sp.gammainc(2.5, u) * sp.gamma(2.5)
                                 + x**2 / 4 * upper)

    ref = np.where(r < TAU, 1 - loss(np.minimum(r, TAU)) / loss(TAU), 0.0).sum(1)
    np.testing.assert_allclose(magsac_scores(F, s.kpts0, s.kpts1, TAU), ref, rtol=1e-4, atol=1e-3)
    exact = magsac_scores(F, s.kpts0, s.kpts1, TAU, table_size=0)  # no table, gamma per residual
    np.testing.assert_allclose(exact, ref, rtol=1e-4, atol=1e-3)


def test_magsac_loss_shape():
    r = np.linspace(0.0, 2 * TAU, 601)
    rho = np.asarray(magsac_loss(r, TAU), np.float64)
    assert rho[0] == pytest.approx(0.0, abs=1e-7)
    inside = r < TAU
    assert np.all(np.diff(rho[inside]) > 0)  # strictly increasing below tau_max
    np.testing.assert_allclose(rho[~inside], rho[~inside][0], rtol=0, atol=1e-6)  # flat after
    assert rho[~inside][0] == pytest.approx(float(magsac_loss(TAU, TAU)), rel=1e-6)
    assert np.all(rho <= rho.max()) and float(magsac_loss(np.inf, TAU)) == pytest.approx(rho[-1])


def test_magsac_loss_is_the_integral_of_the_marginalised_weight():
    """rho(r) / rho_max against a direct double integral of the MAGSAC++ weight.

    The weight of a residual is the chi density (4 DoF) marginalised over sigma uniform on
    [0, sigma_max], minus its value at tau_max; the loss is the integral of s * w(s).
    """
    sigma_max = TAU / MAGSAC_K

    def chi4(x, sigma):
        return x**3 * np.exp(-(x**2) / (2 * sigma**2)) / (2.0 * sigma**4)

    def weight(x):
        return quad(lambda sg: chi4(x, sg), 1e-9, sigma_max, limit=200)[0] / sigma_max

    w_tau = weight(TAU)

    def rho(x):
        return quad(lambda u: u * (weight(u) - w_tau), 0.0, x, limit=200)[0]

    rho_max = rho(TAU)
    for x in (0.3, 1.0, 1.7, 2.5, 2.95):
        closed = float(magsac_loss(x, TAU)) / float(magsac_loss(TAU, TAU))
        assert closed == pytest.approx(rho(x) / rho_max, rel=1e-4, abs=1e-6)


def test_magsac_quality_drops_when_inliers_get_noisier():
    s = make_scene(3, n=200)
    z0 = np.random.default_rng(5).normal(size=s.kpts0.shape)
    z1 = np.random.default_rng(6).normal(size=s.kpts1.shape)
    q = [magsac_scores(s.F[None], s.kpts0 + sd * z0, s.kpts1 + sd * z1, TAU)[0]
         for sd in (0.0, 0.2, 0.5, 1.0, 2.0)]
    assert q[0] == pytest.approx(200.0, abs=1e-2)
    assert np.all(np.diff(q) < 0), q


def test_essential_threshold_uses_the_mean_focal_length():
    K0 = np.diag([500.0, 520.0, 1.0])
    K1 = np.diag([600.0, 580.0, 1.0])
    assert essential_threshold(1.0, K0, K1) == pytest.approx(1.0 / 550.0)

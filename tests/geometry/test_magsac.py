"""MAGSAC++ (`geometry.magsac`): RANSAC and MAGSAC++ scores ranking pools with outliers, the loss,
its tables and the compiled scorer against independent formulas."""

import numpy as np
import pytest
import scipy.special as sp
from geometry_synthetic import make_scene, model_distance
from scipy.integrate import quad

from fsnet_jax.geometry.magsac import (
    MAGSAC_K,
    BatchScorer,
    essential_threshold,
    magsac_loss,
    magsac_scores,
    magsac_weight,
    normalized_loss,
    quality_tables,
    ransac_scores,
)
from fsnet_jax.geometry.residuals import sampson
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
    mask = np.asarray(sampson(models[gt][None], x0, x1))[0] < thr
    np.testing.assert_array_equal(mask[s.inlier], True)
    assert mask[~s.inlier].mean() < 0.2


def test_ransac_counts_match_brute_force_and_nan_points_count_nowhere():
    s = make_scene(1, n=97, noise_px=1.0, outlier_ratio=0.2)
    rng = np.random.default_rng(0)
    F = np.stack([s.F] + [s.F * (1 + rng.normal(0, 1e-3, (3, 3))) for _ in range(4)])
    r = np.asarray(sampson(F, s.kpts0, s.kpts1))
    for thr in (0.5, 1.0, 2.0):
        np.testing.assert_array_equal(ransac_scores(F, s.kpts0, s.kpts1, thr), (r < thr).sum(1))
    # Adding 40 NaN correspondences must change nothing.
    k0 = np.r_[s.kpts0, np.full((40, 2), np.nan)]
    k1 = np.r_[s.kpts1, np.full((40, 2), np.nan)]
    np.testing.assert_allclose(
        magsac_scores(F, k0, k1), magsac_scores(F, s.kpts0, s.kpts1), rtol=1e-12
    )
    np.testing.assert_array_equal(ransac_scores(F, k0, k1), ransac_scores(F, s.kpts0, s.kpts1))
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
    np.testing.assert_allclose(magsac_scores(F, s.kpts0, s.kpts1, TAU), ref, rtol=1e-5, atol=1e-4)
    exact = np.where(r < TAU, 1 - magsac_loss(r, TAU) / magsac_loss(TAU, TAU), 0.0).sum(1)
    np.testing.assert_allclose(exact, ref, rtol=1e-12)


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


def test_tables_interpolate_the_exact_loss_and_weight():
    q, w = quality_tables()
    q_sq, w_sq = quality_tables(squared=True)
    u = np.linspace(0.0, 1.0, len(q))
    np.testing.assert_allclose(q[:-1], (1.0 - magsac_loss(u, 1.0) / magsac_loss(1.0, 1.0))[:-1],
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(w[:-1], magsac_weight(u, 1.0)[:-1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(q_sq, np.interp(np.sqrt(u), u, q), atol=1e-5)
    assert q[-1] == w[-1] == q_sq[-1] == w_sq[-1] == 0.0
    # The weight is the loss' derivative over r (rho' = r w), by central differences.
    r, h = np.linspace(0.1, 2.9, 15), 1e-5
    slope = (magsac_loss(r + h, TAU) - magsac_loss(r - h, TAU)) / (2 * h)
    np.testing.assert_allclose(slope, r * magsac_weight(r, TAU), rtol=1e-6)
    r = np.r_[np.linspace(0.0, 4.0, 41), np.inf, np.nan]
    expected = np.r_[magsac_loss(r[:41], TAU) / magsac_loss(TAU, TAU), 1.0, 1.0]
    np.testing.assert_allclose(normalized_loss(r, TAU), expected, atol=1e-6)


def test_batch_scorer_sums_the_per_correspondence_quality():
    s = make_scene(4, n=100, noise_px=1.0, outlier_ratio=0.3)
    F = np.stack([s.F, s.F * (1 + np.random.default_rng(0).normal(0, 1e-3, (3, 3)))])
    quality, support = BatchScorer(s.kpts0, s.kpts1, TAU, 1.0).score(F)
    r = np.asarray(sampson(F, s.kpts0, s.kpts1), np.float64)
    # The scorer's table is on (r / tau)^2, the reference's on r / tau: 1e-6 apart.
    np.testing.assert_allclose(quality, (1.0 - normalized_loss(r, TAU)).sum(1), rtol=1e-5)
    assert 0 < quality[1] < quality[0]
    np.testing.assert_array_equal(support, (r < 1.0).sum(1))

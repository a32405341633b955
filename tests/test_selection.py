"""`select`, shared by every method: RANSAC and MAGSAC scorers, any scorer, bad inputs."""

import json

import numpy as np
import pytest
from geometry_synthetic import make_scene

from fsnet_jax.hypotheses import generate_pool
from fsnet_jax.selection import Selection, magsac_scorer, ransac_scorer, select


def _pool(kind="fundamental", seed=3, num=80):
    s = make_scene(seed, n=150, noise_px=0.5, outlier_ratio=0.3)
    return s, generate_pool(s.kpts0, s.kpts1, kind=kind, num=num, seed=seed, K0=s.K0, K1=s.K1,
                            T_0to1=s.T)


@pytest.mark.parametrize("kind", ["fundamental", "essential"])
def test_select_ransac_and_magsac(kind):
    s, pool = _pool(kind)
    for scorer in (ransac_scorer(1.0), magsac_scorer(3.0)):
        raw = select(pool, scorer, refine=False)
        assert isinstance(raw, Selection) and raw.scores.shape == (80,)
        assert raw.index == int(np.argmax(raw.scores)) and not raw.refined
        # Unrefined, the reported errors are exactly the pool's errors of that hypothesis.
        assert raw.err_R == pytest.approx(pool["err_R"][raw.index], abs=1e-6)
        assert raw.err_t == pytest.approx(pool["err_t"][raw.index], abs=1e-6)
        assert raw.R.shape == (3, 3) and raw.t.shape == (3,) and raw.E.shape == (3, 3)
        assert raw.inliers.shape == (150,) and raw.inliers.sum() > 30
        assert np.mean(s.inlier[raw.inliers]) > 0.9
        ref = select(pool, scorer, refine=True)
        assert ref.index == raw.index
        assert max(ref.err_R, ref.err_t) <= max(raw.err_R, raw.err_t) + 1.0
        assert max(ref.err_R, ref.err_t) < 5.0
        js = ref.to_json()
        json.dumps(js)
        assert set(js) >= {"index", "R", "t", "err_R", "err_t"}


def test_select_uses_any_scorer_higher_is_better_and_handles_empty_pools():
    s, pool = _pool()
    worst = int(np.argmax(np.maximum(pool["err_R"], pool["err_t"])))
    # An oracle in FSNet's convention: -max(e_t, e_R) puts the best hypothesis first.
    oracle = select(pool, lambda p: -np.maximum(p["err_R"], p["err_t"]), refine=False)
    assert oracle.index == int(np.argmin(np.maximum(pool["err_R"], pool["err_t"])))
    anti = select(pool, lambda p: np.where(np.arange(80) == worst, 1.0, np.nan), refine=False)
    assert anti.index == worst  # NaN scores rank last
    with pytest.raises(ValueError, match="scores"):
        select(pool, lambda p: np.zeros(3))
    empty = generate_pool(s.kpts0[:4], s.kpts1[:4], num=10, K0=s.K0, K1=s.K1, T_0to1=s.T)
    sel = select(empty, ransac_scorer())
    assert sel.index == -1 and sel.R is None and sel.err_R == 180.0
    assert sel.to_json()["index"] == -1
    no_k = generate_pool(s.kpts0, s.kpts1, num=10)
    sel = select(no_k, magsac_scorer())
    assert sel.F.shape == (3, 3) and sel.R is None and sel.err_R is None
    assert "err_R" not in sel.to_json()


def test_select_survives_nan_and_duplicate_correspondences():
    s = make_scene(3, n=120, noise_px=0.5, outlier_ratio=0.2)
    k0, k1 = s.kpts0.copy(), s.kpts1.copy()
    k0[::10] = np.nan
    k1[5::10] = np.inf
    k0 = np.r_[k0, np.repeat(s.kpts0[1:2], 10, axis=0)]  # ten copies of one correspondence
    k1 = np.r_[k1, np.repeat(s.kpts1[1:2], 10, axis=0)]
    for kind in ("fundamental", "essential"):
        pool = generate_pool(k0, k1, kind=kind, num=60, seed=1, K0=s.K0, K1=s.K1, T_0to1=s.T)
        assert np.all(np.isfinite(pool["err_R"]))
        for scorer in (ransac_scorer(), magsac_scorer()):
            sel = select(pool, scorer)
            assert sel.index >= 0 and np.all(np.isfinite(sel.F))
            assert not sel.inliers[::10][:12].any()  # NaN rows are never inliers
            assert np.isfinite(sel.err_R) and np.isfinite(sel.err_t)

"""FSNet in the estimator's loop: candidate filter, correspondence filter, FSNet-only scoring."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fsnet_testing import official_fixture, random_images

import fsnet_jax
from fsnet_jax.data.synthetic_matches import synthetic_pair
from fsnet_jax.estimation import (
    FSNetOptions,
    RansacOptions,
    estimate_fundamental,
    estimate_relative_pose,
)


class PreferModel:
    """A scorer stub whose predicted errors grow with the distance to one preferred F."""

    def __init__(self, preferred_F: np.ndarray):
        self.F = preferred_F / np.linalg.norm(preferred_F)
        self.calls = []
        self.predictions = None

    def score_images(self, image_a, image_b, fundamentals):
        F = np.asarray(fundamentals, np.float64)
        F = F / np.linalg.norm(F.reshape(len(F), 9), axis=1)[:, None, None]
        d = np.minimum(np.abs(F - self.F).sum(axis=(1, 2)), np.abs(F + self.F).sum(axis=(1, 2)))
        self.calls.append(len(F))
        self.predictions = np.stack([100.0 * d, 50.0 * d], axis=1)
        return self.predictions


def _two_motions(n_major: int, n_minor: int, seed: int = 0):
    """Matches of two rigid motions in one pair: MAGSAC++ prefers the larger group."""
    rng = np.random.default_rng(seed)
    a = synthetic_pair(rng, n_major, 0.0, noise_px=0.5)
    b = synthetic_pair(rng, n_minor, 0.0, noise_px=0.5)
    return (np.r_[a["kpts0"], b["kpts0"]], np.r_[a["kpts1"], b["kpts1"]], a["K0"], a, b)


IMAGES = dict(image0=np.zeros((48, 64, 3), np.uint8), image1=np.zeros((48, 64, 3), np.uint8))


def test_fsnet_candidate_filter_follow_the_scorer():
    x0, x1, K, major, minor = _two_motions(60, 35)
    plain = estimate_relative_pose(x0, x1, K, K)
    assert plain.inlier_mask[:60].mean() > 0.5 and plain.inlier_mask[60:].mean() < 0.2
    stub = PreferModel(minor["F"])
    res = estimate_relative_pose(x0, x1, K, K, method="fsnet_candidate_filter", scorer=stub,
                                 **IMAGES)
    assert res.success and res.fsnet_used
    assert len(stub.calls) == 1 and 2 <= stub.calls[0] <= 20  # one encoding, k candidates
    assert res.inlier_mask[60:].mean() > 0.5 and res.inlier_mask[:60].mean() < 0.2
    assert res.fsnet_error_t is not None and res.fsnet_error_t < 100.0 * 0.5
    # A scorer that prefers the major motion keeps it.
    res = estimate_relative_pose(x0, x1, K, K, method="fsnet_candidate_filter",
                                 scorer=PreferModel(major["F"]), **IMAGES)
    assert res.inlier_mask[:60].mean() > 0.5 and res.inlier_mask[60:].mean() < 0.2


def test_corresp_filter_uses_fsnet_only_for_few_correspondences():
    x0, x1, K, _, minor = _two_motions(60, 35)
    stub = PreferModel(minor["F"])
    res = estimate_relative_pose(x0, x1, K, K, method="fsnet_corresp_filter", scorer=stub,
                                 **IMAGES)
    assert res.fsnet_used and len(stub.calls) == 1 and res.inlier_mask[60:].mean() > 0.5
    x0, x1, K, _, minor = _two_motions(90, 40)
    stub = PreferModel(minor["F"])
    res = estimate_relative_pose(x0, x1, K, K, method="fsnet_corresp_filter", scorer=stub,
                                 **IMAGES)
    assert not res.fsnet_used and not stub.calls and res.inlier_mask[:90].mean() > 0.5


def test_fsnet_scores_the_sampled_hypotheses_capped():
    x0, x1, _, _, minor = _two_motions(60, 35)
    stub = PreferModel(minor["F"])
    # (The significance test off: FSNet's choice among 64 raw samples is no significant model.)
    res = estimate_fundamental(x0, x1, method="fsnet", scorer=stub,
                               fsnet=FSNetOptions(max_hypotheses=64),
                               ransac=RansacOptions(max_nfa=np.inf), **IMAGES)
    assert res.success and res.fsnet_used and stub.calls == [64]
    # FSNet's choice among the sampled hypotheses is the start of the final refinement.
    assert res.fsnet_error_t == pytest.approx(stub.predictions[:, 0].min())


def test_fsnet_candidate_filter_with_the_fixture_checkpoint():
    config, variables = fsnet_jax.load_checkpoint(official_fixture() / "fsnet_random_weights.pth")
    scorer = fsnet_jax.FSNetScorer(config, variables, chunk_size=2)
    pair = synthetic_pair(np.random.default_rng(4), 60, 0.3)
    a, b = random_images(64, seed=1, height=48)
    res = estimate_relative_pose(pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"],
                                 method="fsnet_candidate_filter", scorer=scorer, image0=a, image1=b,
                                 fsnet=FSNetOptions(num_candidates=2))
    assert res.success and res.fsnet_used
    assert np.isfinite(res.fsnet_error_t) and np.isfinite(res.fsnet_error_R)
    assert res.timings["fsnet"] > 0


def test_fsnet_methods_need_images():
    x0, x1, K, _, minor = _two_motions(30, 10)
    with pytest.raises(fsnet_jax.errors.InputError, match="image0"):
        estimate_relative_pose(x0, x1, K, K, method="fsnet", scorer=PreferModel(minor["F"]))


class NaNScorer:
    """A scorer stub that predicts NaN (e_t) and inf (e_R) for every model."""

    def score_images(self, image_a, image_b, fundamentals):
        return np.tile([np.nan, np.inf], (len(fundamentals), 1))


def test_non_finite_fsnet_predictions_are_null_in_the_json():
    x0, x1, K, _, _ = _two_motions(30, 10)
    res = estimate_relative_pose(x0, x1, K, K, method="fsnet_candidate_filter", scorer=NaNScorer(),
                                 **IMAGES)
    assert res.success and res.fsnet_used and np.isnan(res.fsnet_error_t)
    text = res.to_json()
    assert "NaN" not in text and "Infinity" not in text
    out = json.loads(text)
    assert out["fsnet_error_t"] is None and out["fsnet_error_R"] is None
    assert out["num_inliers"] == res.num_inliers

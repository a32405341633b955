"""Auxiliary loss terms: the dual-softmax matching loss by hand, its gradient, the registry, and
the train step with a term on the tiny model."""

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import pytest
from fsnet_testing import random_fundamentals, tiny_config

from fsnet_jax.errors import InputError
from fsnet_jax.models.fsnet import FSNet
from fsnet_jax.training.loss_terms import (
    dual_softmax_log_probabilities,
    dual_softmax_matching,
    epipolar_attention_matching,
    needs_matches,
    pair_ranking,
    resolve_loss_terms,
)
from fsnet_jax.training.steps import make_train_step
from fsnet_jax.training.train_state import create_train_state


def two_cell_maps():
    # B = 1, a 1 x 2 map, C = 2: one-hot features, so S = I / (C * 0.1) = 5 I.
    f = jnp.asarray([[[[1.0, 0.0], [0.0, 1.0]]]], jnp.float32)
    return f, f


def test_dual_softmax_by_hand():
    fa, fb = two_cell_maps()
    lp = dual_softmax_log_probabilities(fa, fb, 0.1)
    on, off = np.log(np.e**5 / (np.e**5 + 1)), np.log(1 / (np.e**5 + 1))
    np.testing.assert_allclose(lp[0], [[2 * on, 2 * off], [2 * off, 2 * on]], rtol=1e-6)
    # A's cell 0 matches B's cell 0; B's cell 1 matches A's cell 0; the rest have no match.
    batch = {"match_ab": jnp.asarray([[0, -1]]), "match_ba": jnp.asarray([[-1, 0]])}
    value = dual_softmax_matching({"feat_a": fa, "feat_b": fb}, batch)
    np.testing.assert_allclose(value, -(2 * on + 2 * off) / 2, rtol=1e-6)
    none = {"match_ab": jnp.asarray([[-1, -1]]), "match_ba": jnp.asarray([[-1, -1]])}
    assert float(dual_softmax_matching({"feat_a": fa, "feat_b": fb}, none)) == 0.0


def test_dual_softmax_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    fa = rng.normal(size=(1, 2, 2, 3))
    fb = rng.normal(size=(1, 2, 2, 3))
    batch = {"match_ab": jnp.asarray([[1, 0, -1, 3]]), "match_ba": jnp.asarray([[2, -1, 0, 1]])}

    def f(a):
        return dual_softmax_matching({"feat_a": a, "feat_b": jnp.asarray(fb, jnp.float32)},
                                     batch)

    grad = np.asarray(jax.grad(f)(jnp.asarray(fa, jnp.float32)))
    eps = 1e-2
    numeric = np.zeros_like(fa)
    for i in np.ndindex(fa.shape):
        up, down = fa.copy(), fa.copy()
        up[i] += eps
        down[i] -= eps
        numeric[i] = (float(f(jnp.asarray(up, jnp.float32)))
                      - float(f(jnp.asarray(down, jnp.float32)))) / (2 * eps)
    # Central differences in float32: O(eps^2) truncation, ~1e-5 / eps rounding.
    np.testing.assert_allclose(grad, numeric, atol=2e-3)


def test_registry_weights_and_errors():
    c = ml_collections.ConfigDict({"loss_terms": {"dual_softmax_matching": 0.5}})
    (term,) = resolve_loss_terms(c)
    assert (term.name, term.weight, term.needs_matches) == ("dual_softmax_matching", 0.5, True)
    assert needs_matches((term,))
    assert resolve_loss_terms(ml_collections.ConfigDict({"loss_terms": {
        "dual_softmax_matching": 0.0}})) == ()
    assert resolve_loss_terms(ml_collections.ConfigDict()) == ()
    with pytest.raises(InputError, match="config.loss_terms.nope: unknown loss term"):
        resolve_loss_terms({"loss_terms": {"nope": 1.0}})
    with pytest.raises(InputError, match="finite weight >= 0"):
        resolve_loss_terms({"loss_terms": {"dual_softmax_matching": -1.0}})
    with pytest.raises(InputError, match="cannot import module"):
        resolve_loss_terms({"loss_terms": {"mine": {"fn": "no_such_module:fn"}}})


def _pair_batch(rng, size: int, pairs: int = 2) -> dict:
    """Random images and the identity crop geometry of `pairs` pairs at `size` px."""
    return {"image_a": jnp.asarray(rng.normal(size=(pairs, size, size, 3)), jnp.float32),
            "image_b": jnp.asarray(rng.normal(size=(pairs, size, size, 3)), jnp.float32),
            "disp_a": jnp.zeros((pairs, 2)), "scale_a": jnp.ones((pairs, 2)),
            "disp_b": jnp.zeros((pairs, 2)), "scale_b": jnp.ones((pairs, 2))}


def _abs_pose_loss(pred, b):
    return jnp.abs(pred[:, 0] - b["err_t"]) + jnp.abs(pred[:, 1] - b["err_R"])


def test_train_step_adds_the_weighted_term():
    config = tiny_config()
    model = FSNet.from_config(config)
    s = config.image_size
    rng = np.random.default_rng(0)
    side = s // 4
    batch = {
        **_pair_batch(rng, s),
        "fundamental": jnp.asarray(random_fundamentals(2)),
        "err_t": jnp.asarray([3.0, 40.0]), "err_R": jnp.asarray([2.0, 20.0]),
        "re1": jnp.zeros(2),
        "match_ab": jnp.asarray(rng.integers(-1, side * side, (2, side * side)), jnp.int32),
        "match_ba": jnp.asarray(rng.integers(-1, side * side, (2, side * side)), jnp.int32),
    }
    tx = optax.adam
    state = create_train_state(model, tx(1e-3), seed=0)

    terms = resolve_loss_terms({"loss_terms": {"dual_softmax_matching": 2.0}})
    # With a matching-only warm-up of 2 steps, step 0 leaves the pose loss out of the objective
    # and step 2 puts it back (the step counter is in the state: one compiled program).
    step = jax.jit(make_train_step(model, tx, _abs_pose_loss, terms, pose_loss_after=2))
    state, metrics = step(state, batch, jnp.float32(1e-3))
    np.testing.assert_allclose(metrics["loss"], 2.0 * metrics["term_dual_softmax_matching"],
                               rtol=1e-5)
    state, _ = step(state, batch, jnp.float32(1e-3))
    state, metrics = step(state, batch, jnp.float32(1e-3))
    expected = metrics["pose_loss"] + 2.0 * metrics["term_dual_softmax_matching"]
    np.testing.assert_allclose(metrics["loss"], expected, rtol=1e-5)
    assert float(metrics["term_dual_softmax_matching"]) > 1.0  # random matches: far from 0
    assert float(metrics["finite"]) == 1.0


def test_pair_ranking_by_hand():
    # One pair, four hypotheses: RE1 1, 10, 3 px and one unknown (0: left out). Couples whose
    # RE1 differ by more than 2x: (1 < 10), (1 < 3), (3 < 10).
    pred = jnp.array([[1.0, 2.0], [10.0, 3.0], [5.0, 5.0], [0.0, 1.0]])
    batch = {"image_a": jnp.zeros((1, 4, 4, 3)), "re1": jnp.array([1.0, 10.0, 3.0, 0.0])}
    cost = np.array([2.0, 10.0, 5.0])
    expected = np.mean([np.log1p(np.exp((cost[i] - cost[j]) / 5.0))
                        for i, j in ((0, 1), (0, 2), (2, 1))])
    np.testing.assert_allclose(pair_ranking({"pred": pred}, batch), expected, rtol=1e-6)
    # Two pairs of two: only the first pair's couple counts (the second's RE1 are too close).
    batch2 = {"image_a": jnp.zeros((2, 4, 4, 3)), "re1": jnp.array([1.0, 4.0, 2.0, 3.0])}
    pred2 = jnp.array([[3.0, 0.0], [1.0, 0.0], [0.0, 9.0], [0.0, 1.0]])
    np.testing.assert_allclose(pair_ranking({"pred": pred2}, batch2),
                               np.log1p(np.exp((3.0 - 1.0) / 5.0)), rtol=1e-6)


def test_epipolar_attention_matching_by_hand():
    # One pair, one query per direction, three samples at x = 0, 1, 2 on y = 0; the match of
    # A's query is at x = 1 (on the middle sample), B's query has no match.
    samples = jnp.array([[[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]]])  # [B=1, Q=1, D=3, 2]
    logits = jnp.array([[[[0.0, 2.0], [1.0, 3.0], [0.5, 0.5]]]])  # [1, 1, 3, H=2]
    outputs = {"logits_ab": logits, "logits_ba": logits, "samples_in_b": samples,
               "samples_in_a": samples, "query_cells": jnp.array([0])}
    nan = np.nan
    batch = {"match_xy_ab": jnp.array([[[1.0, 0.0]]]), "match_xy_ba": jnp.array([[[nan, nan]]])}
    sigma = 0.5
    d2 = np.array([1.0, 0.0, 1.0])
    target = np.exp(-d2 / (2 * sigma ** 2))
    target /= target.sum()
    mean_logits = np.array([1.0, 2.0, 0.5])
    logp = mean_logits - np.log(np.exp(mean_logits).sum())
    expected = -(target * logp).sum()
    got = epipolar_attention_matching(outputs, batch, sigma)
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    # A match more than 1 map pixel from every sample is not covered: no query counts.
    far = {**batch, "match_xy_ab": jnp.array([[[1.0, 3.0]]])}
    assert float(epipolar_attention_matching(outputs, far, sigma)) == 0.0


def test_train_step_with_the_attention_term_on_the_ground_truth():
    config = tiny_config()
    model = FSNet.from_config(config)
    s = config.image_size
    rng = np.random.default_rng(1)
    side = s // 4
    xy = rng.uniform(0, side - 1, (2, side * side, 2))
    xy[:, ::3] = np.nan
    batch = {
        **_pair_batch(rng, s),
        "fundamental": jnp.asarray(random_fundamentals(4).reshape(2, 2, 3, 3)),
        "fundamental_gt": jnp.asarray(random_fundamentals(2, seed=3)),
        "err_t": jnp.asarray([[3.0, 40.0], [5.0, 9.0]]),
        "err_R": jnp.asarray([[2.0, 20.0], [1.0, 30.0]]),
        "re1": jnp.asarray([[0.5, 20.0], [1.0, 1.5]]),
        "match_xy_ab": jnp.asarray(xy, jnp.float32), "match_xy_ba": jnp.asarray(xy, jnp.float32),
    }
    tx = optax.adam
    state = create_train_state(model, tx(1e-3), seed=0)

    terms = resolve_loss_terms({"loss_terms": {"epipolar_attention_matching": 0.5,
                                               "pair_ranking": 1.0}})
    assert [t.needs_attention for t in terms] == [True, False]
    step = jax.jit(make_train_step(model, tx, _abs_pose_loss, terms))
    new_state, metrics = step(state, batch, jnp.float32(1e-3))
    expected = (metrics["pose_loss"] + 0.5 * metrics["term_epipolar_attention_matching"]
                + metrics["term_pair_ranking"])
    np.testing.assert_allclose(metrics["loss"], expected, rtol=1e-5)
    # Random features: the attention is near uniform over the samples, far from the target.
    assert float(metrics["term_epipolar_attention_matching"]) > 0.5
    assert float(metrics["finite"]) == 1.0
    # The term reaches the epipolar layer's query projection.
    before = state.params["layers_" + str(len(config.layer_names) - 1)]["q_proj"]["kernel"]
    after = new_state.params["layers_" + str(len(config.layer_names) - 1)]["q_proj"]["kernel"]
    assert float(jnp.abs(after - before).max()) > 0

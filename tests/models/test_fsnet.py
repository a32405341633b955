"""FSNet model behaviour on a tiny configuration: invariances, edge cases, training, variants."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fsnet_testing import (
    random_fundamentals,
    random_variables,
    special_fundamentals,
    tiny_config,
)

from fsnet_jax.models.fsnet import FSNet, Geometry
from fsnet_jax.scoring import FSNetScorer

CONFIG = tiny_config()
VARIABLES = random_variables(CONFIG, seed=0)


def test_order_invariance(scorer, images):
    a, b = images
    fs = random_fundamentals(6, seed=3, size=90.0)
    ab = scorer.score_images(a, b, fs)
    ba = scorer.score_images(b, a, np.transpose(fs, (0, 2, 1)))
    np.testing.assert_allclose(ab, ba, rtol=0, atol=1e-4)


def test_scale_and_sign_invariance(scorer, images):
    a, b = images
    fs = np.concatenate([random_fundamentals(5, seed=4, size=90.0),
                         special_fundamentals(80, 100)[:3]])
    base = scorer.score_images(a, b, fs)
    for factor in (7.0, -1.0, -0.003):
        np.testing.assert_allclose(scorer.score_images(a, b, factor * fs), base, atol=1e-4)


def test_edge_cases_are_finite_and_isolated(scorer, images):
    a, b = images
    good = random_fundamentals(5, seed=5, size=90.0)
    special = special_fundamentals(80, 100)
    alone = scorer.score_images(a, b, good)
    with pytest.warns(RuntimeWarning, match="not finite"):
        mixed = scorer.score_images(a, b, np.concatenate([good[:2], special, good[2:]]))
    # Vertical lines, horizontal lines and lines missing the image are finite...
    assert np.all(np.isfinite(mixed[2:5]))
    # ...the NaN hypothesis scores NaN...
    assert np.all(np.isnan(mixed[5]))
    # ...and nothing spills over to the other hypotheses of the batch.
    rest = np.concatenate([mixed[:2], mixed[6:]])
    np.testing.assert_allclose(rest, alone, rtol=1e-5, atol=1e-4)


def test_predictions_depend_on_the_hypothesis(scorer, images):
    a, b = images
    out = scorer.score_images(a, b, random_fundamentals(8, seed=8, size=90.0))
    assert np.std(out[:, 0]) > 1e-3 and np.std(out[:, 1]) > 1e-3


def test_training_forward_updates_batch_stats():
    model = FSNet.from_config(CONFIG, score_maps=False)
    s = CONFIG.image_size
    rng = np.random.default_rng(9)
    imgs = jnp.asarray(rng.normal(size=(2, 3, s, s, 3)), jnp.float32)
    fs = jnp.asarray(random_fundamentals(3, seed=9, size=float(s)))
    geo = Geometry(jnp.zeros((3, 2)), jnp.ones((3, 2)), jnp.zeros((3, 2)), jnp.ones((3, 2)))
    # One program for the forward pass and its gradient (each is a CPU minute to compile).
    def loss(params):
        pred, updates = model.apply({"params": params, "batch_stats": VARIABLES["batch_stats"]},
                                    imgs[0], imgs[1], fs, geo, train=True, mutable=["batch_stats"])
        return jnp.mean(pred), (pred, updates)

    (_, (out, updates)), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(
        VARIABLES["params"])
    assert out.shape == (3, 2) and np.all(np.isfinite(out))
    before = jax.tree.leaves(VARIABLES["batch_stats"])
    after = jax.tree.leaves(updates["batch_stats"])
    assert any(not np.allclose(x, y) for x, y in zip(before, after, strict=True))
    norms = [float(jnp.abs(g).max()) for g in jax.tree.leaves(grads)]
    assert all(np.isfinite(norms)) and max(norms) > 0


def test_bfloat16_compute_is_close(images):
    a, b = images
    cfg = tiny_config(dtype="bfloat16")
    fs = random_fundamentals(4, seed=10, size=90.0)
    out16 = FSNetScorer(cfg, VARIABLES, epipolar_kernel="xla").score_images(a, b, fs)
    out32 = FSNetScorer(CONFIG, VARIABLES, epipolar_kernel="xla").score_images(a, b, fs)
    assert np.all(np.isfinite(out16))
    np.testing.assert_allclose(out16, out32, rtol=0.05, atol=1.0)


def test_full_attention_config(images):
    a, b = images
    cfg = tiny_config(attention="full")
    fs = random_fundamentals(3, seed=12, size=90.0)
    full = FSNetScorer(cfg, VARIABLES).score_images(a, b, fs)
    linear = FSNetScorer(CONFIG, VARIABLES).score_images(a, b, fs)
    assert np.all(np.isfinite(full)) and not np.allclose(full, linear, atol=1e-3)

"""FSNet model behaviour on a tiny configuration: invariances, edge cases, chunking, kernels."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fsnet_testing import random_fundamentals, random_images, random_variables, tiny_config

from fsnet_jax.errors import InputError
from fsnet_jax.models.fsnet import FSNet, Geometry
from fsnet_jax.scoring import FSNetScorer

CONFIG = tiny_config()
VARIABLES = random_variables(CONFIG, seed=0)


@pytest.fixture(scope="module")
def scorer():
    return FSNetScorer(CONFIG, VARIABLES, chunk_size=8)


@pytest.fixture(scope="module")
def images():
    # Different sizes and aspect ratios, so crop offsets and scales differ between A and B.
    a, _ = random_images(96, seed=1, height=72)
    _, b = random_images(80, seed=2, height=100)
    return a, b


def special_fundamentals(width: float, height: float) -> np.ndarray:
    """Horizontal lines, vertical lines, lines that miss image B, and a NaN hypothesis."""
    horizontal = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0.0]])  # pure x translation
    vertical = np.array([[0, 0, 1], [0, 0, 0], [-1, 0, 0.0]])  # pure y translation
    miss = np.zeros((3, 3))
    miss[1, 2], miss[2, 2] = 1.0, 10 * height  # y = -10 H for every point: off image B
    nan = np.full((3, 3), np.nan)
    return np.stack([horizontal, vertical, miss, nan])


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


def test_chunking_and_padding_do_not_change_outputs(images):
    a, b = images
    fs = random_fundamentals(11, seed=6, size=90.0)
    one = FSNetScorer(CONFIG, VARIABLES, chunk_size=1).score_images(a, b, fs)
    four = FSNetScorer(CONFIG, VARIABLES, chunk_size=4).score_images(a, b, fs)
    np.testing.assert_allclose(four, one, rtol=1e-5, atol=1e-4)


def test_compiles_once_per_chunk_size(images):
    a, b = images
    sc = FSNetScorer(CONFIG, VARIABLES, chunk_size=8)
    jitted = sc._score if sc.epipolar_kernel == "xla" else sc._samples
    # Chunks of 8; remainders padded to 1, 2, 4 or 8: four shapes whatever N is.
    for n in (1, 2, 3, 8):
        sc.score_images(a, b, random_fundamentals(n, seed=n, size=90.0))
    compiled = jitted._cache_size()
    for n in (5, 9, 13, 16, 30, 31):
        out = sc.score_images(a, b, random_fundamentals(n, seed=n, size=90.0))
        assert out.shape == (n, 2)
    assert jitted._cache_size() == compiled


@pytest.mark.parametrize("score_maps", [True, False])
def test_host_kernel_matches_pure_jax(images, score_maps):
    a, b = images
    fs = np.concatenate([random_fundamentals(6, seed=7, size=90.0),
                         special_fundamentals(80, 100)[:3]])
    xla = FSNetScorer(CONFIG, VARIABLES, chunk_size=4, score_maps=score_maps,
                      epipolar_kernel="xla").score_images(a, b, fs)
    host = FSNetScorer(CONFIG, VARIABLES, chunk_size=4, epipolar_kernel="host"
                       ).score_images(a, b, fs)
    np.testing.assert_allclose(host, xla, atol=1e-4)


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


def test_bad_inputs(scorer, images):
    a, b = images
    with pytest.raises(InputError, match=r"\[N, 3, 3\]"):
        scorer.score_images(a, b, np.zeros((4, 3)))
    with pytest.raises(InputError, match="uint8"):
        scorer.score_images(a.astype(np.float32), b, np.eye(3)[None])
    with pytest.raises(InputError, match="disp0"):
        scorer.score_preprocessed(np.zeros((1, 64, 64, 3)), np.zeros((1, 64, 64, 3)),
                                  np.eye(3)[None], [1, 2, 3], [1, 1], [0, 0], [1, 1])
    with pytest.raises(InputError, match="image1"):
        scorer.score_preprocessed(np.zeros((1, 64, 64, 3)), np.zeros((1, 32, 32, 3)),
                                  np.eye(3)[None], [0, 0], [1, 1], [0, 0], [1, 1])
    with pytest.raises(InputError, match="every hypothesis scored NaN"):
        scorer.best(np.full((3, 2), np.nan))


def test_best_ignores_nan():
    pred = np.array([[5.0, 1.0], [np.nan, np.nan], [2.0, 3.0], [4.0, 4.0]])
    best = FSNetScorer.best(pred)
    assert best.index == 2 and best.error == 3.0 and best.error_t == 2.0 and best.error_R == 3.0


def test_essential_to_fundamental():
    K_a = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    K_b = np.array([[450.0, 0, 300], [0, 460, 200], [0, 0, 1]])
    E = np.random.default_rng(11).normal(size=(2, 3, 3))
    F = FSNetScorer.essential_to_fundamental(E, K_a, K_b)
    np.testing.assert_allclose(K_b.T @ F @ K_a, E, atol=1e-9)
    with pytest.raises(InputError, match="K0"):
        FSNetScorer.essential_to_fundamental(E, np.zeros((3, 3)), K_b)


def test_full_attention_config(images):
    a, b = images
    cfg = tiny_config(attention="full")
    fs = random_fundamentals(3, seed=12, size=90.0)
    full = FSNetScorer(cfg, VARIABLES).score_images(a, b, fs)
    linear = FSNetScorer(CONFIG, VARIABLES).score_images(a, b, fs)
    assert np.all(np.isfinite(full)) and not np.allclose(full, linear, atol=1e-3)

"""`FSNetScorer` (`fsnet_jax.scoring`): chunking and compilation, the host kernel against the
pure-JAX path, bad inputs, the best hypothesis, essential matrices, the Winograd setting and
filters. (Host-kernel calls over several chunks: tests/runtime/test_host_scoring.py.)
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from fsnet_testing import (
    random_fundamentals,
    random_images,
    random_variables,
    special_fundamentals,
    tiny_config,
)

from fsnet_jax import scoring
from fsnet_jax.errors import InputError
from fsnet_jax.models.fsnet import FSNet
from fsnet_jax.runtime.scoring_backend import WINOGRAD_ENV
from fsnet_jax.scoring import FSNetScorer

CONFIG = tiny_config()
VARIABLES = random_variables(CONFIG, seed=0)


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


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the choice applies on the CPU only")
def test_the_scorer_reads_the_setting_and_scores_the_same_up_to_rounding(monkeypatch):
    config = tiny_config()
    variables = random_variables(config, seed=3)
    a, b = random_images(80, seed=4, height=64)
    fs = random_fundamentals(12, seed=5)
    scores = {}
    for setting in ("off", "on"):
        monkeypatch.setenv(WINOGRAD_ENV, setting)
        scorer = FSNetScorer(config, variables, chunk_size=8)
        assert scorer.model.winograd is (setting == "on")
        # The host path's encode (a model without score maps) gets the same setting.
        assert scorer._encode is scoring._compiled_functions(FSNet.from_config(
            config, score_maps=False, winograd=setting == "on"))[0]
        scores[setting] = scorer.score_images(a, b, fs)
    assert np.all(np.isfinite(scores["on"]))
    # Outputs of tens of degrees; float32 rounding through the network moves them by ~1e-5.
    np.testing.assert_allclose(scores["on"], scores["off"], rtol=0, atol=1e-3)
    monkeypatch.setenv(WINOGRAD_ENV, "sometimes")
    with pytest.raises(InputError, match="FSNET_JAX_WINOGRAD"):
        FSNetScorer(config, variables)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the choice applies on the CPU only")
def test_the_scorer_recomputes_the_filters_when_given_new_weights(monkeypatch):
    """A scorer reused with other weights (training's validation, the sweep report) must not
    encode with the filters of the old ones."""
    monkeypatch.setenv(WINOGRAD_ENV, "on")
    config = tiny_config()
    a, b = random_images(80, seed=8, height=64)
    fs = random_fundamentals(8, seed=9)
    reused = FSNetScorer(config, random_variables(config, seed=10), chunk_size=8)
    reused.score_images(a, b, fs)
    new = random_variables(config, seed=11)
    reused.variables = new
    np.testing.assert_array_equal(reused.score_images(a, b, fs),
                                  FSNetScorer(config, new, chunk_size=8).score_images(a, b, fs))

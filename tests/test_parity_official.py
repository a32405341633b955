"""Parity with the official PyTorch implementation on its own outputs (../shared fixture).

The fixture's weights are random (not trained) with randomised normalisation statistics and
regressor heads scaled so outputs land near 25 degrees; hypotheses differ by ~0.03-0.06, so the
1e-3 tolerance tells hypotheses apart. Hypotheses 61 (vertical lines) and 62 (forward motion) are
ill conditioned in the official sampling rule (float32 and float64 official runs differ by 0.23 and
0.03 there): only finiteness is required for them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fsnet_testing import official_fixture

import fsnet_jax
from fsnet_jax.models.fsnet import FSNet, Geometry, hypothesis_positions
from fsnet_jax.preprocessing import preprocess
from fsnet_jax.runtime.scoring_backend import WINOGRAD_ENV

ILL_CONDITIONED = (61, 62)


@pytest.fixture(scope="module")
def fixture():
    root = official_fixture()
    ref = dict(np.load(root / "fsnet_reference_io.npz"))
    config, variables = fsnet_jax.load_checkpoint(root / "fsnet_random_weights.pth")
    return root, ref, config, variables


def nhwc(x):
    return np.transpose(x, (0, 2, 3, 1))


def geometry(ref):
    return Geometry(*(jnp.asarray(ref[k][0]) for k in ("disp_a", "scale_a", "disp_b", "scale_b")))


@pytest.fixture(scope="module")
def encoded(fixture):
    _, ref, config, variables = fixture
    model = FSNet.from_config(config)
    pair = jax.jit(lambda v, a, b: model.apply(v, a, b, method=FSNet.encode))(
        variables, nhwc(ref["image_a"]), nhwc(ref["image_b"]))
    return model, jax.tree.map(lambda x: x[0], pair)


def test_config_is_the_official_one(fixture):
    _, _, config, _ = fixture
    assert config.to_dict() == fsnet_jax.official_model_config().to_dict()


@pytest.mark.parametrize("winograd", [False, True])
def test_extractor(fixture, winograd):
    _, ref, config, variables = fixture
    model = FSNet.from_config(config, winograd=winograd)
    images = np.concatenate([nhwc(ref["image_a"]), nhwc(ref["image_b"])])
    feats = jax.jit(lambda v, x: model.apply(v, x, method=lambda m, x: m.extractor(x)))(
        variables, images)
    np.testing.assert_allclose(feats[0], nhwc(ref["extractor_a"])[0], atol=1e-3)
    np.testing.assert_allclose(feats[1], nhwc(ref["extractor_b"])[0], atol=1e-3)


def test_shared_transformer(fixture, encoded):
    _, ref, _, _ = fixture
    _, pair = encoded
    np.testing.assert_allclose(pair.feat_a, nhwc(ref["transformer_a"])[0], atol=1e-3)
    np.testing.assert_allclose(pair.feat_b, nhwc(ref["transformer_b"])[0], atol=1e-3)


def test_sampling_positions(fixture, encoded):
    _, ref, _, _ = fixture
    model, _ = encoded
    expected = ref["sampling_positions_in_b"]
    fs = jnp.asarray(ref["fundamentals"][: len(expected)])
    kwargs = model.sampling_kwargs()
    got = jax.jit(jax.vmap(lambda f: hypothesis_positions(f, geometry(ref), **kwargs)[0]))(fs)
    got = np.asarray(got)
    inside = ((expected[..., 0] >= 0) & (expected[..., 0] <= 63) & (expected[..., 1] >= 0)
              & (expected[..., 1] <= 63))
    assert inside.mean() > 0.3
    np.testing.assert_allclose(got[inside], expected[inside], atol=1e-2)


def line_slopes(ref, fundamental, query_side):
    """|dy/dx| of each query's epipolar line in the other image (official coordinates)."""
    from fsnet_jax.models.epipolar_sampling import query_grid

    q = query_grid(64, 2)
    disp, scale = ref[f"disp_{query_side}"][0], ref[f"scale_{query_side}"][0] / 4
    pts = np.c_[q / scale + disp, np.ones(len(q))]
    lines = pts @ np.asarray(fundamental, np.float64).T
    return np.abs(lines[:, 0]) / np.maximum(np.abs(lines[:, 1]), 1e-300)


def test_epipolar_attention_outputs(fixture, encoded):
    """Within 1e-3 wherever the official line parametrisation y = m x + k is well conditioned.

    For steep lines (|m| > 10) the official float32 positions carry errors of ~|m| ulps of the
    original x coordinate (up to 4e-3 feature-map pixels, see the fixture README), which the
    fixture's random, high-gradient feature maps turn into up to 4.2e-3 in the outputs; there the
    bound is 1e-2. Measured: <= 1.5e-4 on every query with |m| <= 10.
    """
    _, ref, _, variables = fixture
    model, pair = encoded
    n = len(ref["epipolar_features_a"])
    fs = jnp.asarray(ref["fundamentals"][:n])

    def outputs(m, pair, fs, geo):
        taps = m.hypothesis_taps(fs, geo)
        return m.epipolar_outputs(pair, *m.epipolar_messages(pair, taps))

    fa, fb = jax.jit(lambda v, p, f: model.apply(v, p, f, geometry(ref), method=outputs))(
        variables, pair, fs)
    checked = 0
    for got, key, side, transpose in ((fa, "a", "a", False), (fb, "b", "b", True)):
        diff = np.abs(np.asarray(got) - nhwc(ref[f"epipolar_features_{key}"]))
        diff = diff.max(axis=-1).reshape(n, -1)  # [hypothesis, query]
        for h in range(n):
            f = ref["fundamentals"][h]
            slopes = line_slopes(ref, f.T if transpose else f, side)
            stable = slopes <= 10
            assert diff[h][stable].max(initial=0) <= 1e-3, (key, h)
            assert diff[h].max() <= 1e-2, (key, h)
            checked += stable.sum()
    assert checked > 0.8 * 2 * n * 1024


def check_pose_errors(got, expected, rows):
    for i, row in enumerate(rows):
        if row in ILL_CONDITIONED:
            assert np.all(np.isfinite(got[i])), f"hypothesis {row} is not finite"
        else:
            np.testing.assert_allclose(got[i], expected[row], atol=1e-3,
                                       err_msg=f"hypothesis {row}")


@pytest.mark.parametrize("winograd", ["off", "on"])
def test_pose_errors_default_scorer(fixture, winograd, monkeypatch):
    """Both settings of the CPU scorer's Winograd convolutions, whichever this CPU's default."""
    _, ref, config, variables = fixture
    monkeypatch.setenv(WINOGRAD_ENV, winograd)
    scorer = fsnet_jax.FSNetScorer(config, variables)
    got = scorer.score_preprocessed(nhwc(ref["image_a"]), nhwc(ref["image_b"]),
                                    ref["fundamentals"], ref["disp_a"][0], ref["scale_a"][0],
                                    ref["disp_b"][0], ref["scale_b"][0])
    check_pose_errors(got, ref["pose_errors"], range(len(got)))


def test_pose_errors_pure_jax_path(fixture):
    _, ref, config, variables = fixture
    rows = [0, 1, 2, 3, 60, 61, 62, 63]
    scorer = fsnet_jax.FSNetScorer(config, variables, chunk_size=8, epipolar_kernel="xla")
    got = scorer.score_preprocessed(nhwc(ref["image_a"]), nhwc(ref["image_b"]),
                                    ref["fundamentals"][rows], ref["disp_a"][0],
                                    ref["scale_a"][0], ref["disp_b"][0], ref["scale_b"][0])
    check_pose_errors(got, ref["pose_errors"], rows)


def test_score_images_reproduces_the_official_preprocessing(fixture):
    _, ref, config, variables = fixture
    for key in ("a", "b"):
        pre = preprocess(ref[f"image_{key}_uint8"], config.image_size)
        np.testing.assert_allclose(pre.disp, ref[f"disp_{key}"][0])
        np.testing.assert_allclose(pre.scale, ref[f"scale_{key}"][0], rtol=1e-6)
        # Bilinear, half-pixel centres, no antialiasing; the fixture's resize differs from ours
        # (OpenCV and an exact float64 evaluation agree to 1e-7) by at most half a grey level, a
        # wrong crop or interpolation by a hundred times more.
        diff = np.abs(pre.image - nhwc(ref[f"image_{key}"]))
        assert diff.max() * 0.229 < 0.5 / 255 + 1e-4
    # score_images is preprocess + score_preprocessed with the crop geometry carried along.
    fs = ref["fundamentals"][:6]
    scorer = fsnet_jax.FSNetScorer(config, variables)
    got = scorer.score_images(ref["image_a_uint8"], ref["image_b_uint8"], fs)
    pa = preprocess(ref["image_a_uint8"], config.image_size)
    pb = preprocess(ref["image_b_uint8"], config.image_size)
    expected = scorer.score_preprocessed(pa.image, pb.image, fs, pa.disp, pa.scale, pb.disp,
                                         pb.scale)
    np.testing.assert_array_equal(got, expected)


def test_converted_checkpoint_round_trip(fixture, tmp_path):
    root, _, config, variables = fixture
    out = fsnet_jax.save_checkpoint(tmp_path / "converted", config, variables)
    config2, variables2 = fsnet_jax.load_checkpoint(out)
    assert config2.to_dict() == config.to_dict()
    for x, y in zip(jax.tree.leaves(variables), jax.tree.leaves(variables2), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(fsnet_jax.checkpoint.io.CheckpointError, match="already exists"):
        fsnet_jax.save_checkpoint(out, config, variables)

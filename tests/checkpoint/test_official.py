"""Official state-dict names and layouts -> Flax variables, and errors when they do not match."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fsnet_testing import official_fixture, tiny_config

import fsnet_jax
from fsnet_jax.checkpoint.io import variable_shapes
from fsnet_jax.checkpoint.official import infer_config, state_dict_to_variables, torch_key_to_flax
from fsnet_jax.checkpoint.torch_pickle import load_torch_state_dict
from fsnet_jax.config import official_model_config
from fsnet_jax.errors import CheckpointError


@pytest.fixture(scope="module")
def state_dict():
    return load_torch_state_dict(official_fixture() / "fsnet_random_weights.pth")


@pytest.fixture(scope="module")
def shapes():
    return variable_shapes(official_model_config())


def test_every_official_key_has_a_place(state_dict):
    keys = json.loads((official_fixture() / "official_state_dict_shapes.json").read_text())
    assert list(keys) == list(state_dict)
    targets = [torch_key_to_flax(k) for k in keys]
    assert sum(t is None for t in targets) == 30  # the BatchNorm num_batches_tracked counters
    assert len({t for t in targets if t is not None}) == len(keys) - 30


@pytest.mark.parametrize("key, path, collection", [
    ("extractor.layer2.0.downsample.1.running_mean",
     ("extractor", "layer2_0", "downsample_bn", "mean"), "batch_stats"),
    ("extractor.layer3_outconv2.1.weight", ("extractor", "layer3_outconv2_bn1", "scale"),
     "params"),
    ("transformer.layers.7.mlp.0.weight", ("layers_7", "mlp_0", "kernel"), "params"),
    ("transformer.layers.3.norm2.bias", ("layers_3", "norm2", "bias"), "params"),
    ("rel_err.process_volume.resblock4.shortcut.0.weight",
     ("rel_err", "resblock4", "shortcut", "kernel"), "params"),
    ("rel_err.flat_conv_r.conv2.0.bias", ("rel_err", "flat_conv_r", "conv2", "bias"), "params"),
])
def test_names(key, path, collection):
    assert torch_key_to_flax(key) == (collection, path)


def test_layouts(state_dict, shapes):
    variables = state_dict_to_variables(state_dict, shapes)
    conv = state_dict["extractor.conv1.weight"]  # [out, in, kh, kw]
    np.testing.assert_array_equal(variables["params"]["extractor"]["conv1"]["kernel"],
                                  conv.transpose(2, 3, 1, 0))
    lin = state_dict["transformer.layers.0.q_proj.weight"]  # [out, in]
    np.testing.assert_array_equal(variables["params"]["layers_0"]["q_proj"]["kernel"], lin.T)
    head = state_dict["rel_err.flat_conv.conv3.weight"]  # [1, 512, 1, 1] 1x1 conv
    np.testing.assert_array_equal(variables["params"]["rel_err"]["flat_conv"]["conv3"]["kernel"],
                                  head[:, :, 0, 0].T)


def test_missing_unexpected_and_misshaped_are_listed(state_dict, shapes):
    bad = dict(state_dict)
    del bad["transformer.layers.2.k_proj.weight"]
    bad["transformer.layers.2.extra.weight"] = np.zeros((3, 3), np.float32)
    bad["rel_err.flat_conv.conv1.0.bias"] = np.zeros(7, np.float32)
    with pytest.raises(CheckpointError) as err:
        state_dict_to_variables(bad, shapes, "bad.pth")
    msg = str(err.value)
    assert "bad.pth" in msg
    assert "missing (1)" in msg and "layers_2/k_proj/kernel" in msg
    assert "unexpected (1)" in msg and "transformer.layers.2.extra.weight" in msg
    assert "mis-shaped (1)" in msg and "rel_err.flat_conv.conv1.0.bias" in msg


def test_config_mismatch(state_dict):
    with pytest.raises(CheckpointError, match="does not match the model config"):
        fsnet_jax.load_checkpoint(official_fixture() / "fsnet_random_weights.pth",
                                  config=tiny_config())


def test_infer_config(state_dict):
    assert infer_config(state_dict).to_dict() == official_model_config().to_dict()
    with pytest.raises(CheckpointError, match="not an FSNet state dict"):
        infer_config({"foo.weight": np.zeros(3)})


def test_directory_that_is_not_a_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="not a converted FSNet checkpoint"):
        fsnet_jax.load_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="do not exist"):
        fsnet_jax.load_checkpoint(tmp_path / "missing.pth")

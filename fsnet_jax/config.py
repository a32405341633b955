"""FSNet architecture configuration.

`official_model_config()` is the configuration shared by all four published checkpoints
(indoor/outdoor x fundamental/essential); every field the official code can change is a field here.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import ml_collections

from fsnet_jax.errors import InputError
from fsnet_jax.preprocessing import RESIZE_MODES

# The stride of the feature extractor's output: its maps are image_size / 4 on a side.
DOWN_FACTOR = 4
_LAYER_KINDS = ("self", "cross", "cross-epi")


def official_model_config() -> ml_collections.ConfigDict:
    """The official FSNet architecture (input 256x256, d_model 128, 8 heads, D = 45)."""
    c = ml_collections.ConfigDict()
    c.image_size = 256  # pixels, square network input after centre crop + resize
    c.initial_dim = 128  # channels of the 7x7 stem conv
    c.block_dims = (128, 196, 256, 256)  # ResNet layer1..layer4 widths
    c.d_model = 128  # extractor output / attention width
    c.num_heads = 8
    # The shared attention layers run once per pair; the final 'cross-epi' entry is the epipolar
    # cross-attention layer that runs once per hypothesis (and must be last, exactly once).
    c.layer_names = ("self", "cross", "self", "cross", "self", "cross", "self", "cross-epi")
    c.attention = "linear"  # 'linear' (elu+1 kernel) or 'full' (softmax) for the shared layers
    c.num_samples = 45  # D: points sampled along each epipolar line
    c.sample_spacing = 8.0  # pixels of the network input between consecutive line samples
    c.query_step = 2  # feature-map pixels between epipolar queries (32x32 queries at 256 input)
    c.regressor_dim = 512  # width of the pose-error regressor's last block and its MLP heads
    c.batch_norm_eps = 1e-5
    c.layer_norm_eps = 1e-5
    c.attention_eps = 1e-6
    c.dtype = "float32"  # compute dtype: 'float32' or 'bfloat16' (parameters stay float32)
    # Input resampling (`preprocessing.RESIZE_MODES`): the official 'bilinear', or 'area'
    # (antialiased) for models trained from scratch at small input sizes.
    c.resize = "bilinear"
    return c


def small_model_config(**overrides: Any) -> ml_collections.ConfigDict:
    """A small FSNet for 2 CPU cores and tests: 64 px input, the official layer kinds at an
    eighth of the widths (d_model 32, 4 heads), one self and one cross layer before the epipolar
    one; `overrides` set any field (e.g. `image_size=96`)."""
    c = official_model_config()
    c.image_size = 64
    c.initial_dim = 16
    c.block_dims = (16, 24, 32, 32)
    c.d_model = 32
    c.num_heads = 4
    c.layer_names = ("self", "cross", "cross-epi")
    c.regressor_dim = 32
    c.update(overrides)
    return c


def validate_model_config(config: ml_collections.ConfigDict) -> None:
    """Raises `InputError` naming the field when `config` is not a buildable FSNet."""
    names = tuple(config.layer_names)
    bad = [n for n in names if n not in _LAYER_KINDS]
    if bad:
        raise InputError(f"config.layer_names: unknown layer kinds {bad}; expected {_LAYER_KINDS}")
    if names.count("cross-epi") != 1 or names[-1] != "cross-epi":
        raise InputError(
            f"config.layer_names must end with exactly one 'cross-epi' layer, got {list(names)}"
        )
    if config.d_model % config.num_heads:
        raise InputError(
            f"config.d_model ({config.d_model}) must be divisible by num_heads ({config.num_heads})"
        )
    if config.attention not in ("linear", "full"):
        raise InputError(f"config.attention must be 'linear' or 'full', got {config.attention!r}")
    # The extractor downsamples 16x before its FPN upsamples back to 1/4.
    if config.image_size % 16:
        raise InputError(f"config.image_size must be a multiple of 16, got {config.image_size}")
    if (config.image_size // DOWN_FACTOR) % config.query_step:
        raise InputError(
            f"config.query_step ({config.query_step}) must divide the feature map side "
            f"({config.image_size // DOWN_FACTOR})"
        )
    if config.dtype not in ("float32", "bfloat16"):
        raise InputError(f"config.dtype must be 'float32' or 'bfloat16', got {config.dtype!r}")
    if config.get("resize", "bilinear") not in RESIZE_MODES:
        raise InputError(f"config.resize must be one of {sorted(RESIZE_MODES)}, got "
                         f"{config.resize!r}")
    if len(config.block_dims) != 4:
        raise InputError(f"config.block_dims must have 4 entries, got {config.block_dims}")


def config_to_dict(config: ml_collections.ConfigDict) -> dict[str, Any]:
    """A JSON-serialisable dict of `config` (tuples become lists)."""
    return json.loads(config.to_json())


def config_from_dict(d: Mapping[str, Any]) -> ml_collections.ConfigDict:
    """Rebuilds a model config from `config_to_dict` output, filling missing fields with defaults.

    Unknown fields are an error: a checkpoint written by a newer version must not be half-read.
    """
    config = official_model_config()
    unknown = sorted(set(d) - set(config.keys()))
    if unknown:
        raise InputError(f"unknown model config fields {unknown}")
    with config.unlocked():
        for key, value in d.items():
            default = config[key]
            config[key] = tuple(value) if isinstance(default, tuple) else type(default)(value)
    validate_model_config(config)
    return config

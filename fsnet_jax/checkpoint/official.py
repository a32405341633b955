"""Mapping between the official PyTorch state dict and this project's Flax variables.

Names: `extractor.layer2.0.downsample.1.running_mean` becomes
`batch_stats/extractor/layer2_0/downsample_bn/mean`, `transformer.layers.7.mlp.0.weight` becomes
`params/layers_7/mlp_0/kernel`, `rel_err.process_volume.resblock1.conv1.weight` becomes
`params/rel_err/resblock1/conv1/kernel`. Layouts: conv weights OIHW -> HWIO, linear weights
[out, in] -> [in, out], the regressor heads' 1x1 convs -> Dense kernels.
"""

from __future__ import annotations

import re
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from fsnet_jax.config import official_model_config, validate_model_config
from fsnet_jax.errors import CheckpointError

# (pattern on the torch key, replacement of the module path). Applied in order, first match wins.
_MODULE_RULES = [
    (r"^extractor\.layer(\d)\.(\d)\.downsample\.0$", r"extractor/layer\1_\2/downsample_conv"),
    (r"^extractor\.layer(\d)\.(\d)\.downsample\.1$", r"extractor/layer\1_\2/downsample_bn"),
    (r"^extractor\.layer(\d)\.(\d)\.(\w+)$", r"extractor/layer\1_\2/\3"),
    (r"^extractor\.(layer\d_outconv2)\.0$", r"extractor/\1_conv0"),
    (r"^extractor\.(layer\d_outconv2)\.1$", r"extractor/\1_bn1"),
    (r"^extractor\.(layer\d_outconv2)\.3$", r"extractor/\1_conv3"),
    (r"^extractor\.(\w+)$", r"extractor/\1"),
    (r"^transformer\.layers\.(\d+)\.mlp\.(\d)$", r"layers_\1/mlp_\2"),
    (r"^transformer\.layers\.(\d+)\.(\w+)$", r"layers_\1/\2"),
    (r"^rel_err\.process_volume\.(resblock\d)\.shortcut\.0$", r"rel_err/\1/shortcut"),
    (r"^rel_err\.process_volume\.(resblock\d)\.(\w+)$", r"rel_err/\1/\2"),
    (r"^rel_err\.(flat_conv(?:_r)?)\.(conv\d)(?:\.0)?$", r"rel_err/\1/\2"),
]


def _is_norm(module_path: str) -> bool:
    leaf = module_path.rsplit("/", 1)[-1]
    return bool(re.match(r"^(bn\d|downsample_bn|layer\d_outconv2_bn1|norm\d)$", leaf))


def torch_key_to_flax(key: str) -> tuple[str, tuple[str, ...]] | None:
    """('params' | 'batch_stats', path) for an official state-dict key; None for ignored keys."""
    module, _, leaf = key.rpartition(".")
    if leaf == "num_batches_tracked":
        return None
    for pattern, repl in _MODULE_RULES:
        if re.match(pattern, module):
            path = tuple(re.sub(pattern, repl, module).split("/"))
            break
    else:
        return ("params", tuple(key.split(".")))  # reported as unexpected by the caller
    norm = _is_norm(path[-1])
    if norm and leaf == "running_mean":
        return ("batch_stats", (*path, "mean"))
    if norm and leaf == "running_var":
        return ("batch_stats", (*path, "var"))
    if norm and leaf == "weight":
        return ("params", (*path, "scale"))
    if leaf == "weight":
        return ("params", (*path, "kernel"))
    return ("params", (*path, leaf))


def _to_flax_layout(value: np.ndarray, target_ndim: int) -> np.ndarray:
    if value.ndim == 4 and target_ndim == 4:  # conv OIHW -> HWIO
        return value.transpose(2, 3, 1, 0)
    if value.ndim == 4 and target_ndim == 2:  # 1x1 conv used as a Dense layer
        return value[:, :, 0, 0].T
    if value.ndim == 2:  # linear [out, in] -> [in, out]
        return value.T
    return value


def infer_config(state_dict: dict[str, np.ndarray]) -> ml_collections.ConfigDict:
    """The model config implied by the state dict's shapes (official defaults elsewhere).

    Layer kinds and head counts are not visible in the weights: the official pattern (alternating
    self/cross, ending with the epipolar layer) and 8 heads are assumed.
    """
    config = official_model_config()
    try:
        config.initial_dim = int(state_dict["extractor.conv1.weight"].shape[0])
        config.block_dims = tuple(
            int(state_dict[f"extractor.layer{i}.0.conv1.weight"].shape[0]) for i in range(1, 5))
        config.d_model = int(state_dict["transformer.layers.0.q_proj.weight"].shape[0])
        config.regressor_dim = int(
            state_dict["rel_err.process_volume.resblock4.conv1.weight"].shape[0])
    except KeyError as err:
        raise CheckpointError(f"not an FSNet state dict: missing {err.args[0]}") from err
    layer_ids = {int(m.group(1)) for k in state_dict
                 if (m := re.match(r"^transformer\.layers\.(\d+)\.", k))}
    n = max(layer_ids) + 1
    config.layer_names = tuple(("self", "cross")[i % 2] for i in range(n - 1)) + ("cross-epi",)
    validate_model_config(config)
    return config


def state_dict_to_variables(state_dict: dict[str, np.ndarray], expected: Any, source: str = ""
                            ) -> dict[str, Any]:
    """Converts an official state dict to Flax variables shaped like `expected`.

    Args:
      state_dict: name -> array, as `load_torch_state_dict` returns.
      expected: the model's variables or their shapes (`jax.eval_shape` of `init`).
      source: the file name, for error messages.
    Raises:
      CheckpointError listing every missing, unexpected and mis-shaped entry.
    """
    expected_flat = {
        tuple(getattr(p, "key", p) for p in path): leaf
        for path, leaf in jax.tree_util.tree_flatten_with_path(expected)[0]
    }
    out: dict[tuple, np.ndarray] = {}
    unexpected, misshaped, misshaped_targets = [], [], set()
    for key, value in state_dict.items():
        target = torch_key_to_flax(key)
        if target is None:
            continue
        full = (target[0], *target[1])
        if full not in expected_flat:
            unexpected.append(key)
            continue
        want = tuple(expected_flat[full].shape)
        arr = _to_flax_layout(np.asarray(value), len(want))
        if arr.shape != want:
            misshaped.append(f"{key}: checkpoint {tuple(value.shape)}, model expects "
                             f"{want} (Flax layout)")
            misshaped_targets.add(full)
            continue
        out[full] = arr.astype(np.float32)
    missing = ["/".join(k) for k in expected_flat if k not in out and k not in misshaped_targets]
    if missing or unexpected or misshaped:
        parts = []
        if missing:
            parts.append(f"missing ({len(missing)}): " + ", ".join(missing))
        if unexpected:
            parts.append(f"unexpected ({len(unexpected)}): " + ", ".join(unexpected))
        if misshaped:
            parts.append(f"mis-shaped ({len(misshaped)}): " + "; ".join(misshaped))
        raise CheckpointError(f"checkpoint {source} does not match the model config: "
                              + " | ".join(parts))
    tree: dict[str, Any] = {}
    for path, arr in out.items():
        node = tree
        for p in path[:-1]:
            node = node.setdefault(p, {})
        node[path[-1]] = jnp.asarray(arr)
    return tree

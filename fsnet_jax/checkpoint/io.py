"""Loading weights from an official `.pth` or a converted orbax directory; writing the latter.

A converted directory holds `config.json` (the model config) and `variables/` (an orbax
checkpoint of {'params', 'batch_stats'}). It is written under a temporary name and renamed into
place, so an interrupted conversion leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from fsnet_jax.atomic_io import folder_mode
from fsnet_jax.checkpoint.official import infer_config, state_dict_to_variables
from fsnet_jax.checkpoint.torch_pickle import load_torch_state_dict
from fsnet_jax.config import config_from_dict, config_to_dict
from fsnet_jax.errors import CheckpointError
from fsnet_jax.runtime.cpu_memory import run_cpu_computations_inline


def variable_shapes(config: ml_collections.ConfigDict) -> Any:
    """Shapes and dtypes of the model's variables for `config`, without allocating them."""
    from fsnet_jax.models.fsnet import FSNet, Geometry

    model = FSNet.from_config(config)
    s = config.image_size
    img = jnp.zeros((1, s, s, 3))
    geo = Geometry(*(jnp.zeros((1, 2)) for _ in range(4)))
    return jax.eval_shape(lambda: model.init(jax.random.PRNGKey(0), img, img,
                                             jnp.eye(3)[None], geo))


def load_checkpoint(path: str | os.PathLike, config: ml_collections.ConfigDict | None = None
                    ) -> tuple[ml_collections.ConfigDict, dict[str, Any]]:
    """Loads FSNet weights.

    Args:
      path: an official PyTorch `.pth` state dict (read without PyTorch and without executing
        code), or a directory written by `save_checkpoint` / `fsnet-jax convert`.
      config: the model config; by default it is inferred from the `.pth` shapes (official layer
        pattern and 8 heads assumed) or read from the directory's `config.json`.
    Returns:
      (config, variables) with variables {'params': ..., 'batch_stats': ...}.
    Raises:
      CheckpointError: unreadable or unsafe file, or weights that do not match the config (the
        message lists every missing, unexpected and mis-shaped entry).
    """
    # Usually the process's first JAX work: the last chance to choose how JAX runs on the CPU.
    run_cpu_computations_inline()
    path = Path(path)
    if path.is_dir():
        return _load_converted(path, config)
    if not path.exists():
        raise CheckpointError(f"weights {path} do not exist (expected a .pth file or a directory "
                              "written by `fsnet-jax convert`)")
    state_dict = load_torch_state_dict(path)
    if config is None:
        config = infer_config(state_dict)
    variables = state_dict_to_variables(state_dict, variable_shapes(config), str(path))
    return config, variables


def _load_converted(path: Path, config: ml_collections.ConfigDict | None
                    ) -> tuple[ml_collections.ConfigDict, dict[str, Any]]:
    import orbax.checkpoint as ocp

    cfg_file, var_dir = path / "config.json", path / "variables"
    if not cfg_file.is_file() or not var_dir.is_dir():
        raise CheckpointError(f"{path} is not a converted FSNet checkpoint (expected config.json "
                              "and variables/ inside)")
    try:
        saved = config_from_dict(json.loads(cfg_file.read_text()))
    except (ValueError, TypeError) as err:
        raise CheckpointError(f"{cfg_file}: unreadable model config ({err})") from err
    if config is not None and config_to_dict(config) != config_to_dict(saved):
        raise CheckpointError(f"{path}: the given config differs from the checkpoint's config.json")
    config = saved
    expected = variable_shapes(config)
    try:
        restored = ocp.StandardCheckpointer().restore(var_dir.resolve())
    except Exception as err:  # orbax raises many types for corrupt directories
        raise CheckpointError(f"{var_dir}: could not restore orbax checkpoint ({err})") from err
    exp_flat = {jax.tree_util.keystr(p): leaf
                for p, leaf in jax.tree_util.tree_flatten_with_path(expected)[0]}
    got_flat = {jax.tree_util.keystr(p): leaf
                for p, leaf in jax.tree_util.tree_flatten_with_path(restored)[0]}
    missing = sorted(set(exp_flat) - set(got_flat))
    unexpected = sorted(set(got_flat) - set(exp_flat))
    misshaped = [f"{k}: {tuple(got_flat[k].shape)} vs {tuple(exp_flat[k].shape)}"
                 for k in exp_flat if k in got_flat and got_flat[k].shape != exp_flat[k].shape]
    if missing or unexpected or misshaped:
        raise CheckpointError(f"{path}: variables do not match config.json: missing {missing}, "
                              f"unexpected {unexpected}, mis-shaped {misshaped}")
    return config, jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), restored)


def save_checkpoint(out_dir: str | os.PathLike, config: ml_collections.ConfigDict,
                    variables: dict[str, Any], overwrite: bool = False) -> Path:
    """Writes `config.json` + `variables/` (orbax) to `out_dir` atomically.

    Raises:
      CheckpointError: `out_dir` exists and `overwrite` is False.
    """
    import orbax.checkpoint as ocp

    out = Path(out_dir).resolve()
    if out.exists() and not overwrite:
        raise CheckpointError(f"output directory {out} already exists (pass overwrite / --force)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        os.chmod(tmp, folder_mode())  # mkdtemp's 0700 would hide the checkpoint from others
        (tmp / "config.json").write_text(json.dumps(config_to_dict(config), indent=2) + "\n")
        # Host arrays written by this process alone: in a multi-process job only the chief
        # exports, and orbax's default would wait at a barrier for the other processes.
        me = jax.process_index()
        ckptr = ocp.StandardCheckpointer(multiprocessing_options=ocp.options.MultiprocessingOptions(
            primary_host=me, active_processes={me}))
        ckptr.save(tmp / "variables", jax.tree.map(np.asarray, variables))
        ckptr.wait_until_finished()
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out

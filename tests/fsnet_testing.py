"""Shared helpers for the model tests: the official fixture, tiny configs, random weights."""

from __future__ import annotations

import importlib.util
import os
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fsnet_jax.checkpoint.io import variable_shapes
from fsnet_jax.config import small_model_config

# The fixture is read in place from the shared folder beside the checkout, never copied.
FIXTURE_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "official_fsnet"


def load_benchmark(name: str) -> types.ModuleType:
    """The script `benchmarks/<name>.py` as a module (the scripts are not a package)."""
    spec = importlib.util.spec_from_file_location(
        name, Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def official_fixture() -> Path:
    """The official-code fixture folder; skips (fails under CI=true) when it is absent."""
    if not (FIXTURE_DIR / "fsnet_reference_io.npz").is_file():
        msg = (f"official FSNet fixture not found at {FIXTURE_DIR} (expected ../shared/fixtures/"
               "official_fsnet beside the checkout)")
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg + "; under CI=true its absence is a failure")
        pytest.skip(msg)
    return FIXTURE_DIR


def tiny_config(**overrides):
    """A small FSNet (64x64 input, 16x16 maps, 8x8 queries, D = 9) for fast tests."""
    return small_model_config(**{"num_samples": 9, **overrides})


def random_variables(config, seed: int = 0, output_scale: float = 50.0) -> dict:
    """Random weights with non-trivial BatchNorm/LayerNorm statistics (so every norm matters)."""
    shapes = variable_shapes(config)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(shapes)
    rng = np.random.default_rng(seed)
    out = []
    for path, leaf in leaves:
        name = jax.tree_util.keystr(path)
        shape = leaf.shape
        if name.endswith("['var']"):
            arr = rng.uniform(0.5, 1.5, shape)
        elif name.endswith("['mean']") or name.endswith("['bias']"):
            arr = rng.normal(0, 0.1, shape)
        elif name.endswith("['scale']"):
            arr = rng.uniform(0.5, 1.5, shape)
        else:  # kernels: fan-in scaled
            fan_in = int(np.prod(shape[:-1]))
            arr = rng.normal(0, 1.0 / np.sqrt(fan_in), shape)
            if "flat_conv" in name and "conv3" in name:  # heads' last layer: degree-like outputs
                arr = arr * output_scale
        out.append(jnp.asarray(arr, jnp.float32))
    return jax.tree_util.tree_unflatten(treedef, out)


def random_images(size: int, seed: int = 0, height: int | None = None) -> tuple:
    """Two smooth random uint8 RGB images (so features vary across the map)."""
    import cv2

    rng = np.random.default_rng(seed)
    h = height or size
    imgs = []
    for _ in range(2):
        small = rng.integers(0, 256, (max(h // 8, 2), max(size // 8, 2), 3)).astype(np.uint8)
        imgs.append(cv2.resize(small, (size, h), interpolation=cv2.INTER_CUBIC))
    return imgs[0], imgs[1]


def random_fundamentals(n: int, seed: int = 0, size: float = 64.0) -> np.ndarray:
    """Rank-2 fundamental matrices of random relative poses for size x size images."""
    rng = np.random.default_rng(seed)
    f = size
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    out = []
    for _ in range(n):
        w = rng.normal(0, 0.2, 3)
        th = np.linalg.norm(w)
        k = w / th
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx
        t = rng.normal(0, 1, 3)
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = np.linalg.inv(K).T @ tx @ R @ np.linalg.inv(K)
        out.append(F / np.linalg.norm(F))
    return np.stack(out).astype(np.float32)


def special_fundamentals(width: float, height: float) -> np.ndarray:
    """Horizontal lines, vertical lines, lines that miss image B, and a NaN hypothesis."""
    horizontal = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0.0]])  # pure x translation
    vertical = np.array([[0, 0, 1], [0, 0, 0], [-1, 0, 0.0]])  # pure y translation
    miss = np.zeros((3, 3))
    miss[1, 2], miss[2, 2] = 1.0, 10 * height  # y = -10 H for every point: off image B
    nan = np.full((3, 3), np.nan)
    return np.stack([horizontal, vertical, miss, nan])


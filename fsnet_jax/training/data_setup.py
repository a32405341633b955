"""The data a training run reads: synthetic scenes and pools generated on first use, and the
lists of training and validation pairs (`setup_data`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import ml_collections

from fsnet_jax.atomic_io import write_json
from fsnet_jax.data.build_pools import BuildConfig, build_pools
from fsnet_jax.data.layouts import write_synthetic
from fsnet_jax.data.readers import read_pairs_file
from fsnet_jax.data.synthetic import SynthConfig
from fsnet_jax.errors import InputError
from fsnet_jax.training.distributed import wait_for_every_process
from fsnet_jax.training.input_pipeline import list_pools


def ensure_synthetic_data(config: ml_collections.ConfigDict, workdir: Path) -> None:
    """Generates synthetic scenes and their pools under `workdir/data` unless already complete.

    Fills `config.data.train_pools` / `val_pools` with the generated folders. Train and val
    scenes come from different seeds, so no scene is in both. Interrupted generation resumes
    (pool building skips finished pairs; scene rendering is redone).
    """

    s = config.data.synthetic
    root = workdir / "data"
    ready = root / "READY.json"
    kinds = tuple(s.kinds)
    splits = {"train": (s.train_scenes, s.seed, True), "val": (s.val_scenes, s.seed + 10_000,
                                                                False)}
    if not ready.is_file() and jax.process_index() == 0:
        defaults = SynthConfig()
        synth = SynthConfig(image_size=tuple(s.image_size), overlap_range=tuple(s.overlap_range),
                            rotation_range=tuple(s.rotation_range),
                            baseline_range=tuple(s.get("baseline_range",
                                                       defaults.baseline_range)),
                            untextured_prob=float(s.untextured_prob), noise=float(s.noise))
        summaries = {}
        for split, (scenes, seed, add_gt) in splits.items():
            raw = (root / f"{split}_raw").absolute()
            if not (raw / "synth_config.json").is_file():
                write_synthetic(raw, "pairs", int(scenes), int(s.pairs_per_scene), synth,
                                seed=int(seed), workers=int(s.workers), overwrite=True,
                                progress=bool(config.progress))
            records = read_pairs_file(raw / "pairs_with_gt.txt", raw / "images", raw / "depth")
            build = BuildConfig(kinds=kinds, num=int(s.num_hypotheses), seed=int(seed),
                                add_ground_truth=add_gt)
            summaries[split] = build_pools(records, root / f"{split}_pools", build,
                                           workers=int(s.workers),
                                           progress=bool(config.progress))
        write_json(ready, summaries)
    wait_for_every_process("synthetic data ready")
    config.data.train_pools = tuple(str(root / "train_pools" / k) for k in kinds)
    config.data.val_pools = tuple(str(root / "val_pools" / k) for k in kinds)


def _pool_folders(value: Any, name: str) -> list[str]:
    folders = [value] if isinstance(value, str) else list(value)
    for f in folders:
        if not (Path(f) / "pools.json").is_file():
            raise InputError(f"{name}: {f} has no pools.json (build pools with `fsnet-jax "
                             f"build-pools`, then point {name} at OUT/<kind>)")
    return folders



@dataclasses.dataclass
class DataSetup:
    """The pairs a run trains and validates on."""

    train_entries: list  # [PoolEntry] training pairs
    val_entries: list  # [PoolEntry] validation pairs (at most config.data.max_val_pairs)
    left_out: int  # training pairs left out for too few hypotheses


def setup_data(config: ml_collections.ConfigDict, workdir: Path) -> DataSetup:
    """Generates synthetic data if the config asks for it, then lists the pool folders."""

    if config.data.synthetic.get("enabled", False):
        ensure_synthetic_data(config, workdir)
    image_root = config.data.image_root or None
    train_entries, left_out = list_pools(_pool_folders(config.data.train_pools,
                                                       "config.data.train_pools"),
                                         int(config.data.min_hypotheses), image_root)
    val_entries: list = []
    if config.data.val_pools:
        val_entries, _ = list_pools(_pool_folders(config.data.val_pools, "config.data.val_pools"),
                                    1, image_root)
        val_entries = val_entries[: int(config.data.max_val_pairs)]
    return DataSetup(train_entries, val_entries, left_out)


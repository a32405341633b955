"""The data a training run reads: synthetic scenes and pools generated on first use, and the
lists of training and validation pairs (`setup_data`)."""

from __future__ import annotations

import dataclasses
import json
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

# Split -> (seed offset, training pools?): the scenes of each split come from their own seeds.
SYNTHETIC_SPLITS = {"train": (0, True), "val": (10_000, False), "test": (20_000, False)}


def synthetic_data_root(config: ml_collections.ConfigDict, workdir: Path) -> Path:
    """Where a run's synthetic data lives: `config.data.synthetic.data_dir`, or WORKDIR/data.
    Runs that share a data_dir (two seeds of one recipe) generate it once."""
    data_dir = config.data.synthetic.get("data_dir", "")
    return Path(data_dir) if data_dir else workdir / "data"


def ensure_synthetic_data(config: ml_collections.ConfigDict, workdir: Path) -> None:
    """Generates synthetic scenes and their pools unless already complete.

    Splits (`SYNTHETIC_SPLITS`): train (pools with the ground truth and, with
    `synthetic.inlier_fraction`, inlier-sampled hypotheses), val (choosing checkpoints and
    thresholds) and, with `synthetic.test_scenes` > 0, test (reporting). Fills
    `config.data.train_pools` / `val_pools` / `test_pools` with the generated folders. Each
    split's scenes come from their own seeds, so no scene is in two splits. Interrupted
    generation resumes (pool building skips finished pairs; scene rendering is redone); a split
    added to a finished folder is generated on its own.
    """

    s = config.data.synthetic
    root = synthetic_data_root(config, workdir)
    ready = root / "READY.json"
    kinds = tuple(s.kinds)
    counts = {"train": int(s.train_scenes), "val": int(s.val_scenes),
              "test": int(s.get("test_scenes", 0))}
    wanted = [split for split, n in counts.items() if n > 0]
    done = json.loads(ready.read_text()) if ready.is_file() else {}
    missing = [split for split in wanted if split not in done]
    if missing and jax.process_index() == 0:
        defaults = SynthConfig()
        synth = SynthConfig(image_size=tuple(s.image_size), overlap_range=tuple(s.overlap_range),
                            rotation_range=tuple(s.rotation_range),
                            baseline_range=tuple(s.get("baseline_range",
                                                       defaults.baseline_range)),
                            untextured_prob=float(s.untextured_prob), noise=float(s.noise))
        for split in missing:
            offset, training = SYNTHETIC_SPLITS[split]
            seed = int(s.seed) + offset
            raw = (root / f"{split}_raw").absolute()
            if not (raw / "synth_config.json").is_file():
                write_synthetic(raw, "pairs", counts[split], int(s.pairs_per_scene), synth,
                                seed=seed, workers=int(s.workers), overwrite=True,
                                progress=bool(config.progress))
            records = read_pairs_file(raw / "pairs_with_gt.txt", raw / "images", raw / "depth")
            build = BuildConfig(kinds=kinds, num=int(s.num_hypotheses), seed=seed,
                                add_ground_truth=training,
                                inlier_fraction=float(s.get("inlier_fraction", 0.0))
                                if training else 0.0)
            done[split] = build_pools(records, root / f"{split}_pools", build,
                                      workers=int(s.workers), progress=bool(config.progress))
            write_json(ready, done)
    wait_for_every_process("synthetic data ready")
    for split in ("train", "val", "test"):
        folders = tuple(str(root / f"{split}_pools" / k) for k in kinds) if counts[split] else ()
        config.data[f"{split}_pools"] = folders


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
    test_entries: list = dataclasses.field(default_factory=list)  # [PoolEntry] test pairs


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
    test_entries: list = []
    if config.data.get("test_pools"):
        test_entries, _ = list_pools(_pool_folders(config.data.test_pools,
                                                   "config.data.test_pools"), 1, image_root)
    return DataSetup(train_entries, val_entries, left_out, test_entries)


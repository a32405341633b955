"""The data a training run reads: synthetic scenes and pools generated on first use, and the
lists of training and validation pairs (`setup_data`)."""

from __future__ import annotations

import dataclasses
import json
import logging
import shlex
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

log = logging.getLogger(__name__)

# Split -> (seed offset, training pools?): the scenes of each split come from their own seeds.
SYNTHETIC_SPLITS = {"train": (0, True), "val": (10_000, False), "test": (20_000, False)}


def synthetic_data_root(config: ml_collections.ConfigDict, workdir: Path) -> Path:
    """Where a run's synthetic data lives: `config.data.synthetic.data_dir`, or WORKDIR/data.
    Runs that share a data_dir (two seeds of one recipe) generate it once; they must ask for the
    same data (`check_reused_settings`)."""
    data_dir = config.data.synthetic.get("data_dir", "")
    return Path(data_dir) if data_dir else workdir / "data"


# The depth-derived matches of training pools (`BuildConfig` fields, the same names in
# `config.data.synthetic`) and the values BuildConfig gives them.
_DEPTH_MATCHES_DEFAULTS = {key: getattr(BuildConfig(), key) for key in (
    "depth_matches_num", "depth_matches_noise_px", "depth_matches_outlier_share")}


def synthetic_split_settings(config: ml_collections.ConfigDict, split: str) -> dict[str, Any]:
    """The settings that determine one split's synthetic data, JSON-ready, keyed by their names
    in `config.data.synthetic` (`add_ground_truth` follows from the split).

    READY.json records them per split; generation reads them back (scenes and pairs per scene for
    `write_synthetic`, the `SynthConfig` fields, the pools' `BuildConfig` fields), so what is
    recorded is what was generated.
    """
    s = config.data.synthetic
    training = SYNTHETIC_SPLITS[split][1]
    return {
        f"{split}_scenes": int(s.get(f"{split}_scenes", 0)),
        "pairs_per_scene": int(s.pairs_per_scene),
        "seed": int(s.seed),
        "image_size": [int(v) for v in s.image_size],
        "overlap_range": [float(v) for v in s.overlap_range],
        "rotation_range": [float(v) for v in s.rotation_range],
        "baseline_range": [float(v) for v in s.get("baseline_range",
                                                   SynthConfig().baseline_range)],
        "untextured_prob": float(s.untextured_prob),
        "noise": float(s.noise),
        "kinds": [str(k) for k in s.kinds],
        "num_hypotheses": int(s.num_hypotheses),
        "add_ground_truth": training,
        # Only training pools draw from ground-truth inliers or fall back to depth matches.
        "inlier_fraction": float(s.get("inlier_fraction", 0.0)) if training else 0.0,
        "depth_matches_below": int(s.get("depth_matches_below", 0)) if training else 0,
        **{key: (type(default)(s.get(key, default)) if training else default)
           for key, default in _DEPTH_MATCHES_DEFAULTS.items()},
    }


# Settings recorded since a later version, with the value that a folder recorded without them
# was generated with: such a folder is reused for that value and refused for another.
_LATER_SETTINGS = {"depth_matches_below": 0, **_DEPTH_MATCHES_DEFAULTS}


def _config_text(value: Any) -> str:
    """A recorded setting as written in a config override: lists as tuples, strings quoted."""
    if isinstance(value, list):
        items = [_config_text(v) for v in value]
        return f"({', '.join(items)}{',' if len(items) == 1 else ''})"
    return json.dumps(value) if isinstance(value, str) else str(value)


def _flag(key: str, value: Any) -> str:
    """The command-line override that sets `config.data.synthetic.<key>` to `value`."""
    return f"--config.data.synthetic.{key}={shlex.quote(_config_text(value))}"


def check_reused_settings(root: Path, done: dict[str, Any], wanted: dict[str, dict[str, Any]],
                          ) -> None:
    """Raises InputError when a finished split in `root` (READY.json's `done`) was generated with
    settings other than `wanted` (split -> `synthetic_split_settings`), naming each differing
    key with the folder's value and the config's. Splits recorded before settings were (no
    `settings`) are reused with one logged warning."""
    differences: dict[str, tuple[Any, Any]] = {}
    unchecked = []
    for split, want in wanted.items():
        if split not in done:
            continue
        recorded = done[split].get("settings")
        if recorded is None:
            unchecked.append(split)
            continue
        recorded = {**_LATER_SETTINGS, **recorded}
        for key in dict.fromkeys([*recorded, *want]):
            if recorded.get(key) != want.get(key):
                differences.setdefault(key, (recorded.get(key), want.get(key)))
    if unchecked:
        log.warning("%s: READY.json records no generation settings for %s (written by an "
                    "earlier version): reused as it is, its settings cannot be checked against "
                    "the config", root, ", ".join(unchecked))
    if differences:
        # add_ground_truth follows from the split: not a config key.
        listed = "; ".join(f"{key if key == 'add_ground_truth' else 'config.data.synthetic.' + key}"
                           f": folder {_config_text(folder)}, config {_config_text(ours)}"
                           for key, (folder, ours) in differences.items())
        flags = " ".join(_flag(key, folder) for key, (folder, _) in differences.items()
                         if folder is not None and key != "add_ground_truth")
        ways = "choose a new data_dir (--config.data.synthetic.data_dir=NEW)"
        if flags:
            ways += f" or pass the folder's settings: {flags}"
        raise InputError(f"config.data.synthetic.data_dir: {root} holds synthetic data generated "
                         f"with other settings ({listed}); {ways}")


def _check_interrupted_scenes(raw: Path, pools: Path, num_scenes: int, pairs_per_scene: int,
                              synth: SynthConfig, seed: int) -> None:
    """Raises InputError when the scenes of an interrupted generation in `raw` (its
    synth_config.json) were rendered with other settings than the ones wanted: resuming would
    build pools on them."""
    recorded = json.loads((raw / "synth_config.json").read_text())
    wanted = json.loads(json.dumps({"seed": seed, "num_scenes": num_scenes,
                                    "pairs_per_scene": pairs_per_scene,
                                    "config": dataclasses.asdict(synth)}))
    differing = [key for key in ("seed", "num_scenes", "pairs_per_scene")
                 if recorded.get(key) != wanted[key]]
    differing += [key for key, value in wanted["config"].items()
                  if recorded.get("config", {}).get(key) != value]
    if differing:
        raise InputError(f"{raw}: scenes of an interrupted generation with other settings "
                         f"({', '.join(differing)} differ from the config's); delete {raw} and "
                         f"{pools}, or choose a new config.data.synthetic.data_dir")


def ensure_synthetic_data(config: ml_collections.ConfigDict, workdir: Path) -> None:
    """Generates synthetic scenes and their pools unless already complete.

    Splits (`SYNTHETIC_SPLITS`): train (pools with the ground truth and, with
    `synthetic.inlier_fraction`, inlier-sampled hypotheses; with
    `synthetic.depth_matches_below`, pairs with fewer SIFT matches get pools from depth-derived
    matches, `build_pools.depth_matches`), val (choosing checkpoints and
    thresholds) and, with `synthetic.test_scenes` > 0, test (reporting). Fills
    `config.data.train_pools` / `val_pools` / `test_pools` with the generated folders. Each
    split's scenes come from their own seeds, so no scene is in two splits. Interrupted
    generation resumes (pool building skips finished pairs; scene rendering is redone); a split
    added to a finished folder is generated on its own. READY.json records each finished split's
    statistics and its settings (`synthetic_split_settings`); a finished split is reused only
    with the config's settings (`check_reused_settings`).
    """

    s = config.data.synthetic
    root = synthetic_data_root(config, workdir)
    ready = root / "READY.json"
    kinds = tuple(s.kinds)
    counts = {"train": int(s.train_scenes), "val": int(s.val_scenes),
              "test": int(s.get("test_scenes", 0))}
    wanted = {split: synthetic_split_settings(config, split)
              for split, n in counts.items() if n > 0}
    done = json.loads(ready.read_text()) if ready.is_file() else {}
    check_reused_settings(root, done, wanted)
    missing = [split for split in wanted if split not in done]
    if missing and jax.process_index() == 0:
        for split in missing:
            settings = wanted[split]
            synth = SynthConfig(image_size=tuple(settings["image_size"]),
                                overlap_range=tuple(settings["overlap_range"]),
                                rotation_range=tuple(settings["rotation_range"]),
                                baseline_range=tuple(settings["baseline_range"]),
                                untextured_prob=settings["untextured_prob"],
                                noise=settings["noise"])
            seed = settings["seed"] + SYNTHETIC_SPLITS[split][0]
            # Built (and so checked) before the scenes are rendered: a bad pool setting fails
            # at once, not after the rendering.
            build = BuildConfig(kinds=tuple(settings["kinds"]), num=settings["num_hypotheses"],
                                seed=seed, add_ground_truth=settings["add_ground_truth"],
                                inlier_fraction=settings["inlier_fraction"],
                                depth_matches_below=settings["depth_matches_below"],
                                **{key: settings[key] for key in _DEPTH_MATCHES_DEFAULTS})
            raw, pools = (root / f"{split}_raw").absolute(), root / f"{split}_pools"
            if (raw / "synth_config.json").is_file():
                _check_interrupted_scenes(raw, pools, settings[f"{split}_scenes"],
                                          settings["pairs_per_scene"], synth, seed)
            else:
                write_synthetic(raw, "pairs", settings[f"{split}_scenes"],
                                settings["pairs_per_scene"], synth, seed=seed,
                                workers=int(s.workers), overwrite=True,
                                progress=bool(config.progress))
            records = read_pairs_file(raw / "pairs_with_gt.txt", raw / "images", raw / "depth")
            summary = build_pools(records, pools, build,
                                  workers=int(s.workers), progress=bool(config.progress))
            done[split] = {**summary, "settings": settings}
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


"""Where an evaluation's pools come from, and the list of pairs it walks.

- The embedded default: a small synthetic benchmark of low-overlap indoor pairs
  (`fsnet_jax.data.layouts.write_synthetic`, pairs layout, with depth), generated once under the
  cache folder together with its pools.
- A pairs-with-ground-truth file and its image folder, ScanNet or MegaDepth in the LoFTR layouts:
  pools are built (resumably, `fsnet_jax.data.build_pools`) under the cache folder, in a subfolder
  named after a hash of everything that determines them.
- A folder of pools built earlier (`fsnet-jax build-pools --out DIR`, or one kind's folder with its
  `pools.json`).

Pairs that pool building had to skip (missing image, corrupt matches file, ...) come back in
`Source.skipped` with their reason, so the report can list them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

from fsnet_jax.data import readers
from fsnet_jax.data.build_pools import SKIPPED_NAME, BuildConfig, build_pools, pool_path
from fsnet_jax.data.layouts import write_synthetic
from fsnet_jax.data.synthetic import SynthConfig
from fsnet_jax.errors import InputError
from fsnet_jax.hypotheses import POOL_INDEX_NAME, read_pool_index

# Bump when the embedded benchmark's settings change, so an old cache is not reused.
BENCHMARK_VERSION = 1
BENCHMARK_SCENES = 8
BENCHMARK_PAIRS_PER_SCENE = 3
# The embedded benchmark's pool size: smaller than the paper's 500 so that FSNet rows finish in a
# few minutes on 2 CPU cores.
BENCHMARK_NUM_HYPOTHESES = 128


@dataclasses.dataclass
class PoolRef:
    """One pair to evaluate: its name, pool file, (when known) its `PairRecord`, and (when they
    differ from the pool's own, e.g. resolved against an image root) its image paths."""

    name: str
    path: Path
    record: Any = None
    images: tuple[str, str] | None = None


@dataclasses.dataclass
class Source:
    """The pairs of an evaluation.

    Attributes:
      pairs: pools to evaluate, in order.
      skipped: {pair name: {'reason', 'detail'}} of pairs that never got a pool.
      description: JSON-ready record of where the pools came from (for the run metadata).
    """

    pairs: list[PoolRef]
    skipped: dict[str, dict[str, str]]
    description: dict[str, Any]


def default_cache_dir() -> Path:
    """`$FSNET_JAX_CACHE`, else `~/.cache/fsnet_jax`."""
    env = os.environ.get("FSNET_JAX_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "fsnet_jax"


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _read_skipped(folder: Path) -> dict[str, dict[str, str]]:
    path = folder / SKIPPED_NAME
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def from_records(records: list, out: str | os.PathLike, kind: str, num: int, seed: int,
                 matches_dir: str | None = None, workers: int = 1, progress: bool = True,
                 description: dict[str, Any] | None = None) -> Source:
    """Builds (or resumes) the `kind` pools of `records` under `out` and lists them.

    Args:
      records: `PairRecord`s from any reader.
      out: pool folder (`out/<kind>/<pair name>.npz`).
      kind: 'fundamental' or 'essential'; num: hypotheses per pool; seed: sampling seed.
      matches_dir: external matches `<pair name>.npz` (None = SIFT).
      workers: pool-building processes.
      description: extra metadata for the run record.
    """
    if not records:
        raise InputError("no pairs to evaluate: the dataset (after --limit) is empty")
    config = BuildConfig(kinds=(kind,), num=num, seed=seed, matches_dir=matches_dir)
    summary = build_pools(records, out, config, workers=workers, progress=progress)
    skipped = _read_skipped(Path(out))
    pairs = [PoolRef(r.name, pool_path(out, kind, r.name), r) for r in records
             if r.name not in skipped and pool_path(out, kind, r.name).is_file()]
    info = dict(description or {})
    info.update({"pools": str(out), "kind": kind, "num_hypotheses": num, "seed": seed,
                 "matches": matches_dir, "build_summary": summary})
    return Source(pairs, skipped, info)


def synthetic_benchmark(cache: str | os.PathLike, kind: str = "fundamental",
                        num: int = BENCHMARK_NUM_HYPOTHESES, seed: int = 0,
                        scenes: int = BENCHMARK_SCENES,
                        pairs_per_scene: int = BENCHMARK_PAIRS_PER_SCENE, workers: int = 2,
                        progress: bool = True) -> Source:
    """The embedded default: synthetic low-overlap pairs (generated once) and their pools.

    The images, depth and `pairs_with_gt.txt` live in
    `cache/synthetic_benchmark/v<version>_s<seed>_<scenes>x<pairs>/`; `synth_config.json`, which
    `write_synthetic` writes last, marks a complete generation.
    """
    root = (Path(cache) / "synthetic_benchmark"
            / f"v{BENCHMARK_VERSION}_s{seed}_{scenes}x{pairs_per_scene}")
    data = root / "data"
    if not (data / "synth_config.json").is_file():
        # An interrupted generation is redone in place; every file it writes is atomic.
        write_synthetic(data, "pairs", scenes, pairs_per_scene, SynthConfig(), seed=seed,
                        workers=workers, progress=progress, overwrite=True)
    records = readers.read_pairs_file(data / "pairs_with_gt.txt", data / "images", data / "depth")
    return from_records(
        records, root / f"pools_n{num}", kind, num, seed, workers=workers, progress=progress,
        description={"source": "synthetic_benchmark", "data": str(data), "scenes": scenes,
                     "pairs_per_scene": pairs_per_scene},
    )


def build_dir(cache: str | os.PathLike, key: dict[str, Any]) -> Path:
    """The pool folder for an external dataset: `cache/eval_pools/<hash of key>`."""
    return Path(cache) / "eval_pools" / _digest(key)


def from_pools_dir(folder: str | os.PathLike, kind: str | None) -> Source:
    """Pools built earlier: `folder/<kind>/pools.json` (a build-pools output) or
    `folder/pools.json` (one kind's folder).

    Args:
      kind: 'fundamental' | 'essential', or None for the kind the folder holds (fundamental
        when a build-pools output holds both).

    Raises:
      InputError naming the folder when neither index exists, or when a one-kind folder holds
      another kind than `kind`.
    """
    folder = Path(folder)
    if kind is None:
        present = [k for k in ("fundamental", "essential")
                   if (folder / k / POOL_INDEX_NAME).is_file()]
        kind = present[0] if present else None
    if kind is not None and (folder / kind / POOL_INDEX_NAME).is_file():
        index_dir, top = folder / kind, folder
    elif (folder / POOL_INDEX_NAME).is_file():
        index_dir, top = folder, folder.parent
    else:
        want = folder / (kind or "<kind>") / POOL_INDEX_NAME
        raise InputError(f"--pools {folder}: expected {want} or "
                         f"{folder / POOL_INDEX_NAME} (a build-pools output folder)")
    entries = read_pool_index(index_dir)
    held = {str(e.get("kind", "")) for e in entries} - {""}
    if len(held) == 1:
        (held_kind,) = held
        if kind is not None and kind != held_kind:
            raise InputError(f"--pools {folder}: the pools hold {held_kind} hypotheses, not "
                             f"--kind {kind}")
        kind = held_kind
    kind = kind or "fundamental"
    pairs = []
    for entry in entries:
        file = str(entry["file"])
        pairs.append(PoolRef(file[:-4] if file.endswith(".npz") else file, index_dir / file))
    skipped = _read_skipped(top)
    return Source(pairs, skipped, {"source": "pools", "pools": str(index_dir), "kind": kind})

"""Training batches from hypothesis pools on grain: deterministic, sharded per process, parallel,
checkpointable.

A training example is one (pair, hypothesis): the pair's two images (decoded, centre-cropped,
resized and ImageNet-normalised by `fsnet_jax.preprocessing.preprocess`), one fundamental matrix
drawn by `bin_sampler` and its ground truth. The pipeline is a `grain.MapDataset`, so every batch
is a pure function of (data seed, batch index):
- example k of the run is slot k % B of global batch k // B; it reads pair `order[k]`, where
  `order = MapDataset.range(N).shuffle(seed).repeat()` (a fresh permutation each epoch), and draws
  its hypotheses with `bin_sampler.example_rng(seed, k)`;
- each process reads only its shard: with `grain.sharding.ShardOptions(i, n)` (by default
  `ShardByJaxProcess`) it builds slots [i B/n, (i+1) B/n) of every global batch, so the global
  batch does not depend on the number of processes;
- worker processes (`grain`'s `mp_prefetch`, spawned) build whole local batches, each worker every
  W-th one; grain interleaves them back in order, so the output does not depend on W;
- the iterator state is the index of the next batch in that dataset (`state()` / `restore()`, the
  `next_index` of grain's own MapDataset iterators), saved with every checkpoint: a resumed run
  sees exactly the batches an uninterrupted one would, with any number of workers. (grain's
  `mp_prefetch` state records per-worker positions and binds a restore to the same worker count;
  the batch index carries the same information without that constraint.)

A pair that cannot be read (missing image, corrupt pool) is replaced by the next pair in the
epoch's order, deterministically, and counted (`skipped`); it never stops the run.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grain
import numpy as np

from fsnet_jax.errors import InputError
from fsnet_jax.geometry.two_view import essential_from_pose, fundamental_from_essential
from fsnet_jax.hypotheses import read_pool_arrays
from fsnet_jax.runtime.worker_pools import initialize_worker
from fsnet_jax.training import augmentation
from fsnet_jax.training.bin_sampler import draw_hypotheses, example_rng
from fsnet_jax.training.perturbed_hypotheses import POOL_KEYS, replace_with_perturbed

# Fallback pairs tried for an unreadable one before the example is given up (then the batch fails).
_MAX_FALLBACKS = 16
EXAMPLE_KEYS = ("image_a", "image_b", "fundamental", "disp_a", "scale_a", "disp_b", "scale_b",
                "err_t", "err_R", "re1")
# With `matches`, for auxiliary terms (`training.loss_terms`): per feature-map cell, the flat index
# of its depth-derived match in the other map (-1: none) and the match itself (x, y map pixels,
# NaN: none); the ground-truth fundamental matrix (original pixels, x_B^T F x_A = 0).
MATCH_KEYS = ("match_ab", "match_ba", "match_xy_ab", "match_xy_ba", "fundamental_gt")


@dataclass(frozen=True)
class PoolEntry:
    """One training or validation pair: its pool file and image paths (absolute or as given)."""

    pool_file: str
    image0: str
    image1: str
    num_hypotheses: int
    num_correspondences: int
    depth0: str = ""  # depth map paths ('' = none), for line coverage and matching losses
    depth1: str = ""


def _resolve(path: str, folder: Path, image_root: str | None) -> str:
    p = Path(path)
    if p.is_absolute():
        return str(p)
    for base in ([Path(image_root)] if image_root else []) + [Path.cwd(), folder]:
        if (base / p).exists():
            return str(base / p)
    return str(Path(image_root) / p) if image_root else str(p)


def list_pools(folders: Sequence[str], min_hypotheses: int = 1,
               image_root: str | None = None) -> tuple[list[PoolEntry], int]:
    """The pairs of one or more pool folders (each with a `pools.json`).

    Args:
      folders: pool folders, e.g. `OUT/fundamental` of `fsnet-jax build-pools`.
      min_hypotheses: pairs whose pool holds fewer hypotheses are left out.
      image_root: folder relative image paths are read from (default: the working directory,
        then the pool folder).

    Returns:
      (entries, number of pairs left out for too few hypotheses). InputError naming the folder
      when a folder has no readable index.
    """
    from fsnet_jax.hypotheses import read_pool_index

    entries, left_out = [], 0
    for folder in folders:
        folder = Path(folder)
        for rec in read_pool_index(folder):
            if int(rec.get("num_hypotheses", 0)) < min_hypotheses:
                left_out += 1
                continue
            if not rec.get("image0") or not rec.get("image1"):
                raise InputError(f"{folder / 'pools.json'}: pair {rec['file']} has no image paths")
            entries.append(PoolEntry(
                pool_file=str(folder / rec["file"]),
                image0=_resolve(rec["image0"], folder, image_root),
                image1=_resolve(rec["image1"], folder, image_root),
                num_hypotheses=int(rec["num_hypotheses"]),
                num_correspondences=int(rec.get("num_correspondences", -1)),
                depth0=_resolve(rec["depth0"], folder, image_root) if rec.get("depth0") else "",
                depth1=_resolve(rec["depth1"], folder, image_root) if rec.get("depth1") else "",
            ))
    return entries, left_out


def training_arrays(path: str, ground_truth: bool = False) -> dict[str, np.ndarray]:
    """The arrays of a pool file that training needs (fundamentals, err_R, err_t, re1; NaN
    labels where the pool has none), plus with `ground_truth` the pose, intrinsics and
    correspondences (None where absent), read through the one lazy pool reader."""
    keys = ("fundamentals", "err_R", "err_t", "re1") + (tuple(POOL_KEYS) if ground_truth else ())
    out = read_pool_arrays(path, keys)
    if out["fundamentals"] is None:
        raise KeyError(f"{path}: no 'fundamentals' array")
    h = out["fundamentals"].shape[0]
    for key in ("err_R", "err_t", "re1"):
        if out[key] is None:
            out[key] = np.full(h, np.nan)
    return out


def usable_errors(pool: dict[str, np.ndarray], loss: str) -> np.ndarray:
    """[H] max(e_R, e_t) in degrees, NaN for hypotheses this loss cannot be supervised on."""
    e = np.maximum(pool["err_R"], pool["err_t"]).astype(np.float64)
    ok = np.isfinite(pool["fundamentals"]).all(axis=(1, 2)) & np.isfinite(e)
    if loss == "re1":
        ok &= np.isfinite(pool["re1"])
    return np.where(ok, e, np.nan)


def example_matches(entry: PoolEntry, pool: dict[str, Any], shape_a: tuple[int, int],
                    shape_b: tuple[int, int], geometry: Sequence[np.ndarray],
                    image_size: int, flip: bool = False) -> dict[str, np.ndarray]:
    """`match_ab`, `match_ba` ([h * w] int32 each, -1 = none) of a pair: every feature-map cell's
    depth-derived match in the other map (`line_coverage.feature_map_matches`);
    `match_xy_ab`, `match_xy_ba` ([h * w, 2] float32 (x, y) map pixels, NaN = none): the matches
    themselves; `fundamental_gt` ([3, 3] float32, original pixels): the pair's ground truth.
    With `flip`, of the pair with both images mirrored (`augmentation`; `geometry` is then the
    mirrored images' crop geometry).

    Raises:
      InputError naming the pool when it has no depth paths or ground-truth pose.
    """
    from fsnet_jax.data.pair import load_depth
    from fsnet_jax.training.line_coverage import feature_map_matches, flat_match_indices

    if not entry.depth0 or not entry.depth1:
        raise InputError(f"{entry.pool_file}: no depth paths, which the matching loss terms "
                         "need (pools built from pairs with depth record them)")
    if any(pool.get(k) is None for k in ("K0", "K1", "T_0to1")):
        raise InputError(f"{entry.pool_file}: the matching loss terms need K0, K1 and T_0to1")
    depth_a, depth_b = load_depth(entry.depth0), load_depth(entry.depth1)
    T = np.asarray(pool["T_0to1"], np.float64)
    T = np.vstack([T[:3], [0.0, 0.0, 0.0, 1.0]])
    K0, K1 = np.asarray(pool["K0"], np.float64), np.asarray(pool["K1"], np.float64)
    if flip:
        depth_a, depth_b = augmentation.flip_image(depth_a), augmentation.flip_image(depth_b)
        K0, K1 = (augmentation.flip_intrinsics(K0, shape_a[1]),
                  augmentation.flip_intrinsics(K1, shape_b[1]))
        T = augmentation.flip_relative_pose(T)
    T_inv = np.linalg.inv(T)
    side = image_size // 4
    ys, xs = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    cells = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    da, sa, db, sb = geometry
    ab = feature_map_matches(cells, depth_a, K0, K1, T, da, sa, db, sb, side, depth_b, shape_b)
    ba = feature_map_matches(cells, depth_b, K1, K0, T_inv, db, sb, da, sa, side, depth_a,
                             shape_a)
    F_gt = fundamental_from_essential(essential_from_pose(T[:3, :3], T[:3, 3]), K0, K1)
    return {"match_ab": flat_match_indices(ab, side), "match_ba": flat_match_indices(ba, side),
            "match_xy_ab": ab.astype(np.float32), "match_xy_ba": ba.astype(np.float32),
            "fundamental_gt": (F_gt / np.linalg.norm(F_gt)).astype(np.float32)}


def load_example(entry: PoolEntry, example: int, seed: int, image_size: int, loss: str,
                 bin_edges: Sequence[float], hypotheses_per_pair: int = 1,
                 perturbation: Sequence[float] = (0.0, 0.0, 0.0), resize: str = "bilinear",
                 matches: bool = False, flip_prob: float = 0.0) -> dict[str, np.ndarray]:
    """Builds global example `example` from pair `entry` (see the module docstring).

    Returns:
      {image_a, image_b: [S, S, 3] float32; fundamental: [3, 3] float32 (original pixels);
      disp_*, scale_*: [2] float32; err_t, err_R (degrees), re1 (pixels): float32 scalars};
      with `hypotheses_per_pair` k > 1, fundamental is [k, 3, 3] and err_t / err_R / re1 [k].
      `perturbation` (fraction, max rotation, max translation angle, degrees): each drawn
      hypothesis is replaced with that probability by a perturbed ground truth
      (`perturbed_hypotheses`; re1 0 for those). `resize`: the model's input resampling
      (`preprocessing.RESIZE_MODES`). With `matches`, also `match_ab`, `match_ba`
      (`example_matches`). `flip_prob`: probability that both images are mirrored left to
      right, the fundamental matrices and matches with them, the labels kept (`augmentation`;
      drawn after the hypotheses, so 0 leaves every example as it was).
      Raises on unreadable inputs (the caller falls back to another pair).
    """
    from fsnet_jax.preprocessing import preprocess, read_image

    fraction, max_rot, max_trans = (float(x) for x in perturbation)
    pool = training_arrays(entry.pool_file, ground_truth=fraction > 0 or matches)
    k = int(hypotheses_per_pair)
    rng = example_rng(seed, example)
    h = draw_hypotheses(usable_errors(pool, loss), rng, k, bin_edges)
    fundamentals = np.asarray(pool["fundamentals"][h], np.float64)
    err_t, err_R = pool["err_t"][h].astype(np.float64), pool["err_R"][h].astype(np.float64)
    re1 = np.where(np.isfinite(pool["re1"][h]), pool["re1"][h], 0.0)
    swap = replace_with_perturbed(pool, rng, k, fraction, max_rot, max_trans)
    if swap is not None:
        m = swap["mask"]
        fundamentals[m], err_R[m], err_t[m], re1[m] = (swap["fundamentals"], swap["err_R"],
                                                       swap["err_t"], 0.0)
    image_a, image_b = read_image(entry.image0), read_image(entry.image1)
    flip = float(flip_prob) > 0 and rng.random() < float(flip_prob)
    if flip:
        fundamentals = augmentation.flip_fundamentals(fundamentals, image_a.shape[1],
                                                      image_b.shape[1])
        image_a, image_b = augmentation.flip_image(image_a), augmentation.flip_image(image_b)
    pa = preprocess(image_a, image_size, entry.image0, resize)
    pb = preprocess(image_b, image_size, entry.image1, resize)
    f32 = np.float32
    out = {
        "image_a": pa.image[0].astype(f32), "image_b": pb.image[0].astype(f32),
        "fundamental": fundamentals.astype(f32),
        "disp_a": np.asarray(pa.disp, f32), "scale_a": np.asarray(pa.scale, f32),
        "disp_b": np.asarray(pb.disp, f32), "scale_b": np.asarray(pb.scale, f32),
        "err_t": err_t.astype(f32), "err_R": err_R.astype(f32), "re1": re1.astype(f32),
    }
    if matches:
        out.update(example_matches(entry, pool, image_a.shape[:2], image_b.shape[:2],
                                   (pa.disp, pa.scale, pb.disp, pb.scale), image_size, flip))
    if k == 1:  # the paper's layout: one hypothesis per example, no hypothesis axis
        for key in ("fundamental", "err_t", "err_R", "re1"):
            out[key] = out[key][0]
    return out


# ----------------------------------------------------------------------------------------------
# The grain pipeline.


def _unlinked(array: Any) -> np.ndarray:
    """`array` as a plain ndarray; if it came from a worker in shared memory, its name unlinked
    now. grain leaves the unlinking to the array's `__del__`, run later on a thread pool: arrays
    still alive at exit (a batch held by the trainer, buffers dropped by `close`) were never
    unlinked, and the resource tracker warned of them after every run ("10 leaked shared_memory
    objects"). Unlinked at once, the mapping stays valid until the array is freed and nothing is
    left for the tracker (grain 0.2.19: `ipc.shared_memory_array.SharedMemoryArray`)."""
    if getattr(array, "_unlink_on_del", False) and hasattr(array, "shm"):
        array._unlink_on_del = False  # __del__ then only closes the mapping
        array.shm.unlink()
    return np.asarray(array)


def pair_order(num_pairs: int, seed: int) -> grain.MapDataset:
    """Global example index -> pair index: a seeded permutation per epoch (`[k]` is lazy)."""
    if num_pairs < 1:
        raise ValueError(f"num_pairs must be >= 1, got {num_pairs}")
    return grain.MapDataset.range(int(num_pairs)).shuffle(seed=int(seed)).repeat()


class _LocalBatch:
    """Batch index -> this process' slice of that global batch (picklable, for the workers)."""

    def __init__(self, entries: Sequence[PoolEntry], settings: dict[str, Any], global_batch: int,
                 shard: grain.sharding.ShardOptions):
        self.entries = list(entries)
        self.settings = settings
        self.local_batch = global_batch // shard.shard_count
        self.first_slot = shard.shard_index * self.local_batch
        self.global_batch = global_batch
        self.order = pair_order(len(self.entries), settings["seed"])

    def examples(self, batch: int) -> list[int]:
        first = int(batch) * self.global_batch + self.first_slot
        return list(range(first, first + self.local_batch))

    def example(self, k: int) -> tuple[dict[str, np.ndarray] | None, list[str]]:
        """Example k with the deterministic fallback; returns (example or None, skip messages)."""
        s, first = self.settings, int(self.order[k])
        skipped = []
        for j in range(_MAX_FALLBACKS):
            entry = self.entries[(first + j) % len(self.entries)]
            try:
                return load_example(entry, k, s["seed"], s["image_size"], s["loss"],
                                    s["bin_edges"], s["hypotheses_per_pair"],
                                    s["perturbation"], s["resize"], s["matches"],
                                    s["flip_prob"]), skipped
            except Exception as err:  # noqa: BLE001 - a bad pair is skipped, never the end
                skipped.append(f"{entry.pool_file}: {type(err).__name__}: {err}")
        return None, skipped

    def __call__(self, batch: int) -> dict[str, Any]:
        examples, messages = [], []
        for k in self.examples(batch):
            example, skipped = self.example(k)
            messages.extend(skipped)
            if example is None:
                raise InputError(f"batch {batch}: {_MAX_FALLBACKS} pairs in a row could not be "
                                 f"read; last: {skipped[-1]}")
            examples.append(example)
        out: dict[str, Any] = stack_examples(examples)
        out["skip_messages"] = messages
        return out


def stack_examples(examples: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stacks per-example dicts into a batch dict with a leading axis."""
    keys = EXAMPLE_KEYS + tuple(k for k in MATCH_KEYS if k in examples[0])
    return {k: np.stack([e[k] for e in examples]) for k in keys}


class BatchIterator:
    """Process-local slices of the global training batches, in order, from a grain pipeline.

    Args:
      entries: the training pairs (`list_pools`).
      global_batch_size: pairs per global batch (all processes together).
      seed: data seed.
      image_size: network input side, pixels.
      loss: the training loss (RE1 needs hypotheses with a finite RE1).
      bin_edges: pose-error bin edges, degrees.
      workers: grain worker processes; 0 builds batches in this process (tests, debugging).
      prefetch: batches built ahead of the consumer: in this process at most `prefetch`; with
        workers, each keeps its share s = ceil(prefetch / workers) queued, at most 2 s + 3
        batches per worker in all (grain 0.2.19; see `_start`).
      shard: this process' shard (`grain.sharding.ShardOptions`); None = `ShardByJaxProcess`.
      start_batch: the first batch to hand out (from a checkpoint's `state()`).
      hypotheses_per_pair: k hypotheses drawn per pair (`bin_sampler.draw_hypotheses`); with
        k > 1 `fundamental` is [B, k, 3, 3] and the errors [B, k] (k = 1: [B, 3, 3], [B]).
      perturbation: (fraction, max rotation, max translation angle in degrees) of drawn
        hypotheses replaced by perturbed ground truths (`perturbed_hypotheses`); 0 = off.
      resize: the model's input resampling (`preprocessing.RESIZE_MODES`).
      matches: add `match_ab`, `match_ba` [B/n, h * w] int32 (`example_matches`), for the
        auxiliary loss terms that need them.
      flip_prob: probability that an example's images are mirrored (`augmentation`); 0 = off.

    Each item is {image_a, image_b: [B/n, S, S, 3] float32, fundamental: [B/n, 3, 3], disp_*,
    scale_*: [B/n, 2], err_t, err_R (degrees), re1 (pixels): [B/n]} (n processes).
    """

    def __init__(self, entries: Sequence[PoolEntry], global_batch_size: int, seed: int,
                 image_size: int, loss: str, bin_edges: Sequence[float], workers: int = 2,
                 prefetch: int = 4, shard: grain.sharding.ShardOptions | None = None,
                 start_batch: int = 0, hypotheses_per_pair: int = 1,
                 perturbation: Sequence[float] = (0.0, 0.0, 0.0), resize: str = "bilinear",
                 matches: bool = False, flip_prob: float = 0.0):
        if not entries:
            raise InputError("config.data.train_pools: no training pairs (empty pools?)")
        if not 0.0 <= float(perturbation[0]) <= 1.0:
            raise InputError(f"config.data.perturbed_fraction: expected in [0, 1], got "
                             f"{perturbation[0]}")
        if float(perturbation[0]) > 0 and loss == "re1":
            raise InputError("config.data.perturbed_fraction: must be 0 with loss 're1' (a "
                             "perturbed hypothesis has no dense RE1 ground truth)")
        if not 0.0 <= float(flip_prob) <= 1.0:
            raise InputError(f"config.data.flip_prob: expected in [0, 1], got {flip_prob}")
        if hypotheses_per_pair < 1:
            raise InputError(f"config.data.hypotheses_per_pair: expected >= 1, got "
                             f"{hypotheses_per_pair}")
        shard = shard if shard is not None else grain.sharding.ShardByJaxProcess()
        if global_batch_size % shard.shard_count:
            raise InputError(f"config.batch_size ({global_batch_size}) must be divisible by the "
                             f"number of processes ({shard.shard_count})")
        settings = {"seed": int(seed), "image_size": int(image_size), "loss": loss,
                    "bin_edges": tuple(float(x) for x in bin_edges),
                    "hypotheses_per_pair": int(hypotheses_per_pair),
                    "perturbation": tuple(float(x) for x in perturbation),
                    "resize": str(resize), "matches": bool(matches),
                    "flip_prob": float(flip_prob)}
        self.build = _LocalBatch(entries, settings, int(global_batch_size), shard)
        self.local_batch_size = self.build.local_batch
        # Batch b of the run is element b: random access for validation batches and restores.
        self.dataset = grain.MapDataset.range(2**62).map(self.build)
        self.workers = int(workers)
        self.prefetch = max(int(prefetch), 1)
        self.skipped = 0
        self.skip_messages: collections.deque[str] = collections.deque(maxlen=20)
        self._next = int(start_batch)
        self._iterator = None

    def examples_of(self, batch: int) -> list[int]:
        """Global example indices of this process' slice of batch `batch`."""
        return self.build.examples(batch)

    def _start(self):
        # grain's default read-ahead is 500 elements (here: whole local batches, 88 MB each at
        # the paper's 56 pairs of 256 x 256) on 16 threads, in this process and in each worker
        # alike: two workers had built 408 batches 10 s after the consumer took its first
        # (BENCHMARKS.md issue 12), tens of GB at the paper's size. In this process those threads
        # also held the GIL against the trainer's first step (tracing the tiny test model's
        # training step took 52 CPU s instead of 9). So every reader builds one batch at a time,
        # a bounded number ahead of the consumer: in this process `prefetch`; with workers, each
        # holds at most 2 s + 3 with s = ceil(prefetch / workers) (grain 0.2.19: s in the queue
        # from the worker, s in this process' reader thread's queue, and one each held by that
        # thread, by the worker's main loop and by its read-ahead thread). A worker then uses
        # about one core: set `workers` near the number of cores to spare.
        ds = self.dataset[self._next:].to_iter_dataset(grain.ReadOptions(
            num_threads=1, prefetch_buffer_size=self.prefetch if self.workers == 0 else 1))
        if self.workers > 0:
            ds = ds.mp_prefetch(grain.MultiprocessingOptions(
                num_workers=self.workers,
                per_worker_buffer_size=max(math.ceil(self.prefetch / self.workers), 1)),
                worker_init_fn=initialize_worker)
        return iter(ds)

    def state(self) -> dict[str, int]:
        """Checkpointable state: the next batch `__next__` returns."""
        return {"next_batch": self._next}

    def restore(self, state: dict[str, int]) -> None:
        """Continue from a `state()`; batches in flight are dropped."""
        self.close()
        self._next = int(state["next_batch"])

    def __iter__(self) -> BatchIterator:
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        if self._iterator is None:
            self._iterator = self._start()
        batch = dict(next(self._iterator))
        messages = list(batch.pop("skip_messages"))
        self.skipped += len(messages)
        self.skip_messages.extend(messages)
        self._next += 1
        return {k: _unlinked(v) for k, v in batch.items()}

    def close(self) -> None:
        """Stops the workers (grain joins them, and kills any that do not stop)."""
        iterator, self._iterator = self._iterator, None
        if iterator is not None and hasattr(iterator, "close"):
            iterator.close()

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

"""Training batches from hypothesis pools, built in worker processes; deterministic, checkpointable.

A training example is one (pair, hypothesis): the pair's two images (decoded, centre-cropped,
resized and ImageNet-normalised by `fsnet_jax.preprocessing.preprocess`), one fundamental matrix
drawn by `bin_sampler` and its ground truth. Which example sits in which slot of which batch is a
pure function of (data seed, global example index) (see `bin_sampler`), so:
- the pipeline state is one integer, the next batch to hand out (`state()` / `restore()`), saved
  with every checkpoint; a resumed run sees exactly the batches an uninterrupted one would;
- workers (spawned processes, `multiprocessing.Pool`) build examples in any order and the batches
  come out in order; `prefetch` batches are in flight ahead of the training step;
- on several hosts, each process builds only its slice of every global batch.

A pair that cannot be read (missing image, corrupt pool) is replaced by the next pair in the
epoch's order, deterministically, and counted (`skipped`); it never stops the run.
"""

from __future__ import annotations

import collections
import multiprocessing
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.errors import InputError
from fsnet_jax.training.bin_sampler import PairOrder, draw_hypotheses, example_rng
from fsnet_jax.training.perturbed_hypotheses import POOL_KEYS, replace_with_perturbed

# Fallback pairs tried for an unreadable one before the example is given up (then the batch fails).
_MAX_FALLBACKS = 16
EXAMPLE_KEYS = ("image_a", "image_b", "fundamental", "disp_a", "scale_a", "disp_b", "scale_b",
                "err_t", "err_R", "re1")


@dataclass(frozen=True)
class PoolEntry:
    """One training or validation pair: its pool file and image paths (absolute or as given)."""

    pool_file: str
    image0: str
    image1: str
    num_hypotheses: int
    num_correspondences: int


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
            ))
    return entries, left_out


def read_pool_arrays(path: str, ground_truth: bool = False) -> dict[str, np.ndarray]:
    """The arrays of a pool file that training needs (fundamentals, err_R, err_t, re1), plus
    with `ground_truth` the pose, intrinsics and correspondences (None where absent)."""
    with np.load(path, allow_pickle=False) as data:
        h = data["fundamentals"].shape[0]
        out = {"fundamentals": data["fundamentals"]}
        for key in ("err_R", "err_t", "re1"):
            out[key] = data[key] if key in data.files else np.full(h, np.nan)
        if ground_truth:
            for key in POOL_KEYS:
                out[key] = data[key] if key in data.files else None
    return out


def usable_errors(pool: dict[str, np.ndarray], loss: str) -> np.ndarray:
    """[H] max(e_R, e_t) in degrees, NaN for hypotheses this loss cannot be supervised on."""
    e = np.maximum(pool["err_R"], pool["err_t"]).astype(np.float64)
    ok = np.isfinite(pool["fundamentals"]).all(axis=(1, 2)) & np.isfinite(e)
    if loss == "re1":
        ok &= np.isfinite(pool["re1"])
    return np.where(ok, e, np.nan)


def load_example(entry: PoolEntry, example: int, seed: int, image_size: int, loss: str,
                 bin_edges: Sequence[float], hypotheses_per_pair: int = 1,
                 perturbation: Sequence[float] = (0.0, 0.0, 0.0)) -> dict[str, np.ndarray]:
    """Builds global example `example` from pair `entry` (see the module docstring).

    Returns:
      {image_a, image_b: [S, S, 3] float32; fundamental: [3, 3] float32 (original pixels);
      disp_*, scale_*: [2] float32; err_t, err_R (degrees), re1 (pixels): float32 scalars};
      with `hypotheses_per_pair` k > 1, fundamental is [k, 3, 3] and err_t / err_R / re1 [k].
      `perturbation` (fraction, max rotation, max translation angle, degrees): each drawn
      hypothesis is replaced with that probability by a perturbed ground truth
      (`perturbed_hypotheses`; re1 0 for those).
      Raises on unreadable inputs (the caller falls back to another pair).
    """
    from fsnet_jax.preprocessing import preprocess, read_image

    fraction, max_rot, max_trans = (float(x) for x in perturbation)
    pool = read_pool_arrays(entry.pool_file, ground_truth=fraction > 0)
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
    pa = preprocess(read_image(entry.image0), image_size, entry.image0)
    pb = preprocess(read_image(entry.image1), image_size, entry.image1)
    f32 = np.float32
    out = {
        "image_a": pa.image[0].astype(f32), "image_b": pb.image[0].astype(f32),
        "fundamental": fundamentals.astype(f32),
        "disp_a": np.asarray(pa.disp, f32), "scale_a": np.asarray(pa.scale, f32),
        "disp_b": np.asarray(pb.disp, f32), "scale_b": np.asarray(pb.scale, f32),
        "err_t": err_t.astype(f32), "err_R": err_R.astype(f32), "re1": re1.astype(f32),
    }
    if k == 1:  # the paper's layout: one hypothesis per example, no hypothesis axis
        for key in ("fundamental", "err_t", "err_R", "re1"):
            out[key] = out[key][0]
    return out


# ----------------------------------------------------------------------------------------------
# Worker side. Module-level state set once per process by the initializer (it is not pickled
# with every task).

_WORKER: dict[str, Any] = {}


def _init_worker(entries: list[PoolEntry], settings: dict[str, Any]) -> None:
    try:
        import cv2

        cv2.setNumThreads(1)  # the workers are the parallelism
    except ImportError:  # pragma: no cover - OpenCV is a dependency
        pass
    _WORKER["entries"] = entries
    _WORKER["settings"] = settings
    _WORKER["order"] = PairOrder(len(entries), settings["seed"])


def _build_example(example: int) -> tuple[dict[str, np.ndarray] | None, list[str]]:
    """Example `example` with the deterministic fallback; returns (example, skip messages)."""
    entries, s, order = _WORKER["entries"], _WORKER["settings"], _WORKER["order"]
    first = order.pair(example)
    skipped = []
    for j in range(_MAX_FALLBACKS):
        entry = entries[(first + j) % len(entries)]
        try:
            return load_example(entry, example, s["seed"], s["image_size"], s["loss"],
                                s["bin_edges"], s["hypotheses_per_pair"],
                                s["perturbation"]), skipped
        except Exception as err:  # noqa: BLE001 - a bad pair is skipped, never the end of a run
            skipped.append(f"{entry.pool_file}: {type(err).__name__}: {err}")
    return None, skipped


def _build_examples(examples: Sequence[int]) -> list[tuple[dict | None, list[str]]]:
    return [_build_example(k) for k in examples]


def stack_examples(examples: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stacks per-example dicts into a batch dict with a leading axis."""
    return {k: np.stack([e[k] for e in examples]) for k in EXAMPLE_KEYS}


class BatchIterator:
    """Process-local slices of the global training batches, in order, built by worker processes.

    Args:
      entries: the training pairs (`list_pools`).
      global_batch_size: pairs per global batch (all hosts together).
      seed: data seed.
      image_size: network input side, pixels.
      loss: the training loss (RE1 needs hypotheses with a finite RE1).
      bin_edges: pose-error bin edges, degrees.
      workers: worker processes; 0 builds batches in this process (tests, debugging).
      prefetch: batches in flight ahead of the consumer.
      process_index, process_count: this host's slice of each global batch.
      start_batch: the first batch to hand out (from a checkpoint's `state()`).
      hypotheses_per_pair: k hypotheses drawn per pair (`bin_sampler.draw_hypotheses`); with
        k > 1 `fundamental` is [B, k, 3, 3] and the errors [B, k] (k = 1: [B, 3, 3], [B]).
      perturbation: (fraction, max rotation, max translation angle in degrees) of drawn
        hypotheses replaced by perturbed ground truths (`perturbed_hypotheses`); 0 = off.
    """

    def __init__(self, entries: Sequence[PoolEntry], global_batch_size: int, seed: int,
                 image_size: int, loss: str, bin_edges: Sequence[float], workers: int = 2,
                 prefetch: int = 4, process_index: int = 0, process_count: int = 1,
                 start_batch: int = 0, hypotheses_per_pair: int = 1,
                 perturbation: Sequence[float] = (0.0, 0.0, 0.0)):
        if not entries:
            raise InputError("config.data.train_pools: no training pairs (empty pools?)")
        if not 0.0 <= float(perturbation[0]) <= 1.0:
            raise InputError(f"config.data.perturbed_fraction: expected in [0, 1], got "
                             f"{perturbation[0]}")
        if float(perturbation[0]) > 0 and loss == "re1":
            raise InputError("config.data.perturbed_fraction: must be 0 with loss 're1' (a "
                             "perturbed hypothesis has no dense RE1 ground truth)")
        if hypotheses_per_pair < 1:
            raise InputError(f"config.data.hypotheses_per_pair: expected >= 1, got "
                             f"{hypotheses_per_pair}")
        if global_batch_size % process_count:
            raise InputError(f"config.batch_size ({global_batch_size}) must be divisible by the "
                             f"number of processes ({process_count})")
        self.entries = list(entries)
        self.global_batch_size = int(global_batch_size)
        self.local_batch_size = self.global_batch_size // process_count
        self.process_index = int(process_index)
        self.settings = {"seed": int(seed), "image_size": int(image_size), "loss": loss,
                         "bin_edges": tuple(float(x) for x in bin_edges),
                         "hypotheses_per_pair": int(hypotheses_per_pair),
                         "perturbation": tuple(float(x) for x in perturbation)}
        self.workers = int(workers)
        self.prefetch = max(int(prefetch), 1)
        self.skipped = 0
        self.skip_messages: collections.deque[str] = collections.deque(maxlen=20)
        self._next = int(start_batch)
        self._pending: collections.deque = collections.deque()
        self._pool = None
        if self.workers > 0:
            # Spawned, not forked: the parent holds JAX's threads, which do not survive a fork.
            ctx = multiprocessing.get_context("spawn")
            self._pool = ctx.Pool(self.workers, initializer=_init_worker,
                                  initargs=(self.entries, self.settings))
        else:
            _init_worker(self.entries, self.settings)

    def examples_of(self, batch: int) -> list[int]:
        """Global example indices of this process' slice of batch `batch`."""
        first = batch * self.global_batch_size + self.process_index * self.local_batch_size
        return list(range(first, first + self.local_batch_size))

    def _submit(self, batch: int):
        examples = self.examples_of(batch)
        if self._pool is None:
            return batch, _build_examples(examples)
        # Split the batch over the workers; results come back in submission order.
        parts = np.array_split(np.asarray(examples), min(self.workers, len(examples)))
        return batch, [self._pool.apply_async(_build_examples, ([int(k) for k in p],))
                       for p in parts if len(p)]

    def _collect(self, handle) -> list[tuple[dict | None, list[str]]]:
        if self._pool is None:
            return handle
        return [r for part in handle for r in part.get()]

    def state(self) -> dict[str, int]:
        """Checkpointable state: the next batch `__next__` returns."""
        return {"next_batch": self._next}

    def restore(self, state: dict[str, int]) -> None:
        """Continue from a `state()`; batches in flight are dropped."""
        self._pending.clear()
        self._next = int(state["next_batch"])

    def __iter__(self) -> BatchIterator:
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        while len(self._pending) < self.prefetch:
            last = self._pending[-1][0] if self._pending else self._next - 1
            self._pending.append(self._submit(last + 1))
        batch, handle = self._pending.popleft()
        assert batch == self._next
        results = self._collect(handle)
        examples = []
        for example, skipped in results:
            self.skipped += len(skipped)
            self.skip_messages.extend(skipped)
            if example is None:
                raise InputError(f"batch {batch}: {_MAX_FALLBACKS} pairs in a row could not be "
                                 f"read; last: {skipped[-1]}")
            examples.append(example)
        self._next += 1
        return stack_examples(examples)

    def close(self) -> None:
        """Stops the workers."""
        if self._pool is not None:
            # A graceful close, not terminate(): terminate can deadlock when a worker holds the
            # result queue's lock mid-write (seen in CI); the in-flight tasks are bounded by the
            # prefetch depth, so letting them finish costs at most a few batches.
            pool, self._pool = self._pool, None
            self._pending.clear()
            pool.close()
            pool.join()

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def default_workers() -> int:
    """Worker processes by default: every core but one (at least one)."""
    return max((os.cpu_count() or 2) - 1, 1)

"""FSNetScorer's host pipeline: scoring chunks of hypotheses through the host attention kernel.

Per chunk: sampling positions (jit) -> fused taps + attention (numba, `runtime.epipolar_kernel`,
on the host arrays of the pair's score maps and values, no copies), one kernel call for several
chunks (`HOST_KERNEL_HYPOTHESES`) -> epipolar update + regressor (jit). With several kernel calls,
each runs on a worker thread (numba releases the GIL) while the calling thread runs the previous
call's heads, so the two overlap whether JAX dispatches CPU work asynchronously or not
(`cpu_memory.run_cpu_computations_inline`); each chunk's numbers are the same as one at a time.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from fsnet_jax.models.fsnet import PairFeatures
from fsnet_jax.runtime import epipolar_kernel

# Hypotheses per host-kernel call (whole chunks): each query's score-map slab is read from
# memory once for all of them (BENCHMARKS.md, "CPU scoring speed against 3483a9b").
HOST_KERNEL_HYPOTHESES = 64


def read_only(x: Any) -> np.ndarray:
    """A read-only host view of x: numba compiles its kernel once per argument signature, and the
    positions of one chunk (views of JAX arrays) are read-only, those of several concatenated not:
    one signature saves a second compilation (tens of seconds) in the process."""
    view = np.asarray(x).view()
    view.setflags(write=False)
    return view


def without_score_maps(pair: PairFeatures) -> PairFeatures:
    """The pair as the head reads it: only the queries' parts of the context are used, so the
    host score maps are left out of the call (they would be copied to the device every chunk)."""
    return pair._replace(ctx_ab=pair.ctx_ab._replace(scores=None),
                         ctx_ba=pair.ctx_ba._replace(scores=None))


def host_kernel_inputs(pair: PairFeatures, in_b: np.ndarray, in_a: np.ndarray,
                       map_size: int) -> tuple:
    """The host kernel's arguments (`epipolar_kernel.epipolar_attend_cpu`) for both directions of
    N hypotheses (positions [N, Q, D, 2] in B's and in A's map, a map_size x map_size map): host
    arrays, and each chunk's slice of the messages is copied into JAX once, by its head's call
    (slicing JAX arrays would copy it twice)."""
    ab, ba = pair.ctx_ab, pair.ctx_ba
    return ((np.asarray(ab.scores), np.asarray(ab.values), read_only(in_b)),
            (np.asarray(ba.scores), np.asarray(ba.values), read_only(in_a)),
            (map_size, map_size))


def score_chunks_host(samples: Callable, head: Callable, pair: PairFeatures, chunks: list[Any],
                      chunk_size: int, map_size: int, steps: Iterable[int]) -> list[Any]:
    """The head's outputs for each chunk of hypotheses (module docstring).

    Args:
      samples: chunk -> (positions in B's map, positions in A's map, finite [n]): the jitted
        `FSNet.hypothesis_samples` with the scorer's variables and the pair's geometry bound.
      head: (pair without score maps, messages_ab, messages_ba, finite) -> the chunk's output:
        the jitted `FSNet.head` with the variables bound.
      pair: the encoded pair with its host score maps.
      chunks: the padded chunks of hypotheses, chunk_size each (the last may be smaller).
      map_size: the side of the feature maps the positions sample.
      steps: the chunk indices in order (0 .. len(chunks) - 1; a progress bar's iterator).

    Returns:
      One `head` output per chunk.
    """
    slim = without_score_maps(pair)
    per_call = max(1, HOST_KERNEL_HYPOTHESES // chunk_size)
    several_calls = len(chunks) > per_call

    def launch(first: int, executor: concurrent.futures.Executor | None) -> tuple:
        positions = [samples(c) for c in chunks[first:first + per_call]]
        inputs = host_kernel_inputs(
            pair, *(np.concatenate([np.asarray(x[k]) for x in positions]) for k in (0, 1)),
            map_size)
        if executor is None:
            done = concurrent.futures.Future()
            done.set_result(epipolar_kernel.epipolar_attend_cpu(*inputs))
            return positions, done
        return positions, epipolar_kernel.epipolar_attend_cpu_in(executor, *inputs)

    with (concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="fsnet-host-kernel")
          if several_calls else contextlib.nullcontext()) as executor:
        pending, messages, out = launch(0, executor), [], []
        for i in steps:
            if i % per_call == 0:
                positions, future = pending
                if i + per_call < len(chunks):
                    pending = launch(i + per_call, executor)
                msg_a, msg_b = future.result()
                ends = np.cumsum([len(x[2]) for x in positions])
                messages = [(msg_a[e - n:e], msg_b[e - n:e], x[2])
                            for e, n, x in zip(ends, np.diff(ends, prepend=0), positions,
                                               strict=True)]
            out.append(head(slim, *messages[i % per_call]))
    return out

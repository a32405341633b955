"""Keeping freed host memory mapped, so that XLA's per-call buffers do not page-fault every call.

On the CPU backend, every call of a jitted function allocates its temporaries and outputs afresh.
glibc serves allocations above its mmap threshold (at most 32 MB) with fresh `mmap`s and unmaps
them on free, so each call of the scorer touches hundreds of MB of new pages: one page fault per
4 KB, measured on this project's 2-core machine at about half of the epipolar layer update's time
(a [16, 1024, 256] ReLU between two matmuls took 62 ms instead of 33) and a quarter of the time
per hypothesis overall. With mmap disabled, trimming off and one arena, freed memory goes back to
malloc's free lists and the next call reuses the same, already-mapped pages
(`benchmarks/score_speed.py` on one core, processes alternating: 20 hypotheses 73-75 -> 47-50 ms
each, 100 hypotheses 56-58 -> 45-49 ms each).

That holds for the main arena only. A block larger than a thread arena's 64 MB heap is still
mapped afresh and unmapped on free (glibc's `sysmalloc` falls back to `mmap` there whatever
`M_MMAP_MAX` says), and with asynchronous dispatch XLA allocates each call's buffers on a worker
thread: the pair encode's 83 MB of temporaries faulted 20 K pages per call. So the scorer also
runs CPU computations on the calling thread (`run_cpu_computations_inline`), whose arena, the
main one, keeps them.

The cost: the process keeps its peak heap for its lifetime instead of returning it to the system.
`FSNetScorer` applies both on the CPU backend; set FSNET_JAX_KEEP_FREED_MEMORY=0 to opt out.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

import jax

try:
    from jax._src.xla_bridge import backends_are_initialized
except ImportError:  # pragma: no cover - a JAX without it: `run_cpu_computations_inline` waives
    backends_are_initialized = None

# glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8
_applied = False


def keep_freed_memory_mapped() -> bool:
    """Makes glibc keep freed memory for reuse (no mmap for large blocks, no trimming).

    Idempotent and process-wide. Threads that allocate for the first time afterwards share the
    main arena; a thread that already has its own arena keeps it, and that arena still maps
    blocks above its 64 MB heap afresh (see `run_cpu_computations_inline`).

    Returns:
      True when the setting is in effect (now or from an earlier call); False on a platform
      without glibc, when opted out with FSNET_JAX_KEEP_FREED_MEMORY=0, or if mallopt refused.
    """
    global _applied
    if _applied:
        return True
    if os.environ.get("FSNET_JAX_KEEP_FREED_MEMORY", "1") == "0" or not sys.platform.startswith(
            "linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    # mallopt returns 1 on success, 0 on error.
    # One arena: threads that have not allocated yet share the main heap, whose freed blocks the
    # settings above keep (a thread arena's heap is still trimmed when it empties).
    _applied = (bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
                and bool(mallopt(_M_ARENA_MAX, 1)))
    return _applied


def run_cpu_computations_inline() -> bool:
    """Makes JAX run each CPU computation on the thread that calls it, before JAX starts.

    With asynchronous dispatch, JAX's default, XLA runs a CPU computation, and allocates its
    buffers, on a worker thread. That thread has its own glibc arena, whose heaps hold at most
    64 MB: a larger block is `mmap`ed afresh for every call and unmapped when freed, whatever
    `keep_freed_memory_mapped` sets. For the pair encode's 83 MB of temporaries, that is 20 K page
    faults and 60-70 ms of system time in every encode on this project's 2-core machine. Run
    inline (JAX's `jax_cpu_enable_async_dispatch` off), the buffers come from the calling
    thread's arena, the main one for Python's main thread, where `keep_freed_memory_mapped`
    keeps freed blocks for reuse (BENCHMARKS.md, "CPU scoring speed against 3483a9b"). A
    jitted call then returns when its result is ready; work meant to overlap it runs on another
    thread (as `FSNetScorer`'s host kernel does).

    JAX reads the setting when it starts its CPU backend, so it only takes effect before the
    process's first JAX computation: `load_checkpoint` and `FSNetScorer` call this first. It is
    the same opt-out as `keep_freed_memory_mapped`: FSNET_JAX_KEEP_FREED_MEMORY=0 leaves JAX's
    default. Multi-device (collective) computations are not affected: JAX dispatches them
    asynchronously either way.

    Returns:
      True when CPU computations run inline (set now or earlier); False when opted out, or when
      JAX's backends had already started with asynchronous dispatch.
    """
    if os.environ.get("FSNET_JAX_KEEP_FREED_MEMORY", "1") == "0":
        return False
    if not jax.config.values.get("jax_cpu_enable_async_dispatch", True):
        return True
    if backends_are_initialized is None or backends_are_initialized():
        return False
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    return True

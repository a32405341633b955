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

The cost: the process keeps its peak heap for its lifetime instead of returning it to the system.
`FSNetScorer` applies this on the CPU backend; set FSNET_JAX_KEEP_FREED_MEMORY=0 to opt out.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

# glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_M_ARENA_MAX = -8
_applied = False


def keep_freed_memory_mapped() -> bool:
    """Makes glibc keep freed memory for reuse (no mmap for large blocks, no trimming).

    Idempotent and process-wide. Requests that a thread's own arena cannot serve fall back to the
    main heap (glibc's `arena_get_retry`), so large allocations keep working from any thread.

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

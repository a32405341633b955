"""`fsnet_jax.cpu_memory`: the malloc setting the CPU scorer applies, and its opt-out."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from fsnet_jax import cpu_memory

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")


@linux_only
def test_applies_once_and_large_allocations_still_work():
    assert cpu_memory.keep_freed_memory_mapped()
    assert cpu_memory.keep_freed_memory_mapped()  # idempotent
    # With mmap off, blocks far above glibc's 32 MB mmap ceiling come from the heap, reused.
    for _ in range(3):
        block = np.ones(64 * 2**20 // 4, np.float32)
        assert float(block.sum()) == block.size


@linux_only
def test_opt_out_by_environment():
    code = ("import fsnet_jax.cpu_memory as m, sys; "
            "sys.exit(0 if m.keep_freed_memory_mapped() is False else 1)")
    env = {"FSNET_JAX_KEEP_FREED_MEMORY": "0", "PATH": ""}
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0

"""`fsnet_jax.runtime.cpu_memory`: the malloc and dispatch settings of the CPU scorer, opt-out."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from fsnet_testing import random_variables, tiny_config

from fsnet_jax.checkpoint.io import save_checkpoint
from fsnet_jax.runtime import cpu_memory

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
    code = ("import fsnet_jax.runtime.cpu_memory as m, sys; "
            "sys.exit(0 if m.keep_freed_memory_mapped() is False else 1)")
    env = {"FSNET_JAX_KEEP_FREED_MEMORY": "0", "PATH": ""}
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0


# A jitted call with an 85 MB temporary (an outer product, multiplied by a thin matrix): above
# the 64 MB that a glibc thread arena's heap holds. The backend starts before the malloc setting,
# as in a process that loads a checkpoint before it builds the scorer. Prints whether the setting
# is in effect and how many of 17 calls after three warm-up calls took fewer than 2000 page faults
# (the heap grows by a block or two in its first calls, when a call allocates before the last
# one's temporary is back on malloc's free lists, and under load in a few later ones).
_LARGE_TEMPORARY = """
import resource, sys
from fsnet_jax.runtime import cpu_memory
inline = cpu_memory.run_cpu_computations_inline() if sys.argv[1] == "inline" else False
import jax, jax.numpy as jnp
f = jax.jit(lambda a, b: (a @ b) @ a)
a, b = jnp.ones((4608, 8)), jnp.ones((8, 4608))
f(a, b).block_until_ready()
assert cpu_memory.keep_freed_memory_mapped()
faults = []
for i in range(20):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    f(a, b).block_until_ready()
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(inline, sum(n < 2_000 for n in faults[3:]))
"""


def _large_temporary(mode: str) -> tuple[str, int]:
    # Compiled as users compile it, with XLA's default flags, not the suite's fast-compile ones.
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    done = subprocess.run([sys.executable, "-c", _LARGE_TEMPORARY, mode], env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    out = done.stdout.split()
    return out[0], int(out[1])


@linux_only
def test_inline_cpu_computations_reuse_their_large_temporaries():
    # Dispatched asynchronously, XLA allocates the temporary on a worker thread, whose arena
    # maps it afresh every call, one fault per 4 KB page: 20.7 K per call in 8 processes of 8
    # (`"async"`). Run inline, on the calling thread, it comes from the main arena, which keeps it.
    # Counted in calls, not as a median: under load the heap still grows in a few calls, and a
    # median of seven flaked. Asynchronous dispatch reuses it in none (so the count can fail).
    inline, reused = _large_temporary("inline")
    assert inline == "True"
    assert reused >= 12, f"{reused} of 17 calls reused the temporary"
    assert _large_temporary("async")[1] <= 3


@linux_only
def test_inline_cpu_computations_only_before_jax_starts_and_not_when_opted_out():
    jax.numpy.zeros(1).block_until_ready()  # the backend has started (as in any test process)
    if jax.config.values["jax_cpu_enable_async_dispatch"]:
        assert cpu_memory.run_cpu_computations_inline() is False
        assert jax.config.values["jax_cpu_enable_async_dispatch"]  # left as it was
    code = ("import fsnet_jax.runtime.cpu_memory as m, jax, sys; "
            "ok = m.run_cpu_computations_inline() is False "
            "and jax.config.values['jax_cpu_enable_async_dispatch']; sys.exit(0 if ok else 1)")
    env = {"FSNET_JAX_KEEP_FREED_MEMORY": "0", "PATH": ""}
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0


def test_loading_a_checkpoint_first_runs_cpu_computations_inline(tmp_path):
    config = tiny_config()
    save_checkpoint(tmp_path / "ckpt", config, random_variables(config))
    code = ("import sys, jax; from fsnet_jax import load_checkpoint; load_checkpoint(sys.argv[1]); "
            "sys.exit(0 if jax.config.values['jax_cpu_enable_async_dispatch'] is False else 1)")
    assert subprocess.run([sys.executable, "-c", code, str(tmp_path / "ckpt")]).returncode == 0

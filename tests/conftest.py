"""Suite-wide settings: one persistent XLA compilation cache for every test and every
subprocess a test starts, and the number of pytest-xdist workers.

Most of the suite's time is XLA compiling the same tiny programs again: in each test module, in
each CLI subprocess, in each xdist worker. The cache turns every compilation after the first
into a file read. It lives in a folder shared by the xdist workers of one run (the parent of
their per-worker base temp folders) and is set through the environment too, so that
subprocesses (train.py, the CLI, multi-process training) read and write the same entries.

The first compilation of each is cheap too: the suite's programs are compiled with
`xla_options.CPU_FAST_COMPILE_OPTIONS` (no LLVM optimisation passes, XLA's older loop emitters),
put into `XLA_FLAGS` for every worker and subprocess. The tiny model's gradient compiles in 9 CPU
seconds instead of 48 and runs 3x slower (0.55 against 0.18 s), a good trade for programs that run
a handful of times (tests/models/test_fsnet.py alone: 314 -> 137 s). The programs are the same
operations, compiled differently; outputs move by float32 ulps. `FSNET_TESTS_XLA_DEFAULTS=1`
keeps XLA's defaults (e.g. to check the suite against the compilation users get).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

from fsnet_jax.runtime.xla_options import CPU_FAST_COMPILE_OPTIONS, with_xla_flags

#: Workers for `-n auto` (pyproject's addopts): XLA compilation and tracing run on one core,
#: so two workers use a 2-core machine fully; more than 4 mostly costs memory (each worker
#: holds its own JAX runtime and compiled programs, 1-3 GB).
MAX_WORKERS = 4


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """`-n auto`: one worker per CPU core this process may use, at most MAX_WORKERS."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(MAX_WORKERS, cores or 1))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked `starts_first` go to the front of the collection (a stable sort, the same
    order on every xdist worker). The sweep test is minutes of sequential subprocesses:
    collected in alphabetical place it started late and the suite ended waiting for it while
    the other worker had nothing left (fresh-clone run: 490 s of 1065 s)."""
    items.sort(key=lambda item: item.get_closest_marker("starts_first") is None)


def _shared_cache_folder(config: pytest.Config) -> Path:
    """One folder per pytest run, the same for all its xdist workers."""
    run_id = os.environ.get("PYTEST_XDIST_TESTRUNUID") or f"pid{os.getpid()}"
    base = Path(config.option.basetemp) if config.option.basetemp else Path(tempfile.gettempdir())
    return base / f"fsnet_jax_xla_cache_{run_id}"


def pytest_configure(config: pytest.Config) -> None:
    if not os.environ.get("FSNET_TESTS_XLA_DEFAULTS"):
        # Before any test starts JAX (XLA reads the flags when its CPU client is made); each
        # xdist worker inherits the controller's, so this appends nothing twice.
        os.environ["XLA_FLAGS"] = with_xla_flags(os.environ.get("XLA_FLAGS", ""),
                                                 CPU_FAST_COMPILE_OPTIONS)
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return  # the caller chose a cache; keep it
    folder = _shared_cache_folder(config)
    folder.mkdir(parents=True, exist_ok=True)
    # Every compilation is cached, however small or fast: the suite compiles the same small
    # programs many times over. Set before any test imports jax, and inherited by subprocesses.
    os.environ.update(JAX_COMPILATION_CACHE_DIR=str(folder),
                      JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                      JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")


def pytest_unconfigure(config: pytest.Config) -> None:
    """The controller (or a run without xdist) removes the cache folder it made."""
    if hasattr(config, "workerinput"):
        return
    folder = _shared_cache_folder(config)
    if os.environ.get("JAX_COMPILATION_CACHE_DIR") == str(folder):
        shutil.rmtree(folder, ignore_errors=True)


# The tiny FSNet's scorer and images, shared by the model's and the scorer's tests. Imported
# here, not at the top: jax reads JAX_COMPILATION_CACHE_DIR when imported, and pytest_configure
# sets it.
@pytest.fixture(scope="module")
def scorer():
    """The tiny FSNet's scorer (`fsnet_testing.tiny_config`, random weights of seed 0)."""
    from fsnet_testing import random_variables, tiny_config

    from fsnet_jax.scoring import FSNetScorer

    config = tiny_config()
    return FSNetScorer(config, random_variables(config, seed=0), chunk_size=8)


@pytest.fixture(scope="module")
def images():
    """Two uint8 images, 72 x 96 and 100 x 80 (H x W)."""
    from fsnet_testing import random_images

    # Different sizes and aspect ratios, so crop offsets and scales differ between A and B.
    a, _ = random_images(96, seed=1, height=72)
    _, b = random_images(80, seed=2, height=100)
    return a, b

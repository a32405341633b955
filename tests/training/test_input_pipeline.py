"""Batches from grain's worker processes arrive in shared memory: the consumer unlinks each one
as it takes it, so a run leaves nothing for the resource tracker to warn about at exit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fsnet_jax.training.input_pipeline import _unlinked

shared_memory_array = pytest.importorskip("grain._src.python.ipc.shared_memory_array")


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm to look in")
def test_worker_arrays_are_unlinked_when_taken_and_stay_readable():
    made = shared_memory_array.SharedMemoryArray((3, 4), np.float32)  # the worker's side
    made[:] = np.arange(12, dtype=np.float32).reshape(3, 4)
    meta = made.metadata
    got = shared_memory_array.open_from_shm(meta)  # what the consumer receives
    assert Path("/dev/shm", meta.name).exists()
    out = _unlinked(got)
    assert not Path("/dev/shm", meta.name).exists()
    assert type(out) is np.ndarray
    np.testing.assert_array_equal(out, np.arange(12).reshape(3, 4))
    del got, out, made  # closing the mapping later does not unlink twice
    plain = np.ones(3)
    assert _unlinked(plain) is plain

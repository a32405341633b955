"""Host-kernel calls spanning several of the CPU scorer's chunks
(`runtime.host_scoring.HOST_KERNEL_HYPOTHESES`) change no bit of the messages the heads receive.

(The update on tiles of query rows, `FSNet.head`'s `update_rows`, runs in every host-path scorer
test: tests/test_scoring.py's test_host_kernel_matches_pure_jax pins it to the pure-JAX path,
tests/test_parity_official.py, with several tiles per hypothesis, to the official outputs.)
"""

from __future__ import annotations

import numpy as np
import pytest

from fsnet_jax.models.epipolar_attention import EpipolarContext
from fsnet_jax.models.fsnet import PairFeatures
from fsnet_jax.runtime import epipolar_kernel, host_scoring


def _context(rng: np.random.Generator, q: int, c: int, p: int = 0, h: int = 0) -> EpipolarContext:
    """Random queries [Q, C] and query_mlp [Q, 2C]; with p, h also scores [Q, P, H] (spread so
    that some softmax weights underflow) and values [P, C]."""
    scores = (rng.normal(size=(q, p, h)) * 30.0).astype(np.float32) if p else None
    values = rng.normal(size=(p, c)).astype(np.float32) if p else None
    if values is not None:  # read-only, as the scorer's (views of JAX arrays)
        values.setflags(write=False)
    return EpipolarContext(rng.normal(size=(q, c)).astype(np.float32), None, None, values,
                           scores, rng.normal(size=(q, 2 * c)).astype(np.float32))


@pytest.mark.skipif(not epipolar_kernel.available(), reason="numba is not installed")
def test_host_kernel_calls_over_several_chunks_change_no_bit(monkeypatch):
    map_hw, q, c, h, d = (6, 6), 5, 8, 2, 4
    rng = np.random.default_rng(1)
    pair = PairFeatures(None, None, *(_context(rng, q, c, map_hw[0] * map_hw[1], h)
                                      for _ in range(2)))
    chunks = [2, 2, 2, 1]  # hypotheses per chunk, as FSNetScorer pads them
    first = [int(x) for x in np.cumsum([0, *chunks[:-1]])]
    samples = {i: [rng.uniform(-3, 9, (n, q, d, 2)).astype(np.float32) for _ in range(2)]
               + [np.ones(n, bool)] for i, n in zip(first, chunks, strict=True)}
    # The scorer's jitted parts replaced by stand-ins: a chunk (here its first hypothesis'
    # index) -> its positions, and a head that returns the messages it is given.
    def run():
        return host_scoring.score_chunks_host(
            lambda chunk: samples[chunk],
            lambda slim, msg_a, msg_b, finite: (np.asarray(msg_a), np.asarray(msg_b)),
            pair, first, 2, map_hw[0], range(len(chunks)))

    together = run()  # one kernel call for the 7 hypotheses
    monkeypatch.setattr(host_scoring, "HOST_KERNEL_HYPOTHESES", 2)
    alone = run()  # a call per chunk
    for (a0, a1), (b0, b1), n in zip(together, alone, chunks, strict=True):
        assert a0.shape == (n, q, c)
        np.testing.assert_array_equal(a0, b0)
        np.testing.assert_array_equal(a1, b1)


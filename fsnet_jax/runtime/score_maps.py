"""Per-pair score maps of epipolar attention on the host (numba): S[query, position, head].

What `models.epipolar_attention.make_context` computes with an einsum, for the host path of
`FSNetScorer` (the attention kernel, `runtime.epipolar_kernel`, reads these maps).
"""

from __future__ import annotations

import numpy as np

from fsnet_jax.runtime.simd import numba

if numba is not None:
    from fsnet_jax.runtime.simd import (
        _MAP_BLOCK_POSITIONS,
        _MAP_BLOCK_QUERIES,
        _score_rows_1x1,
        _score_rows_4x2,
    )

# Only contraction into FMAs: no reassociation, so sums keep their order.
_FLAGS = dict(fastmath={"contract"}, error_model="numpy", cache=True, nogil=True)


def _score_maps_kernel(qs, keys_t, out):  # pragma: no cover
    # qs [Q, H, Dh] scaled queries, keys_t [H, Dh, P] -> out [Q, P, H] = sum_d qs[q, h, d] *
    # keys_t[h, d, p], d ascending. Per query, the H rows over P are accumulated in a scratch
    # [H, P] (long loops over P vectorise) and transposed into the [P, H] slab the attention
    # kernel reads: XLA's einsum to this layout spent most of its time in a transpose.
    nq, nh, hd = qs.shape
    npos = keys_t.shape[2]
    for q in numba.prange(nq):
        buf = np.empty((nh, npos), np.float32)
        for h in range(nh):
            row = buf[h]
            for p in range(npos):
                row[p] = 0.0
            for d in range(hd):
                c = qs[q, h, d]
                kd = keys_t[h, d]
                for p in range(npos):
                    row[p] += c * kd[p]
        slab = out[q]
        for p in range(npos):
            for h in range(nh):
                slab[p, h] = buf[h, p]


# Query blocks of the official 8 x 16 score maps: a block's queries reuse each tile of keys
# (128 KB, _MAP_TILE positions) from the L2 cache instead of streaming all 2 MB per query.
_MAP_QUERIES = 8
_MAP_TILE = 256


def _score_maps_8x16_kernel(qs_t, keys_p, out):  # pragma: no cover
    # qs_t [Q, 16, 8] scaled queries (head dims x heads), keys_p [P, 16, 8] -> out [Q, P, 8]:
    # the same sums as _score_maps_kernel (d ascending from 0, one FMA each), written straight
    # into the [P, H] slabs with the heads as vector lanes: no transpose.
    nq, npos = qs_t.shape[0], keys_p.shape[0]
    for block in numba.prange((nq + _MAP_QUERIES - 1) // _MAP_QUERIES):
        q0 = block * _MAP_QUERIES
        for p0 in range(0, npos, _MAP_TILE):
            p1 = min(p0 + _MAP_TILE, npos)
            q1 = min(q0 + _MAP_QUERIES, nq)
            groups = (p1 - p0) // _MAP_BLOCK_POSITIONS
            whole = p0 + groups * _MAP_BLOCK_POSITIONS
            blocks_end = q0 + (q1 - q0) // _MAP_BLOCK_QUERIES * _MAP_BLOCK_QUERIES
            for q in range(q0, blocks_end, _MAP_BLOCK_QUERIES):
                _score_rows_4x2(qs_t[q:q + _MAP_BLOCK_QUERIES], keys_p,
                                out[q:q + _MAP_BLOCK_QUERIES], p0, groups)
            # The positions after the last whole group, and the queries after the last whole block,
            # one query at a time.
            for q in range(q0, q1):
                first = whole if q < blocks_end else p0
                _score_rows_1x1(qs_t[q:q + 1], keys_p, out[q:q + 1], first, p1 - first)


_compiled_maps = (numba.njit(parallel=True, **_FLAGS)(_score_maps_kernel)
                  if numba is not None else None)
_compiled_maps_8x16 = (numba.njit(parallel=True, **_FLAGS)(_score_maps_8x16_kernel)
                       if numba is not None else None)


def score_maps_cpu(q: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Per-pair score maps S[query, position, head] = q_h . k_h(position) / sqrt(head_dim).

    What `epipolar_attention.make_context` computes with an einsum, on the host: XLA's CPU
    einsum to this layout spends most of its time in a transpose (the pair's encode is 1.21x
    faster this way, BENCHMARKS.md); the same numbers up to float32 summation order. The
    official 8 heads x 16 channels have their own kernel (2.3x, the same bits).

    Args:
      q: [Q, H, Dh] float32 projected queries.
      keys: [P, H, Dh] float32 projected keys of the sampled map.
    Returns:
      [Q, P, H] float32.
    """
    q, keys = np.asarray(q, np.float32), np.asarray(keys, np.float32)
    if q.ndim != 3 or keys.ndim != 3 or q.shape[1:] != keys.shape[1:]:
        raise ValueError(f"bad score-map inputs: q {q.shape}, keys {keys.shape}")
    # The same scaling as make_context: a float32 product before the sum.
    scale = np.float32(1.0) / np.sqrt(np.float32(q.shape[-1]))
    out = np.empty((q.shape[0], keys.shape[0], q.shape[1]), np.float32)
    if q.shape[1:] == (8, 16):
        _compiled_maps_8x16(np.ascontiguousarray((q * scale).transpose(0, 2, 1)),
                            np.ascontiguousarray(keys.transpose(0, 2, 1)), out)
    else:
        _compiled_maps(np.ascontiguousarray(q * scale),
                       np.ascontiguousarray(keys.transpose(1, 2, 0)), out)
    return out

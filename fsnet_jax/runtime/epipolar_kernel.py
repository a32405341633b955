"""A fused CPU kernel for the per-hypothesis part of epipolar attention (numba).

XLA's CPU backend lowers gathers to scalar loops (about 1 ns per gathered float here), and the
value gather alone is Q x 4D x C = 23.6M floats per hypothesis and direction at the official size.
This kernel does, for each query: the bilinear taps of its D sampling positions (as
`epipolar_sampling.bilinear_taps`), logits from the score map's taps, the softmax over the D
samples, and the softmax- and bilinear-weighted sum of value rows, without materialising any
[Q, 4D, C] volume, in parallel over (direction, query) with the hypotheses innermost. It
computes what `epipolar_attention.attend` computes (the pure-JAX path used on accelerators and
for gradients); `tests/models/test_fsnet.py` pins the two together.
"""

from __future__ import annotations

import concurrent.futures

import numpy as np

from fsnet_jax.runtime.simd import numba

if numba is not None:
    from fsnet_jax.runtime.simd import _add_scaled_16, _count_trailing_zeros, _tap_logits_8


# float32 exp(y) for y <= 0 as Cephes' expf (range reduction by ln 2 in two parts, a degree-5
# polynomial, 2^n from the exponent bits): within 4 ulp of libm's (tests/models/test_fsnet.py). A
# loop of these vectorises where a loop of np.exp calls (libm's expf, one call per element) does
# not: that was a third of the kernel's time. Arguments below -60 give exactly 0: e^-60 is 1e-26 of
# the softmax's largest term (which is 1), so it cannot change a float32 sum, and the products of
# such weights with the values would otherwise be denormals, which cost the CPU 100 cycles each.
_EXP_LO = np.float32(-60.0)
_LOG2E = np.float32(1.44269504088896341)
_LN2_HI = np.float32(0.693359375)
_LN2_LO = np.float32(-2.12194440e-4)
_EXP_POLY = tuple(np.float32(c) for c in (
    1.9875691500e-4, 1.3981999507e-3, 8.3334519073e-3, 4.1665795894e-2, 1.6666665459e-1,
    5.0000001201e-1))


def _exp_nonpositive(x, bits):  # pragma: no cover
    # x [n] float32 <= 0 -> exp(x), in place (one array, so that LLVM sees no aliasing and
    # vectorises); bits [n] int32 scratch (its float32 view holds the 2^k factors).
    one = np.float32(1.0)
    half = np.float32(0.5)
    c5, c4, c3, c2, c1, c0 = _EXP_POLY
    for i in range(x.shape[0]):
        v = max(x[i], _EXP_LO)
        k = np.floor(v * _LOG2E + half)
        r = (v - k * _LN2_HI) - k * _LN2_LO
        p = c5 * r + c4
        p = p * r + c3
        p = p * r + c2
        p = p * r + c1
        p = p * r + c0
        x[i] = (p * r) * r + r + one
        bits[i] = ((np.int32(k) + np.int32(127)) << np.int32(23)) if v > _EXP_LO else np.int32(0)
    scale = bits.view(np.float32)
    for i in range(x.shape[0]):
        x[i] *= scale[i]


def _taps(pos, tidx, tw, map_h, map_w):  # pragma: no cover
    # Bilinear taps (align_corners=True, zero padding) of pos [D, 2] into tidx, tw [D, 4], as
    # `epipolar_sampling.bilinear_taps` computes them, with grid_sample's [-2, 2] clamp.
    one = np.float32(1.0)
    x_lo, x_hi = np.float32(-(map_w - 1) / 2.0), np.float32(1.5 * (map_w - 1))
    y_lo, y_hi = np.float32(-(map_h - 1) / 2.0), np.float32(1.5 * (map_h - 1))
    for d in range(pos.shape[0]):
        x = pos[d, 0]
        y = pos[d, 1]
        if x != x:
            x = np.float32(-map_w)
        if y != y:
            y = np.float32(-map_h)
        x = min(max(x, x_lo), x_hi)
        y = min(max(y, y_lo), y_hi)
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = x - x0
        fy = y - y0
        x0i = int(x0)
        y0i = int(y0)
        t = 0
        for oy in range(2):
            wy = fy if oy == 1 else one - fy
            yi = y0i + oy
            for ox in range(2):
                wx = fx if ox == 1 else one - fx
                xi = x0i + ox
                if xi >= 0 and xi < map_w and yi >= 0 and yi < map_h:
                    tidx[d, t] = yi * map_w + xi
                    tw[d, t] = wx * wy
                else:
                    tidx[d, t] = 0
                    tw[d, t] = 0.0
                t += 1


def _attend_tile(slab, values, pos, out, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits, map_h,
                 map_w, nh, hd, official):  # pragma: no cover
    # One query q, hypotheses b0 .. b0 + nbt - 1: slab [P, H] the query's score map, values
    # [P, C], pos [B, Q, D, 2], out [B, Q, C]; nh = H heads of hd = C / H channels each
    # (official: nh = 8 and hd = 16, whose logits and value updates are vector FMAs). Scratch:
    # tidx, tw [BT, D, 4]; lbuf and bits [D * BT * H] (the logits of the tile, [D, nbt, H] in
    # their first D * nbt * H entries); mx, ssum [BT * H].
    # The softmax runs over the tile's (hypothesis, head) columns at once: per sample d a
    # contiguous row of nbt * H logits (128 at the official size), long unit-stride loops that
    # vectorise, where per hypothesis the loops over its 8 heads did not. Each column's
    # reductions over the D samples keep their order (d ascending): the same numbers.
    nd = pos.shape[2]
    w = nbt * nh
    flat = lbuf[:nd * w]
    lg = flat.reshape((nd, nbt, nh))
    rows = flat.reshape((nd, w))
    for b in range(nbt):
        bt_idx = tidx[b]
        bt_w = tw[b]
        _taps_jit(pos[b0 + b, q], bt_idx, bt_w, map_h, map_w)
        # Branch-free: a tap off the map (weight 0, row 0) adds 0 * a finite score, +-0, to a
        # sum that starts at +0 and so is never -0: the same bits as skipping it (1.1x).
        for d in range(nd):
            lrow = lg[d, b]
            r0 = bt_idx[d, 0]
            r1 = bt_idx[d, 1]
            r2 = bt_idx[d, 2]
            r3 = bt_idx[d, 3]
            w0 = bt_w[d, 0]
            w1 = bt_w[d, 1]
            w2 = bt_w[d, 2]
            w3 = bt_w[d, 3]
            if official:
                _tap_logits_8(slab, r0, r1, r2, r3, w0, w1, w2, w3, flat, (d * nbt + b) * 8)
            else:
                for h in range(nh):
                    acc = np.float32(0.0)
                    acc += w0 * slab[r0, h]
                    acc += w1 * slab[r1, h]
                    acc += w2 * slab[r2, h]
                    acc += w3 * slab[r3, h]
                    lrow[h] = acc
    for j in range(w):
        mx[j] = rows[0, j]
        ssum[j] = 0.0
    for d in range(1, nd):
        for j in range(w):
            mx[j] = max(mx[j], rows[d, j])
    for d in range(nd):
        for j in range(w):
            rows[d, j] = rows[d, j] - mx[j]
    _exp_jit(flat, bits[:nd * w])
    for d in range(nd):
        for j in range(w):
            ssum[j] += rows[d, j]
    for d in range(nd):
        for j in range(w):
            rows[d, j] /= ssum[j]
    for b in range(nbt):
        bt_idx = tidx[b]
        bt_w = tw[b]
        acc = out[b0 + b, q]
        for k in range(acc.shape[0]):
            acc[k] = 0.0
        # Most softmax weights are exactly 0 (on the fixture 27 of a query's 45 x 8 (sample,
        # head) weights are not, and 49 of its ~800 in-map (tap, head) products): a test per
        # (tap, head) was mostly mispredicted branches. A bit mask of a sample's nonzero heads,
        # visited bit by bit, skips them (1.4x the kernel,
        # BENCHMARKS.md, "CPU scoring speed against 3483a9b").
        # Each output channel still sums its terms in (sample, tap) order: the same bits.
        for d in range(nd):
            wgt = lg[d, b]
            for h0 in range(0, nh, 64):
                mask = np.uint64(0)
                for h in range(h0, min(h0 + 64, nh)):
                    mask |= np.uint64(wgt[h] != 0.0) << np.uint64(h - h0)
                if mask == np.uint64(0):
                    continue
                for t in range(4):
                    wt = bt_w[d, t]
                    if wt != 0.0:
                        r = bt_idx[d, t]
                        left = mask
                        while left != np.uint64(0):
                            h = h0 + _count_trailing_zeros(left)
                            left &= left - np.uint64(1)
                            c = wgt[h] * wt
                            if c != 0.0:
                                o = h * hd
                                if official:
                                    _add_scaled_16(acc, o, c, values, r)
                                else:
                                    for k in range(hd):
                                        acc[o + k] += c * values[r, o + k]


def _attend_official(slab, values, pos, out, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits, map_h,
                     map_w):  # pragma: no cover
    # The official model's 8 heads x 16 channels as constants (the tile inlined): the head and
    # channel loops then unroll into whole-vector operations (1.2x the kernel, BENCHMARKS.md).
    _attend_inline(slab, values, pos, out, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits, map_h,
                   map_w, 8, 16, True)


def _attend_any(slab, values, pos, out, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits, map_h,
                map_w):  # pragma: no cover
    nh = slab.shape[1]
    _attend_inline(slab, values, pos, out, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits, map_h,
                   map_w, nh, values.shape[1] // nh, False)


def _attend_dispatch(slab, values, pos, out, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits, map_h,
                     map_w):  # pragma: no cover
    if slab.shape[1] == 8 and values.shape[1] == 128:
        _attend_8x16(slab, values, pos, out, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits, map_h,
                     map_w)
    else:
        _attend_general(slab, values, pos, out, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits,
                        map_h, map_w)


# Hypotheses per softmax tile: the tile's logits and their exp scratch (45 x 16 x 8 floats each
# at the official size, 23 KB) stay in the L1/L2 cache beside the query's 128 KB score-map slab.
_B_TILE = 16


def _kernel(s0, v0, p0, s1, v1, p1, out0, out1, map_h, map_w):  # pragma: no cover
    # Both directions of a chunk of hypotheses in one parallel loop over (direction, query), the
    # hypotheses innermost: a query's [P, H] score-map slab (128 KB at the official size) then
    # stays in cache for all of them instead of being fetched again from memory per hypothesis,
    # and the scratch arrays are allocated once per query rather than once per (hypothesis, query).
    # Per direction: scores [Q, P, H], values [P, C], positions [B, Q, D, 2], out [B, Q, C].
    nb, nq, nd = p0.shape[0], p0.shape[1], p0.shape[2]
    nh = s0.shape[2]
    bt = max(1, min(nb, _B_TILE))  # no hypotheses: range() needs a step >= 1
    for job in numba.prange(2 * nq):
        first = job < nq
        q = job % nq
        tidx = np.empty((bt, nd, 4), np.int64)
        tw = np.empty((bt, nd, 4), np.float32)
        lbuf = np.empty(nd * bt * nh, np.float32)
        bits = np.empty(nd * bt * nh, np.int32)
        mx = np.empty(bt * nh, np.float32)
        ssum = np.empty(bt * nh, np.float32)
        for b0 in range(0, nb, bt):
            nbt = min(bt, nb - b0)
            if first:
                _attend_query(s0[q], v0, p0, out0, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits,
                              map_h, map_w)
            else:
                _attend_query(s1[q], v1, p1, out1, q, b0, nbt, tidx, tw, lbuf, mx, ssum, bits,
                              map_h, map_w)


# Only contraction into FMAs: no reassociation, so sums keep their order.
_FLAGS = dict(fastmath={"contract"}, error_model="numpy", cache=True, nogil=True)
# numba compiles lazily, on the first call.
_exp_jit = numba.njit(**_FLAGS)(_exp_nonpositive) if numba is not None else None
_taps_jit = numba.njit(**_FLAGS)(_taps) if numba is not None else None
_attend_inline = numba.njit(inline="always", **_FLAGS)(_attend_tile) if numba is not None else None
_attend_8x16 = numba.njit(**_FLAGS)(_attend_official) if numba is not None else None
_attend_general = numba.njit(**_FLAGS)(_attend_any) if numba is not None else None
_attend_query = numba.njit(**_FLAGS)(_attend_dispatch) if numba is not None else None
# The parallel entry points, compiled on their first call too.
_compiled = numba.njit(parallel=True, **_FLAGS)(_kernel) if numba is not None else None


def available() -> bool:
    """Whether the kernel can run (numba importable)."""
    return numba is not None


def epipolar_attend_cpu(ab: tuple[np.ndarray, ...], ba: tuple[np.ndarray, ...],
                        map_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Host implementation of epipolar attention, both directions of a batch of hypotheses.

    Args:
      ab, ba: one tuple per direction of (scores [Q, P, H] float32 score maps, values [P, C]
        float32 projected values, positions [B, Q, D, 2] float32 sampling positions in the
        sampled map, feature-map pixels).
      map_hw: (H, W) of the sampled maps, P = H * W.
    Returns:
      (messages_ab, messages_ba), [B, Q, C] float32 each (heads concatenated).
    """
    return _run_kernel(*_kernel_arguments(ab, ba, map_hw))


def epipolar_attend_cpu_in(executor: concurrent.futures.Executor, ab: tuple[np.ndarray, ...],
                           ba: tuple[np.ndarray, ...], map_hw: tuple[int, int]
                           ) -> concurrent.futures.Future:
    """`epipolar_attend_cpu` run by `executor`, so that the calling thread can do other work.

    The inputs are checked and the outputs allocated on the calling thread, so that the
    [B, Q, C] outputs come from its malloc arena (for Python's main thread the main one, which
    `cpu_memory.keep_freed_memory_mapped` keeps mapped), whichever arena the worker has.

    Returns:
      A future of (messages_ab, messages_ba), as `epipolar_attend_cpu` returns them.
    """
    return executor.submit(_run_kernel, *_kernel_arguments(ab, ba, map_hw))


def _kernel_arguments(ab: tuple[np.ndarray, ...], ba: tuple[np.ndarray, ...],
                      map_hw: tuple[int, int]) -> tuple[list, list, int, int]:
    args, outs = [], []
    for scores, values, pos in (ab, ba):
        # The compiled code does no bounds checks: shapes that disagree would read out of bounds.
        if (scores.ndim != 3 or values.ndim != 2 or pos.ndim != 4 or pos.shape[-1] != 2
                or scores.shape[1] != map_hw[0] * map_hw[1] or values.shape[0] != scores.shape[1]
                or scores.shape[0] != pos.shape[1] or scores.shape[2] < 1
                or values.shape[1] % scores.shape[2] or pos.shape[2] < 1):
            raise ValueError(f"bad kernel inputs: scores {scores.shape} (expected [Q, P, H]), "
                             f"values {values.shape} ([P, H * head_dim]), positions {pos.shape} "
                             f"([B, Q, D >= 1, 2]), map {map_hw} (P = H * W)")
        args += [np.ascontiguousarray(scores, np.float32), np.ascontiguousarray(values, np.float32),
                 np.ascontiguousarray(pos, np.float32)]
        outs.append(np.empty((pos.shape[0], pos.shape[1], values.shape[1]), np.float32))
    if args[2].shape != args[5].shape:
        raise ValueError("both directions must have the same number of hypotheses and queries")
    return args, outs, int(map_hw[0]), int(map_hw[1])


def _run_kernel(args: list, outs: list, map_h: int, map_w: int
                ) -> tuple[np.ndarray, np.ndarray]:
    _compiled(*args, *outs, map_h, map_w)
    return outs[0], outs[1]

"""A fused CPU kernel for the per-hypothesis part of epipolar attention.

XLA's CPU backend lowers gathers to scalar loops (about 1 ns per gathered float here), and the
value gather alone is Q x 4D x C = 23.6M floats per hypothesis and direction at the official size.
This kernel does, for each query: the bilinear taps of its D sampling positions (as
`epipolar_sampling.bilinear_taps`), logits from the score map's taps, the softmax over the D
samples, and the softmax- and bilinear-weighted sum of value rows, without materialising any
[Q, 4D, C] volume, in parallel over (direction, query) with the hypotheses innermost. It
computes what `epipolar_attention.attend` computes (the pure-JAX path used on accelerators and
for gradients); `tests/test_model.py` pins the two together.
"""

from __future__ import annotations

import concurrent.futures

import numpy as np

try:
    import numba
    from llvmlite import ir
    from numba.core import cgutils
    from numba.extending import intrinsic
except ImportError:  # pragma: no cover - numba is a dependency; keep the module importable
    numba = None


# Vector primitives for the kernel's hot loops, as numba intrinsics that emit LLVM vector IR:
# LLVM leaves loops of 8 or 16 float32 iterations scalar (too short for its vectoriser), and numba
# has no SIMD types. Each lane computes what the scalar loop computed, one multiply-add per step as
# its contracted FMAs, so the results are the same bits (tests/test_epipolar_cpu_kernel.py pins
# the 8-head path to the general one). Written for the official 8 heads x 16 channels.
if numba is not None:  # pragma: no cover - compiled into the kernel
    _V8 = ir.VectorType(ir.FloatType(), 8)
    _I64 = ir.IntType(64)

    def _float32_array(ty, ndim: int) -> bool:
        return (isinstance(ty, numba.types.Array) and ty.ndim == ndim and ty.layout == "C"
                and ty.dtype == numba.types.float32)

    def _fma8(builder, a, b, c):
        # llvm.fmuladd, as numba's contracted `acc += a * b` is: fused where the CPU has FMA.
        fn = builder.module.declare_intrinsic("llvm.fmuladd.v8f32",
                                              fnty=ir.FunctionType(_V8, [_V8] * 3))
        return builder.call(fn, [a, b, c])

    def _splat8(builder, x):
        undef = ir.Constant(_V8, ir.Undefined)
        lane0 = builder.insert_element(undef, x, ir.Constant(ir.IntType(32), 0))
        return builder.shuffle_vector(lane0, undef,
                                      ir.Constant(ir.VectorType(ir.IntType(32), 8), [0] * 8))

    def _element_pointer(context, builder, aryty, ary, row, col):
        # float* to ary[row, col] of a C-contiguous 2-D float32 array (int64 row and column).
        arr = context.make_array(aryty)(context, builder, ary)
        row_bytes = builder.mul(row, builder.extract_value(arr.strides, 0))
        start = builder.gep(builder.bitcast(arr.data, ir.IntType(8).as_pointer()), [row_bytes])
        return builder.gep(builder.bitcast(start, ir.FloatType().as_pointer()), [col])

    def _as_vector(builder, pointer):
        return builder.bitcast(pointer, _V8.as_pointer())

    def _arg(context, builder, signature, args, k, ty):
        # Argument k of an intrinsic's call, cast to the numba type ty.
        return context.cast(builder, args[k], signature.args[k], ty)

    def _data(context, builder, signature, args, k):
        # float* to the first element of array argument k.
        return context.make_array(signature.args[k])(context, builder, args[k]).data

    @intrinsic
    def _count_trailing_zeros(typingctx, x):
        # x: uint64, nonzero -> the index of its lowest set bit (LLVM's cttz: one instruction).
        sig = numba.types.int64(numba.types.uint64)

        def codegen(context, builder, signature, args):
            fn = builder.module.declare_intrinsic("llvm.cttz", [_I64, ir.IntType(1)])
            return builder.call(fn, [args[0], ir.Constant(ir.IntType(1), 1)])

        return sig, codegen

    @intrinsic
    def _tap_logits_8(typingctx, slab, r0, r1, r2, r3, w0, w1, w2, w3, out, offset):
        # out[offset:offset + 8] = (((0 + w0 slab[r0]) + w1 slab[r1]) + w2 slab[r2]) + w3 slab[r3]
        # over a row of 8 heads: 4 vector FMAs. slab [P, 8], out 1-D, both float32.
        if not (_float32_array(slab, 2) and _float32_array(out, 1)):
            return None
        sig = numba.types.void(slab, r0, r1, r2, r3, w0, w1, w2, w3, out, offset)

        def codegen(context, builder, signature, args):
            def arg(k, ty):
                return _arg(context, builder, signature, args, k, ty)

            acc = ir.Constant(_V8, [0.0] * 8)
            for k in range(4):
                row = _element_pointer(context, builder, signature.args[0], args[0],
                                       arg(1 + k, numba.types.int64), ir.Constant(_I64, 0))
                acc = _fma8(builder, _splat8(builder, arg(5 + k, numba.types.float32)),
                            builder.load(_as_vector(builder, row), align=4), acc)
            target = builder.gep(_data(context, builder, signature, args, 9),
                                 [arg(10, numba.types.int64)])
            builder.store(acc, _as_vector(builder, target), align=4)
            return context.get_dummy_value()

        return sig, codegen

    @intrinsic
    def _add_scaled_16(typingctx, acc, offset, c, values, row):
        # acc[offset:offset + 16] += c * values[row, offset:offset + 16]: 2 vector FMAs.
        # acc 1-D, values [P, C], both float32.
        if not (_float32_array(acc, 1) and _float32_array(values, 2)):
            return None
        sig = numba.types.void(acc, offset, c, values, row)

        def codegen(context, builder, signature, args):
            def arg(k, ty):
                return _arg(context, builder, signature, args, k, ty)

            off = arg(1, numba.types.int64)
            scale = _splat8(builder, arg(2, numba.types.float32))
            src = _element_pointer(context, builder, signature.args[3], args[3],
                                   arg(4, numba.types.int64), off)
            dest = builder.gep(_data(context, builder, signature, args, 0), [off])
            for half in (0, 8):
                step = [ir.Constant(_I64, half)]
                vals = builder.load(_as_vector(builder, builder.gep(src, step)), align=4)
                target = _as_vector(builder, builder.gep(dest, step))
                builder.store(_fma8(builder, scale, vals, builder.load(target, align=4)),
                              target, align=4)
            return context.get_dummy_value()

        return sig, codegen

    def _score_rows_block(n_queries: int, n_positions: int):
        """An intrinsic (qs_t, keys, out, start, groups): out[i, p] = sum over d = 0..15
        (ascending, from 0: one FMA chain per output, the general kernel's order) of
        qs_t[i, d] * keys[p, d], each a row of 8 heads, for the n_queries queries i and the
        n_positions * groups positions p from start. qs_t [n_queries, 16, 8], keys [P, 16, 8],
        out [n_queries, P, 8], float32 (C-contiguous slices of the kernel's arrays). Each
        position's 16 key vectors are loaded once for all the queries, and n_queries *
        n_positions accumulators are in flight, so the FMAs do not wait on one chain and no
        query's 16 vectors need to stay in the 16 ymm registers."""

        @intrinsic
        def score_rows(typingctx, qs_t, keys, out, start, groups):
            if not (_float32_array(qs_t, 3) and _float32_array(keys, 3)
                    and _float32_array(out, 3)):
                return None
            sig = numba.types.void(qs_t, keys, out, start, groups)

            def codegen(context, builder, signature, args):
                q_rows, key_rows = (_as_vector(builder, _data(context, builder, signature, args,
                                                              k)) for k in (0, 1))
                out_arr = context.make_array(signature.args[2])(context, builder, args[2])
                # Vectors (of 8 heads) per query in out: P positions.
                npos = builder.extract_value(out_arr.shape, 1)
                out_rows = _as_vector(builder, out_arr.data)
                first, count = (_arg(context, builder, signature, args, k, numba.types.int64)
                                for k in (3, 4))
                with cgutils.for_range(builder, count) as loop:
                    p = builder.add(first, builder.mul(loop.index, ir.Constant(_I64, n_positions)))
                    accs = [[ir.Constant(_V8, [0.0] * 8) for _ in range(n_positions)]
                            for _ in range(n_queries)]
                    for d in range(16):
                        qv = [builder.load(builder.gep(q_rows, [ir.Constant(_I64, 16 * i + d)]),
                                           align=4) for i in range(n_queries)]
                        for j in range(n_positions):
                            row = builder.add(builder.mul(builder.add(p, ir.Constant(_I64, j)),
                                                          ir.Constant(_I64, 16)),
                                              ir.Constant(_I64, d))
                            key = builder.load(builder.gep(key_rows, [row]), align=4)
                            for i in range(n_queries):
                                accs[i][j] = _fma8(builder, qv[i], key, accs[i][j])
                    for i in range(n_queries):
                        base = builder.mul(ir.Constant(_I64, i), npos)
                        for j in range(n_positions):
                            at = builder.add(base, builder.add(p, ir.Constant(_I64, j)))
                            builder.store(accs[i][j], builder.gep(out_rows, [at]), align=4)
                return context.get_dummy_value()

            return sig, codegen

        return score_rows

    # 4 queries x 2 positions: the score maps 1.37-1.44x faster than one query at a time
    # (paired medians, 15 rounds; 2 x 4: 1.30-1.34x, 3 x 4: 1.27x, 2 x 6: 1.13x, 8 x 1: 1.17x,
    # 8 x 2 and 1 x 8 slower: BENCHMARKS.md, "CPU scoring speed against 3483a9b").
    _MAP_BLOCK_QUERIES, _MAP_BLOCK_POSITIONS = 4, 2
    _score_rows_4x2 = _score_rows_block(_MAP_BLOCK_QUERIES, _MAP_BLOCK_POSITIONS)
    # The rest of a tile: one query, one position at a time.
    _score_rows_1x1 = _score_rows_block(1, 1)


# float32 exp(y) for y <= 0 as Cephes' expf (range reduction by ln 2 in two parts, a degree-5
# polynomial, 2^n from the exponent bits): within 4 ulp of libm's (tests/test_model.py). A loop of
# these vectorises where a loop of np.exp calls (libm's expf, one call per element) does not: that
# was a third of the kernel's time. Arguments below -60 give exactly 0: e^-60 is 1e-26 of the
# softmax's largest term (which is 1), so it cannot change a float32 sum, and the products of such
# weights with the values would otherwise be denormals, which cost the CPU 100 cycles each.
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

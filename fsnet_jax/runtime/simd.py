"""Vector primitives for the CPU kernels' hot loops: numba intrinsics that emit LLVM vector IR.

Used by the epipolar attention kernel (`runtime.epipolar_kernel`) and the score maps
(`runtime.score_maps`). Without numba (a dependency, but the modules stay importable) `numba` is
None and nothing here is defined.
"""

from __future__ import annotations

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
# its contracted FMAs, so the results are the same bits (tests/runtime/test_epipolar_kernel.py pins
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

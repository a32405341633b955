"""The per-hypothesis head (epipolar update + pose regressor) on the CPU, piece by piece.

    export PYTHONPATH=$PWD NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \\
        XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
    taskset -c 0 nice -n 5 python benchmarks/head_profile.py [--chunk-sizes 16 32] \\
        [--repeats 7] [--out benchmarks/results/head_profile_COMMIT.json]

About 2 minutes on one core. On the fixture pair and checkpoint (official configuration) it
computes one chunk's real head inputs (the host kernel's messages) and times, jitted, best of
--repeats: the whole head as `FSNetScorer` runs it; the epipolar update cut after each step
(merge, norm1, mlp_0 + ReLU, mlp_2, norm2 + residual; both directions); the regressor cut after
each residual block and its MLP heads; and each of the regressor's convolutions alone, as XLA's
convolution, as one patch-matrix product (`layers.conv_as_patch_matmul`) and, for the 3x3
stride-1 ones, as Winograd's F(4, 3) (`layers.conv3x3_winograd_rows`, which the scorer uses in
the extractor only), alternated. Every
piece is reported with its multiply-adds (analytic), ms per hypothesis and achieved GFLOP/s.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import score_speed  # noqa: E402
from encode_floor import best_time, conv_macs, emit, scorer_jit, time_conv, traced_convs  # noqa: E402

from fsnet_jax.models.error_regressor import PreActBlock  # noqa: E402
from fsnet_jax.models.fsnet import FSNet  # noqa: E402
from fsnet_jax.runtime import epipolar_kernel, host_scoring  # noqa: E402


def head_inputs(scorer, pair, fundamentals: np.ndarray, geo):
    """The head's inputs for one chunk, as `FSNetScorer` makes them."""
    in_b, in_a, finite = scorer._samples(scorer.variables, jnp.asarray(fundamentals), geo)
    return (host_scoring.without_score_maps(pair), *epipolar_kernel.epipolar_attend_cpu(
        *host_scoring.host_kernel_inputs(pair, np.asarray(in_b), np.asarray(in_a),
                                         scorer.model.map_size)), finite)


def update_steps(model: FSNet):
    """Jitted functions (variables, pair, msg_a, msg_b) -> the update cut after each step."""

    def cut(step: int):
        def f(m: FSNet, pair, msg_a, msg_b):
            epi = m.layers[-1]
            outs = []
            for ctx, msg in ((pair.ctx_ab, msg_a), (pair.ctx_ba, msg_b)):
                y = epi.merge(msg)
                if step >= 2:
                    y = epi.norm1(y)
                if step >= 3:
                    y = jax.nn.relu(epi.mlp_0(None, y, x_part=ctx.query_mlp[None]))
                if step >= 4:
                    y = epi.mlp_2(y)
                if step >= 5:
                    y = ctx.queries[None] + epi.norm2(y)
                outs.append(y)
            return outs
        return scorer_jit(lambda v, p, a, b: model.apply(v, p, a, b, method=f))

    return {name: cut(i + 1) for i, name in
            enumerate(("merge", "+ norm1", "+ mlp_0 + relu", "+ mlp_2", "+ norm2 + residual"))}


def regressor_steps(model: FSNet, variables: dict):
    """Jitted functions (variables, feat_a, feat_b) -> the regressor cut after each block."""
    eps = model.batch_norm_eps
    widths = (64, 128, 256, model.regressor_dim)

    def block_vars(v: dict, i: int) -> dict:
        return {k: v[k]["rel_err"][f"resblock{i + 1}"] for k in ("params", "batch_stats")}

    def cut(blocks: int):
        def f(v, fa, fb):
            if blocks == 5:
                return model.apply(v, jnp.concatenate([fa, fb]), method=lambda m, x: m.rel_err(x))
            x = jnp.concatenate([fa, fb], axis=0)
            for i in range(blocks):
                x = PreActBlock(widths[i], 2, eps).apply(block_vars(v, i), x)
            return x
        return scorer_jit(f)

    return {name: cut(i + 1) for i, name in
            enumerate(("resblock1", "+ resblock2", "+ resblock3", "+ resblock4", "+ heads"))}


def profile(chunk: int, scorer, pair, pool, geo, repeats: int) -> dict:
    model, v = scorer.model, scorer.variables
    slim, msg_a, msg_b, finite = head_inputs(scorer, pair, pool[:chunk], geo)
    cfg = scorer.config
    q, c = msg_a.shape[1], cfg.d_model
    out = {"chunk": chunk}

    t = best_time({"head": lambda: scorer._head(v, slim, msg_a, msg_b, finite)}, repeats)
    update_macs = 2 * chunk * q * (c * c + c * 2 * c + 2 * c * c)
    fa, fb = model.apply(v, slim, msg_a, msg_b, method=FSNet.epipolar_outputs)
    both = jnp.concatenate([fa, fb])
    convs = traced_convs(lambda: model.apply(v, both, method=lambda m, x: m.rel_err(x)))
    reg_macs = sum(conv_macs(x) for x in convs) + chunk * 2 * (2 * cfg.regressor_dim ** 2
                                                               + cfg.regressor_dim)
    out["head"] = {"ms_per_hypothesis": round(1e3 * t["head"] / chunk, 3),
                   "gflop_per_hypothesis": round(2e-9 * (update_macs + reg_macs) / chunk, 4),
                   "gflops": round(2e-9 * (update_macs + reg_macs) / t["head"], 1)}

    steps = update_steps(model)
    t = best_time({k: (lambda f=f: f(v, slim, msg_a, msg_b)) for k, f in steps.items()}, repeats)
    step_macs = [c * c, 0, c * 2 * c, 2 * c * c, 0]
    rows, prev, macs = [], 0.0, 0
    for (name, sec), m in zip(t.items(), step_macs, strict=True):
        macs = 2 * chunk * q * m
        rows.append({"step": name, "cumulative_ms_per_hypothesis": round(1e3 * sec / chunk, 3),
                     "step_ms_per_hypothesis": round(1e3 * (sec - prev) / chunk, 3),
                     "step_gflop_per_hypothesis": round(2e-9 * macs / chunk, 4)})
        prev = sec
    out["update"] = rows

    steps = regressor_steps(model, v)
    t = best_time({k: (lambda f=f: f(v, fa, fb)) for k, f in steps.items()}, repeats)
    rows, prev = [], 0.0
    for name, sec in t.items():
        rows.append({"step": name, "cumulative_ms_per_hypothesis": round(1e3 * sec / chunk, 3),
                     "step_ms_per_hypothesis": round(1e3 * (sec - prev) / chunk, 3)})
        prev = sec
    out["regressor"] = rows

    rng = np.random.default_rng(0)
    rows = []
    for cv in convs:
        t = time_conv(cv, rng, repeats)
        m = conv_macs(cv)
        rows.append({"conv": cv["name"], "x": list(cv["x"]), "k": cv["k"],
                     "stride": cv["stride"], "cout": cv["cout"],
                     "gflop_per_hypothesis": round(2e-9 * m / chunk, 4),
                     "ms_per_hypothesis": {k: round(1e3 * s / chunk, 3) for k, s in t.items()},
                     "gflops": {k: round(2e-9 * m / s, 1) for k, s in t.items()}})
    out["regressor_convs"] = rows
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--chunk-sizes", type=int, nargs="+", default=[16])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out")
    args = parser.parse_args()
    _, scorer, _, img_a, img_b, geo, pool = score_speed._setup(
        str(score_speed.FIXTURE / "fsnet_random_weights.pth"), "float32", "host", 16,
        max(args.chunk_sizes))
    from fsnet_jax.models.fsnet import Geometry

    geo = Geometry(*(jnp.asarray(x, jnp.float32) for x in geo))
    pair = jax.block_until_ready(scorer.encode(img_a, img_b))
    report = {"machine": score_speed._machine(), "command": " ".join(sys.argv),
              "profiles": [profile(c, scorer, pair, pool, geo, args.repeats)
                           for c in args.chunk_sizes]}
    emit(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

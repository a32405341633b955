"""The pair encoding's floor on this CPU: multiply-adds and time per layer, the matmul rate.

    export PYTHONPATH=$PWD NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \\
        XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
    taskset -c 0 nice -n 5 python benchmarks/encode_floor.py [--baseline 3483a9b] [--repeats 5] \\
        [--out benchmarks/results/encode_floor_COMMIT.json]

About 4 minutes on one core (two scorer workers compile first). For the official configuration
(fixture checkpoint, 256 x 256 inputs, both images in one batch) it lists every convolution of
the extractor and every call of the shared attention layers, with the per-pair context
(projections and score maps), as traced from `FSNet.encode`; counts each one's multiply-adds
analytically; times each one's XLA op alone (jit, best of --repeats) and, for the k x k
convolutions, the same convolution as one patch-matrix product (`layers.conv_as_patch_matmul`)
and, for the 3x3 stride-1 ones, as Winograd's F(4, 3) (`layers.conv3x3_winograd_rows`),
alternated with XLA's (every piece compiled with the scorer's compiler options, `scorer_jit`);
measures the best float32 matmul rate of XLA's dot and of numpy (OpenBLAS) on large squares;
and times the encode of `--baseline`'s scorer and the working tree's, alternated
(`score_speed.py`'s workers). It reports the floor = the encode's FLOPs / the best matmul rate,
against both measured encodes, with the direct convolutions' multiply-adds and with the half of
them that Winograd's convolutions need: whether a 2x faster encode is possible at this
arithmetic. Elementwise work (BatchNorm, ReLU, the FPN's upsampling, Winograd's transforms) is
not counted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import types
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import score_speed  # noqa: E402  (the workers and the fixture set-up)

from fsnet_jax.models.fsnet import FSNet  # noqa: E402
from fsnet_jax.models.layers import (  # noqa: E402
    Conv2d,
    conv3x3_winograd_rows,
    conv_as_patch_matmul,
    conv_output_size,
    conv_xla,
    winograd_applies,
    winograd_filters,
)
from fsnet_jax.models.transformer import EncoderLayer  # noqa: E402
from fsnet_jax.runtime import score_maps  # noqa: E402
from fsnet_jax.runtime.scoring_backend import WINOGRAD_ENV, cpu_winograd  # noqa: E402
from fsnet_jax.runtime.xla_options import scoring_cpu_options  # noqa: E402


def scorer_jit(fn):
    """`jax.jit(fn)` compiled as `FSNetScorer` compiles its programs on the CPU (its per-program
    `compiler_options`: on AVX2 CPUs without AVX-512, XLA's own dots and convolutions instead of
    YNNPACK), so that the pieces timed here are the ones the scorer runs."""
    return jax.jit(fn, compiler_options=scoring_cpu_options())


def best_time(fns: dict, repeats: int) -> dict:
    """Best wall time (s) of each zero-argument callable, called alternately `repeats` times."""
    for fn in fns.values():
        jax.block_until_ready(fn())  # compile / warm
    best = {name: float("inf") for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn())
            best[name] = min(best[name], time.perf_counter() - t)
    return best


def traced_calls(fn) -> list[dict]:
    """The `Conv2d` and `EncoderLayer` calls that `fn()` (a Flax apply) makes, in order, with
    their shapes (traced abstractly, nothing computed)."""
    calls = []

    def record(next_fun, args, kwargs, context):
        m = context.module
        if context.method_name == "__call__" and isinstance(m, Conv2d):
            calls.append({"kind": "conv", "name": "/".join(m.path), "x": args[0].shape,
                          "k": m.kernel_size, "stride": m.stride, "cout": m.features})
        elif context.method_name == "__call__" and isinstance(m, EncoderLayer):
            calls.append({"kind": "attention", "name": "/".join(m.path), "x": args[0].shape,
                          "source": args[1].shape})
        return next_fun(*args, **kwargs)

    with nn.intercept_methods(record):
        jax.eval_shape(fn)
    return calls


def traced_convs(fn) -> list[dict]:
    """The `Conv2d` calls of `fn()` (see `traced_calls`)."""
    return [c for c in traced_calls(fn) if c["kind"] == "conv"]


def time_conv(c: dict, rng: np.random.Generator, repeats: int) -> dict:
    """Best seconds of a traced conv (`traced_calls`) on random inputs, alternated: XLA's
    convolution, for k > 1 the same as one patch-matrix product, and where it applies as
    Winograd's F(4, 3) (`layers.conv3x3_winograd_rows`)."""
    x = jnp.asarray(rng.normal(size=c["x"]), jnp.float32)
    kern = jnp.asarray(rng.normal(size=(c["k"], c["k"], c["x"][-1], c["cout"])) * 0.05,
                       jnp.float32)
    fns = {"xla": scorer_jit(lambda x, k, s=c["stride"]: conv_xla(x, k, s))}
    if c["k"] > 1:
        fns["patch_matmul"] = scorer_jit(lambda x, k, s=c["stride"]: conv_as_patch_matmul(x, k, s))
    ho, wo = (conv_output_size(n, c["k"], c["stride"]) for n in c["x"][1:3])
    args = {n: kern for n in fns}
    if winograd_applies(c["k"], c["stride"], ho * wo, jnp.float32):
        # Filters transformed beforehand, as the scorer does (`fsnet.with_winograd_filters`).
        fns["winograd"] = scorer_jit(conv3x3_winograd_rows)
        args["winograd"] = winograd_filters(kern)
    return best_time({n: (lambda f=f, a=args[n]: f(x, a)) for n, f in fns.items()}, repeats)


def emit(report: dict, out: str | None) -> None:
    """Prints the report as JSON and writes it to `out` if given."""
    text = json.dumps(report, indent=2)
    print(text)
    if out:
        Path(out).write_text(text + "\n")


def conv_macs(c: dict) -> int:
    b, h, w, cin = c["x"]
    ho, wo = -(-h // c["stride"]), -(-w // c["stride"])
    return b * ho * wo * c["k"] ** 2 * cin * c["cout"]


def attention_macs(c: dict) -> int:
    """Multiply-adds of one EncoderLayer call as `linear_attention_merged_heads` computes them:
    the q and k projections, the dense [C, C] key-value sums kf^T source, the value projection
    and merge applied to that matrix, the normaliser, (qf z) times the merged matrix, the MLP;
    for every image in the batch."""
    batch, length, ch = c["x"]
    src = c["source"][1]
    return batch * (length * ch * ch + 2 * src * ch * ch + 2 * ch ** 3 + length * ch
                    + length * ch * ch + length * 2 * ch * 2 * ch + length * 2 * ch * ch)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", default="3483a9b")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    r = args.repeats

    config, scorer, _, img_a, img_b, _, _ = score_speed._setup(
        str(score_speed.FIXTURE / "fsnet_random_weights.pth"), "float32", "auto", 16, 16)
    model = FSNet.from_config(config, score_maps=False)
    images = jnp.asarray(img_a), jnp.asarray(img_b)
    calls = traced_calls(lambda: model.apply(scorer.variables, *images, method=FSNet.encode))

    rows = []
    for c in calls:
        if c["kind"] == "conv":
            t = time_conv(c, rng, r)
            macs = conv_macs(c)
            shape = f"{c['x'][0]}x{c['x'][1]}x{c['x'][2]}, {c['k']}x{c['k']}/{c['stride']}, " \
                    f"{c['x'][3]}->{c['cout']}"
        else:
            layer = EncoderLayer(config.d_model, config.num_heads, config.attention,
                                 config.layer_norm_eps, config.attention_eps)
            x = jnp.asarray(rng.normal(size=c["x"]), jnp.float32)
            src = jnp.asarray(rng.normal(size=c["source"]), jnp.float32)
            params = layer.init(jax.random.PRNGKey(0), x, src)
            f = scorer_jit(layer.apply)
            t = best_time({"xla": lambda f=f, p=params, x=x, s=src: f(p, x, s)}, r)
            macs = attention_macs(c)
            shape = f"L {c['x'][1]}, S {c['source'][1]}, C {c['x'][2]}"
        rows.append({"layer": c["name"], "kind": c["kind"], "shape": shape, "macs": macs,
                     "ms": {k: round(1e3 * v, 3) for k, v in t.items()}})
        print(f"{c['name']:40s} {shape:38s} {2e-9 * macs:7.3f} GFLOP "
              + " ".join(f"{k} {1e3 * v:8.2f} ms ({2e-9 * macs / v:6.1f} GFLOP/s)"
                         for k, v in t.items()), file=sys.stderr, flush=True)

    # The per-pair context of the epipolar layer, both directions: projections (XLA) and the
    # score maps (host kernel).
    q_len, p_len, ch, heads = (config.image_size // 8) ** 2, (config.image_size // 4) ** 2, \
        config.d_model, config.num_heads
    ctx_macs = 2 * (q_len * ch * ch + 2 * p_len * ch * ch + q_len * ch * 2 * ch)
    maps_macs = 2 * q_len * p_len * ch
    q = rng.normal(size=(q_len, heads, ch // heads)).astype(np.float32)
    keys = rng.normal(size=(p_len, heads, ch // heads)).astype(np.float32)
    t = best_time({"host_kernel": lambda: score_maps.score_maps_cpu(q, keys)}, r)
    rows.append({"layer": "score maps (both directions)", "kind": "score_maps",
                 "shape": f"Q {q_len}, P {p_len}, C {ch}", "macs": maps_macs,
                 "ms": {"host_kernel": round(2e3 * t["host_kernel"], 3)}})

    # The machine's float32 matmul rate, large squares.
    n = 2048
    a = rng.normal(size=(n, n)).astype(np.float32)
    b = rng.normal(size=(n, n)).astype(np.float32)
    ja, jb = jnp.asarray(a), jnp.asarray(b)
    dot = scorer_jit(jnp.matmul)
    t = best_time({"xla_dot": lambda: dot(ja, jb), "numpy": lambda: a @ b}, r)
    matmul = {k: round(2 * n ** 3 / v / 1e9, 2) for k, v in t.items()}
    best_rate = max(matmul.values())

    # Both encodes, alternated between the two workers.
    sides = {}
    worker_args = types.SimpleNamespace(weights=str(score_speed.FIXTURE /
                                                    "fsnet_random_weights.pth"),
                                        kernel="auto", chunk_size=16, sizes=[16])
    with score_speed.extracted_revision(args.baseline) as tmp:
        try:
            for name, root in (("baseline", tmp), ("current", score_speed.REPO)):
                sides[name] = score_speed._Side(root, worker_args, "float32")
                sides[name].ready()
            enc = {name: float("inf") for name in sides}
            for rep in range(r):
                for name in (("baseline", "current") if rep % 2 == 0 else
                             ("current", "baseline")):
                    enc[name] = min(enc[name], sides[name].ask("encode"))
        finally:
            for side in sides.values():
                side.close()

    conv_total = sum(x["macs"] for x in rows if x["kind"] == "conv")
    att_total = sum(x["macs"] for x in rows if x["kind"] == "attention")
    total_flop = 2 * (conv_total + att_total + ctx_macs + maps_macs)
    # Winograd's F(4, 3) along the rows: 6 products per 4 outputs for each of the 3 kernel rows,
    # half the direct conv's multiply-adds.
    winograd_saved = sum(x["macs"] // 2 for x in rows if "winograd" in x["ms"])
    best_layer_ms = sum(min(x["ms"].values()) for x in rows)
    # The variant the scorer runs: Winograd where it chooses it (`scoring_backend.cpu_winograd`).
    scorer_winograd = cpu_winograd(scoring_cpu_options(), "float32",
                                   os.environ.get(WINOGRAD_ENV, "auto"),
                                   os.environ.get("XLA_FLAGS", ""))
    encode_variant = ["winograd", "xla", "host_kernel"] if scorer_winograd else ["xla",
                                                                               "host_kernel"]
    encode_layer_ms = sum(next(x["ms"][k] for k in encode_variant if k in x["ms"]) for x in rows)
    floor_ms = 1e3 * total_flop / (best_rate * 1e9)
    floor_winograd_ms = 1e3 * (total_flop - 2 * winograd_saved) / (best_rate * 1e9)
    report = {
        "machine": score_speed._machine(),
        "command": " ".join(sys.argv),
        "threads": {k: os.environ.get(k) for k in ("XLA_FLAGS", "OMP_NUM_THREADS",
                                                    "NUMBA_NUM_THREADS")},
        "affinity": sorted(os.sched_getaffinity(0)),
        "matmul_gflops": matmul,
        "layers": [dict(x, gflop=round(2e-9 * x["macs"], 4),
                        gflops={k: round(2e-6 * x["macs"] / v, 1) for k, v in x["ms"].items()})
                   for x in rows],
        "gflop": {"extractor_convs": round(2e-9 * conv_total, 3),
                  "shared_attention_layers": round(2e-9 * att_total, 3),
                  "epipolar_context_projections": round(2e-9 * ctx_macs, 3),
                  "score_maps": round(2e-9 * maps_macs, 3),
                  "total": round(1e-9 * total_flop, 3),
                  "total_with_winograd_convs": round(1e-9 * (total_flop - 2 * winograd_saved),
                                                     3)},
        "scorer_uses_winograd": scorer_winograd,
        "ms": {"sum_of_layers_as_in_encode": round(encode_layer_ms, 1),
               "sum_of_layers_best_variant": round(best_layer_ms, 1),
               "floor_at_best_matmul_rate": round(floor_ms, 1),
               "floor_at_best_matmul_rate_with_winograd_convs": round(floor_winograd_ms, 1),
               "encode_baseline": round(1e3 * enc["baseline"], 1),
               "encode_current": round(1e3 * enc["current"], 1)},
        "baseline": args.baseline,
        "floor_speedup_possible_vs_baseline": round(1e3 * enc["baseline"] / floor_ms, 2),
        "floor_with_winograd_speedup_possible_vs_baseline": round(
            1e3 * enc["baseline"] / floor_winograd_ms, 2),
        "load_average": os.getloadavg(),
    }
    emit(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

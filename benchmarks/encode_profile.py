"""Where the pair encoding's time goes inside its one jitted XLA program, op by op.

    export PYTHONPATH=$PWD NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \\
        XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
    taskset -c 0 nice -n 5 python benchmarks/encode_profile.py [--repeats 2] [--top 30] \\
        [--as-scorer] [--out benchmarks/results/encode_profile_COMMIT.json]

About 1 minute on one core. It compiles the XLA half of `FSNetScorer.encode` (official
configuration, fixture checkpoint, the host path's program: no score maps) as the scorer does,
runs it under `jax.profiler.trace` with XLA's per-thunk trace events on
(`--xla_cpu_enable_xprof_traceme`, added to XLA_FLAGS by this script) and sums each top-level
op's wall time over `--repeats` runs. Each op is attributed through its HLO metadata to the
extractor, the shared attention layers or the epipolar context, and classified as a
convolution, a dot (matmul) or other (elementwise, layout copies, reductions), from the ops
inside its fusion. Prints and optionally writes a JSON report: ms per (part, kind), the sum of
the ops against the program's wall time, and the `--top` slowest ops with their shapes. (The
host score maps, the rest of the scorer's encode, are not in this program; see
benchmarks/encode_floor.py.) By default the program is compiled with XLA's default libraries
(YNNPACK), not with the scorer's `xla_options.scoring_cpu_options`: XLA's own (Eigen)
convolutions and dots run asynchronously and emit no per-op trace event. `--as-scorer` compiles
it as the scorer does (its compiler options, its Winograd choice and its variables, with the
precomputed Winograd filters): then only the fusions and small ops are attributed, which is how
the filter transforms that every encode recomputed were found (BENCHMARKS.md, "CPU scoring
speed against 3483a9b").
Small ops are inflated by the tracing: read their sum as an upper bound.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

# The per-thunk trace events must be switched on before XLA's CPU client starts.
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                           + " --xla_cpu_enable_xprof_traceme=true").strip()

import jax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import score_speed  # noqa: E402  (the fixture set-up)

from fsnet_jax.models.fsnet import FSNet  # noqa: E402

_OP_LINE = re.compile(r"\s*(?:ROOT )?%([\w.\-]+) = (\S+) (\w+)\((.*?)\), (.*)")


def op_times(fn, repeats: int) -> dict[str, float]:
    """Mean wall ms per run of every trace event that `fn()` (a warm jitted call) emits."""
    with tempfile.TemporaryDirectory(prefix="encode_profile_") as folder:
        with jax.profiler.trace(folder, create_perfetto_trace=True):
            for _ in range(repeats):
                jax.block_until_ready(fn())
        path = glob.glob(f"{folder}/**/perfetto_trace.json.gz", recursive=True)[0]
        with gzip.open(path) as f:
            trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    times: dict[str, float] = collections.defaultdict(float)
    for e in events:
        if e.get("ph") == "X":
            times[e["name"]] += e.get("dur", 0) / 1000.0 / repeats
    return times


def classify(hlo: str, times: dict[str, float]) -> list[dict]:
    """One row per top-level op of the optimised HLO's entry computation that was traced."""
    rows = []
    for line in hlo[hlo.index("ENTRY"):].splitlines():
        m = _OP_LINE.match(line)
        if not m or m.group(1) not in times:
            continue
        name, shape, opcode, _, rest = m.groups()
        meta = re.search(r'op_name="([^"]+)"', rest)
        where = re.sub(r"^jit\([^)]*\)/\w+\.encode/", "", meta.group(1)) if meta else ""
        inner = [opcode]
        called = re.search(r"calls=%([\w.\-]+)", rest)
        if called:
            body = re.search(r"\n%" + re.escape(called.group(1)) + r" \(.*?\n}", hlo, re.S)
            if body:
                inner = re.findall(r"= \S+ (\w+)\(", body.group(0))
        part = ("extractor" if where.startswith("extractor") else
                "epipolar context" if "_context" in where else "shared attention layers")
        kind = ("convolution" if "convolution" in inner else
                "dot" if "dot" in inner else "other")
        rows.append({"op": name, "ms": round(times[name], 3), "part": part, "kind": kind,
                     "shape": shape.split("{")[0], "source": where})
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--top", type=int, default=30)
    parser.add_argument("--as-scorer", action="store_true",
                        help="compile with the scorer's options, Winograd choice and variables")
    parser.add_argument("--out")
    args = parser.parse_args()
    config, scorer, _, img_a, img_b, _, _ = score_speed._setup(
        str(score_speed.FIXTURE / "fsnet_random_weights.pth"), "float32", "auto", 16, 16)
    if args.as_scorer:
        # The scorer's own jitted encode (host path: no score maps) and the variables it uses.
        encode, variables = scorer._encode, scorer._encode_variables
    else:
        model = FSNet.from_config(config, score_maps=False)
        encode = jax.jit(lambda v, a, b: model.apply(v, a, b, method=FSNet.encode))
        variables = scorer.variables
    compiled = encode.lower(variables, img_a, img_b).compile()

    def run():
        return compiled(variables, img_a, img_b)

    jax.block_until_ready(run())
    wall = float("inf")
    for _ in range(args.repeats):
        t = time.perf_counter()
        jax.block_until_ready(run())
        wall = min(wall, time.perf_counter() - t)
    rows = classify(compiled.as_text(), op_times(run, args.repeats))
    totals: dict[str, float] = collections.defaultdict(float)
    for r in rows:
        totals[f"{r['part']} / {r['kind']}"] += r["ms"]
    report = {
        "machine": score_speed._machine(),
        "command": " ".join(sys.argv),
        "as_scorer": args.as_scorer,
        "xla_flags": os.environ["XLA_FLAGS"],
        "load_average": os.getloadavg(),
        "program_wall_ms_best": round(wall * 1000, 1),
        "ops_sum_ms": round(sum(r["ms"] for r in rows), 1),
        "ms_by_part_and_kind": {k: round(v, 1) for k, v in sorted(totals.items())},
        "slowest_ops": sorted(rows, key=lambda r: -r["ms"])[: args.top],
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

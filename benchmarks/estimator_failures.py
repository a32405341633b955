"""Does the estimator say "no" when there is nothing to find, and how long does it take to say it?

Inputs with no true model: pure noise (--sizes uniform random matches in a 640x480 pair, no true
correspondence at all), and with --configs also noisy collinear points (a line in each image, 1 px
noise: no model is determined) and, for F, a plane (matches related by one homography, 1 px
noise). Each of --seeds inputs per (configuration, kind, size) goes to `estimate_relative_pose`
(E, K with f = 576 px) or `estimate_fundamental` (F) with their defaults; success=True is a false
answer. Reported per row: the false-success rate, the failure reasons, our median time; and on
the first --poselib-seeds inputs, poselib 2.0.5's median time (with its defaults and a 1 px
threshold; it returns a model every time) beside ours on the same inputs, and their ratio. Our
compilation (the first call) runs on warm-up inputs and is reported apart.

    pip install poselib==2.0.5   # optional: the timing comparison
    python benchmarks/estimator_failures.py --seeds 100 --poselib-seeds 5 \\
        --out benchmarks/results/estimator_failures_COMMIT.json

Targets (issue 30): success=False in at least 99 % of the noise inputs, 30 to 10,000 matches, E
and F; median time at most 2x poselib's.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

import numpy as np

from fsnet_jax.estimation import estimate_fundamental, estimate_relative_pose

WIDTH, HEIGHT = 640, 480
K = np.array([[576.0, 0.0, 320.0], [0.0, 576.0, 240.0], [0.0, 0.0, 1.0]])


def make_input(config: str, n: int, seed: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """[n, 2] pixel matches of one configuration (`config`: noise, line or plane)."""
    code = ("noise", "line", "plane").index(config)
    rng = np.random.default_rng([seed, n, int(kind == "F"), code])
    size = np.array([WIDTH, HEIGHT])
    if config == "noise":
        return rng.uniform(0, size, (n, 2)), rng.uniform(0, size, (n, 2))
    if config == "line":
        s = rng.uniform(0, 1, n)
        ends = rng.uniform(0, size, (4, 2))
        x0 = ends[0] + s[:, None] * (ends[1] - ends[0])
        x1 = ends[2] + rng.permutation(s)[:, None] * (ends[3] - ends[2])
        x1[: n // 2] = ends[2] + s[: n // 2, None] * (ends[3] - ends[2])  # half consistent
        return x0 + rng.normal(0, 1, (n, 2)), x1 + rng.normal(0, 1, (n, 2))
    # plane: a random homography close to identity, 1 px noise
    H = np.eye(3) + rng.normal(0, [[0.05, 0.05, 20], [0.05, 0.05, 20], [1e-5, 1e-5, 0]], (3, 3))
    x0 = rng.uniform(0, size, (n, 2))
    y = np.c_[x0, np.ones(n)] @ H.T
    x1 = y[:, :2] / y[:, 2:]
    return x0 + rng.normal(0, 1, (n, 2)), x1 + rng.normal(0, 1, (n, 2))


def run_ours(kind, x0, x1):
    if kind == "E":
        return estimate_relative_pose(x0, x1, K, K)
    return estimate_fundamental(x0, x1)


def run_poselib(poselib, kind, x0, x1):
    opt = {"max_epipolar_error": 1.0}
    if kind == "E":
        cam = {"model": "PINHOLE", "width": WIDTH, "height": HEIGHT,
               "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
        _, info = poselib.estimate_relative_pose(x0, x1, cam, cam, opt, {})
    else:
        _, info = poselib.estimate_fundamental(x0, x1, opt, {})
    return info


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="30,100,300,1000,3000,10000")
    p.add_argument("--kinds", default="E,F")
    p.add_argument("--configs", default="noise", help="comma list of noise, line, plane (plane: "
                   "F only)")
    p.add_argument("--seeds", type=int, default=100, help="inputs per row")
    p.add_argument("--poselib-seeds", type=int, default=5, help="of these, the first N also "
                   "run poselib for the time ratio (0: none; skipped if poselib is absent)")
    p.add_argument("--out", help="results .json")
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    kinds = [k for k in args.kinds.split(",") if k]
    configs = [c for c in args.configs.split(",") if c]
    try:
        import poselib
    except ImportError:
        poselib = None
        print("poselib not installed: no time comparison", file=sys.stderr)

    t0 = time.perf_counter()
    for kind in kinds:
        run_ours(kind, *make_input("noise", 50, 12345, kind))
    compile_s = time.perf_counter() - t0
    print(f"warm-up (compilation) {compile_s:.1f} s", file=sys.stderr, flush=True)

    rows = []
    for config in configs:
        for kind in kinds:
            if config == "plane" and kind == "E":
                continue  # a plane determines E
            for n in sizes:
                times, ours_paired, peer_times, reasons, successes = [], [], [], [], 0
                for seed in range(args.seeds):
                    x0, x1 = make_input(config, n, seed, kind)
                    t = time.perf_counter()
                    res = run_ours(kind, x0, x1)
                    times.append(time.perf_counter() - t)
                    successes += bool(res.success)
                    reasons.append(res.failure_reason or "success")
                    if poselib is not None and seed < args.poselib_seeds:
                        t = time.perf_counter()
                        run_poselib(poselib, kind, x0, x1)
                        peer_times.append(time.perf_counter() - t)
                        ours_paired.append(times[-1])
                row = {"config": config, "kind": kind, "num": n, "inputs": args.seeds,
                       "success_rate": successes / args.seeds,
                       "median_s": float(np.median(times)),
                       "reasons": dict(collections.Counter(r.split(" (")[0] for r in reasons))}
                if peer_times:
                    row.update(paired=len(peer_times), ours_paired_median_s=float(
                        np.median(ours_paired)), poselib_median_s=float(np.median(peer_times)),
                        time_ratio=float(np.median(ours_paired) / np.median(peer_times)))
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    print(markdown(rows, compile_s))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"compile_s": compile_s, "rows": rows}, indent=1))
    return 0


def markdown(rows, compile_s) -> str:
    lines = ["| config | kind | matches | inputs | success=True | our median s | paired: ours / "
             "poselib median s (ratio) | failure reasons |", "|" + " --- |" * 8]
    for r in rows:
        peer = (f"{r['ours_paired_median_s']:.2f} / {r['poselib_median_s']:.2f} "
                f"({r['time_ratio']:.2f}x, {r['paired']})" if "paired" in r else "-")
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(r["reasons"].items()))
        lines.append(f"| {r['config']} | {r['kind']} | {r['num']} | {r['inputs']} | "
                     f"{100 * r['success_rate']:.0f} % | {r['median_s']:.2f} | {peer} | "
                     f"{reasons} |")
    lines.append(f"\nour compilation (warm-up, excluded above): {compile_s:.1f} s")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())

"""FSNet scoring speed: pair encoding and per-hypothesis time for N = 1, 100, 500 hypotheses.

    python benchmarks/score_speed.py [--weights W.pth] [--dtype float32|bfloat16]
        [--kernel auto|host|xla] [--chunk-size 16] [--sizes 1 100 500] [--out result.json]

Runs unchanged on CPU and GPU (the host kernel is used on CPU only, with --kernel auto). Prints one
JSON object: machine, settings, encode seconds, per-N wall time (after compilation) and per-
hypothesis milliseconds, compile time, peak host RSS and (on accelerators) peak device memory, and,
when the official fixture is available, the largest deviation from the official outputs
(hypotheses 61 and 62 excluded; see tests/test_parity_official.py), so a faster setting is
only accepted with unchanged outputs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO.parent / "shared" / "fixtures" / "official_fsnet"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", default=str(FIXTURE / "fsnet_random_weights.pth"),
                        help="official .pth or converted directory (default: the fixture)")
    parser.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32")
    parser.add_argument("--kernel", choices=["auto", "host", "xla"], default="auto")
    parser.add_argument("--chunk-size", type=int, default=16)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 100, 500])
    parser.add_argument("--repeats", type=int, default=1, help="timed runs per size (min taken)")
    parser.add_argument("--out", help="also write the JSON here")
    args = parser.parse_args()

    import jax

    import fsnet_jax
    from fsnet_jax.models.fsnet import Geometry

    config, variables = fsnet_jax.load_checkpoint(args.weights)
    config.dtype = args.dtype
    scorer = fsnet_jax.FSNetScorer(config, variables, chunk_size=args.chunk_size,
                                   epipolar_kernel=args.kernel)
    ref = None
    if (FIXTURE / "fsnet_reference_io.npz").is_file():
        ref = dict(np.load(FIXTURE / "fsnet_reference_io.npz"))
        img_a = np.transpose(ref["image_a"], (0, 2, 3, 1))
        img_b = np.transpose(ref["image_b"], (0, 2, 3, 1))
        geo = Geometry(ref["disp_a"][0], ref["scale_a"][0], ref["disp_b"][0], ref["scale_b"][0])
        base = ref["fundamentals"].astype(np.float64)
    else:
        rng = np.random.default_rng(0)
        s = config.image_size
        img_a, img_b = (rng.normal(size=(1, s, s, 3)).astype(np.float32) for _ in range(2))
        geo = Geometry(np.zeros(2), np.ones(2), np.zeros(2), np.ones(2))
        base = rng.normal(size=(64, 3, 3))
    # A pool of distinct hypotheses: the base ones, then perturbed copies.
    rng = np.random.default_rng(1)
    n_max = max(args.sizes)
    reps = int(np.ceil(n_max / len(base)))
    pool = np.concatenate([base] + [base * (1 + 0.01 * rng.normal(size=base.shape))
                                    for _ in range(reps - 1)])[:n_max].astype(np.float32)

    t = time.perf_counter()
    pair = jax.block_until_ready(scorer.encode(img_a, img_b))
    encode_first = time.perf_counter() - t
    encode = min(_timed(lambda: jax.block_until_ready(scorer.encode(img_a, img_b)))
                 for _ in range(3))
    t = time.perf_counter()
    scorer.score_encoded(pair, pool[:1], geo)
    compile_score = time.perf_counter() - t

    results = {}
    outputs = None
    for n in args.sizes:
        best = float("inf")
        for _ in range(max(1, args.repeats)):
            t = time.perf_counter()
            out = scorer.score_encoded(pair, pool[:n], geo)
            best = min(best, time.perf_counter() - t)
        if n == n_max:
            outputs = out
        results[str(n)] = {"seconds": round(best, 4),
                           "ms_per_hypothesis": round(1000 * best / n, 3),
                           "with_encode_seconds": round(best + encode, 4)}

    device = jax.devices()[0]
    report = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpu_count": os.cpu_count(), "jax_backend": jax.default_backend(),
                    "device": device.device_kind, "jax": jax.__version__},
        "settings": {"weights": args.weights, "dtype": args.dtype,
                     "kernel": scorer.epipolar_kernel, "chunk_size": args.chunk_size,
                     "image_size": config.image_size, "num_samples": config.num_samples},
        "encode_seconds": round(encode, 4),
        "encode_first_call_seconds": round(encode_first, 3),
        "score_compile_seconds": round(compile_score, 3),
        "score": results,
        "peak_host_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and "peak_bytes_in_use" in stats:
        report["peak_device_memory_mib"] = round(stats["peak_bytes_in_use"] / 2**20, 1)
    if ref is not None and outputs is not None and len(outputs) >= 64:
        diff = np.abs(outputs[:64] - ref["pose_errors"]).max(axis=1)
        report["max_abs_diff_vs_official"] = float(np.delete(diff, [61, 62]).max())
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


if __name__ == "__main__":
    sys.exit(main())

"""FSNet scoring speed: pair encoding and per-hypothesis time, alone or against another commit.

    python benchmarks/score_speed.py [--weights W.pth] [--dtype float32|bfloat16]
        [--kernel auto|host|xla] [--chunk-size 16] [--sizes 1 100 500] [--out result.json]
    python benchmarks/score_speed.py --compare REV [--repeats 5] [--sizes 20 100 500]

Alone, it prints one JSON object: machine, settings, encode seconds, per-N wall time (after
compilation) and per-hypothesis milliseconds, compile time, peak host RSS and (on accelerators)
peak device memory, and, when the official fixture is available, the largest deviation from the
official outputs (hypotheses 61 and 62 excluded; see tests/test_parity_official.py), so a faster
setting is only accepted with unchanged outputs.

With `--compare REV` it extracts commit REV (`git archive`) into a temporary directory and runs
REV's scorer and the working tree's in two worker processes on the same inputs, alternating
between them measurement by measurement (so a change in the machine's speed hits both), and
reports for each side the best of `--repeats` timings of: encode, per hypothesis at each N, and
the candidate-filter cost of a pair (encode + 20 hypotheses), the ratios REV / working tree
(> 1: the working tree is faster) and each side's largest deviation from the official outputs.
Each ratio also comes as the median and range of the repeats' paired ratios (the two sides of a
repeat run back to back): a range wider than the gain being claimed means the run cannot settle
it. Runs unchanged on CPU and GPU (the host kernel is used on CPU only, with --kernel auto).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import resource
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO.parent / "shared" / "fixtures" / "official_fsnet"
FILTER_HYPOTHESES = 20  # what `fsnet_candidate_filter` scores per pair


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", default=str(FIXTURE / "fsnet_random_weights.pth"),
                        help="official .pth or converted directory (default: the fixture)")
    parser.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32")
    parser.add_argument("--kernel", choices=["auto", "host", "xla"], default="auto")
    parser.add_argument("--chunk-size", type=int, default=16)
    parser.add_argument("--sizes", type=int, nargs="+", default=None,
                        help="hypothesis counts (default 1 100 500; with --compare 20 100 500)")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed runs per measurement, best taken (default 1; --compare 5)")
    parser.add_argument("--compare", metavar="REV",
                        help="also run commit REV's scorer, alternating with the working tree's")
    parser.add_argument("--baseline-dtype", choices=["float32", "bfloat16"], default="float32",
                        help="with --compare: REV's dtype (default float32)")
    parser.add_argument("--out", help="also write the JSON here")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return _worker(args)
    if args.compare:
        report = _compare(args)
    else:
        report = _single(args)
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


# ----------------------------------------------------------------------------------------------
# Shared set-up: the scorer and the inputs (identical in every process).


def _setup(weights: str, dtype: str, kernel: str, chunk_size: int, n_max: int):
    import fsnet_jax
    from fsnet_jax.models.fsnet import Geometry

    config, variables = fsnet_jax.load_checkpoint(weights)
    config.dtype = dtype
    scorer = fsnet_jax.FSNetScorer(config, variables, chunk_size=chunk_size,
                                   epipolar_kernel=kernel)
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
    reps = int(np.ceil(max(n_max, len(base)) / len(base)))
    pool = np.concatenate([base] + [base * (1 + 0.01 * rng.normal(size=base.shape))
                                    for _ in range(reps - 1)]).astype(np.float32)
    return config, scorer, ref, img_a, img_b, geo, pool


def _deviation(ref, outputs) -> float | None:
    """Largest |output - official| over the fixture's hypotheses, 61 and 62 excluded, degrees."""
    if ref is None or outputs is None or len(outputs) < 64:
        return None
    diff = np.abs(np.asarray(outputs)[:64] - ref["pose_errors"]).max(axis=1)
    return float(np.delete(diff, [61, 62]).max())


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _single(args) -> dict:
    import jax

    from fsnet_jax.runtime.device_memory import peak_device_memory_mib

    sizes = args.sizes or [1, 100, 500]
    repeats = args.repeats or 1
    config, scorer, ref, img_a, img_b, geo, pool = _setup(
        args.weights, args.dtype, args.kernel, args.chunk_size, max(sizes))
    t = time.perf_counter()
    pair = jax.block_until_ready(scorer.encode(img_a, img_b))
    encode_first = time.perf_counter() - t
    encode = min(_timed(lambda: jax.block_until_ready(scorer.encode(img_a, img_b)))
                 for _ in range(3))
    t = time.perf_counter()
    scorer.score_encoded(pair, pool[:1], geo)
    compile_score = time.perf_counter() - t

    results = {}
    for n in sizes:
        best = min(_timed(lambda n=n: scorer.score_encoded(pair, pool[:n], geo))
                   for _ in range(max(1, repeats)))
        results[str(n)] = {"seconds": round(best, 4),
                           "ms_per_hypothesis": round(1000 * best / n, 3),
                           "with_encode_seconds": round(best + encode, 4)}
    device = jax.devices()[0]
    report = {
        "machine": _machine(),
        "settings": {"weights": args.weights, "dtype": args.dtype,
                     "kernel": scorer.epipolar_kernel, "chunk_size": args.chunk_size,
                     "image_size": config.image_size, "num_samples": config.num_samples},
        "encode_seconds": round(encode, 4),
        "encode_first_call_seconds": round(encode_first, 3),
        "score_compile_seconds": round(compile_score, 3),
        "score": results,
        "peak_host_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    peak = peak_device_memory_mib([device])
    if peak is not None:
        report["peak_device_memory_mib"] = peak
    deviation = _deviation(ref, scorer.score_encoded(pair, pool[:64], geo))
    if deviation is not None:
        report["max_abs_diff_vs_official"] = deviation
    return report


def _machine() -> dict:
    import jax

    return {"platform": platform.platform(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "jax_backend": jax.default_backend(),
            "device": jax.devices()[0].device_kind, "jax": jax.__version__,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}


# ----------------------------------------------------------------------------------------------
# --compare: two worker processes driven over pipes, one JSON line per request and reply.


def _worker(args) -> int:
    """Serves timing requests on stdin: {"op": "encode" | "score" | "filter", "n": N}."""
    import jax

    sizes = args.sizes or [20, 100, 500]
    _, scorer, ref, img_a, img_b, geo, pool = _setup(
        args.weights, args.dtype, args.kernel, args.chunk_size, max(sizes + [64]))
    pair = jax.block_until_ready(scorer.encode(img_a, img_b))
    deviation = _deviation(ref, scorer.score_encoded(pair, pool[:64], geo))
    # Compiles the remaining chunk shape (a full chunk and, for N = 20, 100, 500 with chunks of
    # 16, the padded remainder of 4).
    for n in sorted({n % args.chunk_size or args.chunk_size for n in sizes + [FILTER_HYPOTHESES]}):
        scorer.score_encoded(pair, pool[:n], geo)
    import fsnet_jax

    hello = {"ready": True, "fsnet_jax": str(Path(fsnet_jax.__file__).parent),
             "kernel": scorer.epipolar_kernel, "max_abs_diff_vs_official": deviation,
             "machine": _machine()}
    print(json.dumps(hello), flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        if req["op"] == "encode":
            sec = _timed(lambda: jax.block_until_ready(scorer.encode(img_a, img_b)))
        elif req["op"] == "score":
            hypotheses = pool[:req["n"]]
            sec = _timed(lambda h=hypotheses: scorer.score_encoded(pair, h, geo))
        elif req["op"] == "filter":
            sec = _timed(lambda: scorer.score_encoded(scorer.encode(img_a, img_b),
                                                      pool[:FILTER_HYPOTHESES], geo))
        else:
            raise ValueError(f"unknown request {req!r}")
        print(json.dumps({"seconds": sec}), flush=True)
    return 0


class _Side:
    """One worker process with fsnet_jax imported from `root`."""

    def __init__(self, root: Path, args, dtype: str):
        env = dict(os.environ, PYTHONPATH=str(root))
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--weights",
               args.weights, "--dtype", dtype, "--kernel", args.kernel, "--chunk-size",
               str(args.chunk_size), "--sizes", *map(str, args.sizes)]
        self.proc = subprocess.Popen(cmd, env=env, cwd=str(root), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        self.hello = None

    def ready(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker {self.proc.args} exited ({self.proc.wait()})")
        self.hello = json.loads(line)
        return self.hello

    def ask(self, op: str, n: int = 0) -> float:
        self.proc.stdin.write(json.dumps({"op": op, "n": n}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker {self.proc.args} exited ({self.proc.wait()})")
        return json.loads(line)["seconds"]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@contextlib.contextmanager
def extracted_revision(rev: str) -> Iterator[Path]:
    """Commit `rev` of this repository extracted (`git archive`) into a temporary directory."""
    with tempfile.TemporaryDirectory(prefix=f"score_speed_{rev}_") as tmp:
        archive = subprocess.run(["git", "archive", "--format=tar", rev], cwd=REPO,
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        yield Path(tmp)


def speedup_row(baseline_seconds: list[float], current_seconds: list[float], per: int = 1
                ) -> dict[str, Any]:
    """One measurement's comparison from its repeats (seconds, repeat i of both sides run back to
    back): each side's best in ms per `per` items, the ratio of the bests (> 1: current faster),
    the median and range of the repeats' paired ratios, and the raw timings (seconds per call)."""
    b, c = min(baseline_seconds), min(current_seconds)
    unit = 1000.0 / per
    # The two sides of one repeat ran back to back, so their ratio sees the same machine speed;
    # the spread of these paired ratios shows how far this run can be trusted.
    paired = [tb / tc for tb, tc in zip(baseline_seconds, current_seconds, strict=True)]
    return {"baseline_ms": round(b * unit, 3), "current_ms": round(c * unit, 3),
            "speedup": round(b / c, 3),
            "speedup_paired_median": round(float(np.median(paired)), 3),
            "speedup_paired_range": [round(min(paired), 3), round(max(paired), 3)],
            "baseline_s": [round(t, 6) for t in baseline_seconds],
            "current_s": [round(t, 6) for t in current_seconds]}


def _compare(args) -> dict:
    # SIGTERM (e.g. `timeout`) unwinds like Ctrl-C, so the workers are stopped and the extracted
    # tree is removed.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    args.sizes = args.sizes or [20, 100, 500]
    repeats = args.repeats or 5
    rev = subprocess.run(["git", "rev-parse", "--short", args.compare], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout.strip()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, check=True,
                          capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                cwd=REPO, check=True, capture_output=True, text=True).stdout)
    with extracted_revision(args.compare) as tmp:
        sides = {}
        try:
            # Started one after the other so that their compilations do not compete.
            for name, root, dtype in (("baseline", tmp, args.baseline_dtype),
                                      ("current", REPO, args.dtype)):
                sides[name] = _Side(root, args, dtype)
                sides[name].ready()
            ops = [("encode", 0), *[("score", n) for n in args.sizes],
                   ("filter", FILTER_HYPOTHESES)]
            times = {name: {op: [] for op in ops} for name in sides}
            for rep in range(repeats):
                for op in ops:
                    order = ("baseline", "current") if rep % 2 == 0 else ("current", "baseline")
                    for name in order:
                        times[name][op].append(sides[name].ask(*op))
                print(f"repeat {rep + 1}/{repeats} done", file=sys.stderr, flush=True)
        finally:
            for side in sides.values():
                side.close()

    def row(op):
        return speedup_row(times["baseline"][op], times["current"][op],
                           op[1] if op[0] == "score" else 1)

    results = {"encode": row(("encode", 0))}
    for n in args.sizes:
        results[f"per_hypothesis_N{n}"] = row(("score", n))
    results[f"encode_plus_{FILTER_HYPOTHESES}"] = row(("filter", FILTER_HYPOTHESES))
    return {
        "machine": sides["current"].hello["machine"],
        "baseline": {"rev": rev, "dtype": args.baseline_dtype,
                     "kernel": sides["baseline"].hello["kernel"],
                     "max_abs_diff_vs_official": sides["baseline"].hello[
                         "max_abs_diff_vs_official"]},
        "current": {"rev": head + ("+uncommitted" if dirty else ""), "dtype": args.dtype,
                    "kernel": sides["current"].hello["kernel"],
                    "max_abs_diff_vs_official": sides["current"].hello[
                        "max_abs_diff_vs_official"]},
        "settings": {"weights": args.weights, "chunk_size": args.chunk_size,
                     "repeats": repeats,
                     "timing": "best of repeats, sides alternated; speedup = best / best, "
                               "speedup_paired_* over the repeats' back-to-back pairs",
                     "units": "ms (per hypothesis for per_hypothesis_*, per pair otherwise)"},
        "results": results,
        "load_average": os.getloadavg(),
    }


if __name__ == "__main__":
    sys.exit(main())

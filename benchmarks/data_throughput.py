"""Throughput of synthetic generation and pool building at 640x480, and memory over the run.

Generates a ScanNet-layout synthetic set, then builds SIFT hypothesis pools from it, timing both
(pairs/s, process start-up included) and sampling the resident memory of this process and all its
workers every 0.25 s. Memory is "flat" when the peak of the last third of a stage is no higher
than the peak of its middle third plus 5 % + 50 MB (per-pair state is not accumulating; the first
third holds the workers' start-up).

    .venv/bin/python benchmarks/data_throughput.py --scenes 8 --pairs-per-scene 5 --workers 2

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import threading
import time
from pathlib import Path


def _tree_rss_mb(root_pid: int) -> float:
    """Resident memory of `root_pid` and its descendants, MB (Linux /proc)."""
    parents: dict[int, int] = {}
    rss: dict[int, int] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat") as f:
                stat = f.read()
            with open(f"/proc/{entry.name}/statm") as f:
                pages = int(f.read().split()[1])
        except OSError:
            continue
        pid = int(entry.name)
        parents[pid] = int(stat.rsplit(")", 1)[1].split()[1])
        rss[pid] = pages
    tree = {root_pid}
    changed = True
    while changed:
        changed = False
        for pid, ppid in parents.items():
            if ppid in tree and pid not in tree:
                tree.add(pid)
                changed = True
    return sum(rss.get(p, 0) for p in tree) * os.sysconf("SC_PAGE_SIZE") / 2**20


class MemorySampler:
    """Samples the process tree's RSS in a background thread."""

    def __init__(self, period_s: float = 0.25):
        self.period_s = period_s
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        start = time.perf_counter()
        while not self._stop.is_set():
            self.samples.append((time.perf_counter() - start, _tree_rss_mb(os.getpid())))
            self._stop.wait(self.period_s)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def report(self) -> dict:
        values = [v for _, v in self.samples]
        if len(values) < 6:
            return {"peak_mb": round(max(values, default=0.0), 1), "samples": len(values)}
        # The first third holds the workers' start-up; compare the two thirds after it.
        third = len(values) // 3
        middle, last = max(values[third:-third]), max(values[-third:])
        return {
            "peak_mb": round(max(values), 1),
            "peak_middle_third_mb": round(middle, 1),
            "peak_last_third_mb": round(last, 1),
            "flat": bool(last <= middle * 1.05 + 50),
            "samples": len(values),
        }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", type=int, default=8)
    parser.add_argument("--pairs-per-scene", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--num", type=int, default=500, help="hypotheses per pool")
    parser.add_argument("--kind", default="fundamental", choices=("fundamental", "essential",
                                                                   "both"))
    parser.add_argument("--size", type=int, nargs=2, default=(640, 480))
    parser.add_argument("--max-pairs-per-worker", type=int, default=200,
                        help="recycle a pool-building worker after this many pairs")
    parser.add_argument("--out", help="working folder (default: a temporary one)")
    args = parser.parse_args()

    from fsnet_jax.data.build_pools import BuildConfig, build_pools
    from fsnet_jax.data.layouts import write_synthetic
    from fsnet_jax.data.readers import read_scannet
    from fsnet_jax.data.synthetic import SynthConfig

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.out or tmp)
        config = SynthConfig(image_size=tuple(args.size))
        with MemorySampler() as synth_mem:
            start = time.perf_counter()
            summary = write_synthetic(work / "scannet", "scannet", args.scenes,
                                      args.pairs_per_scene, config, seed=0,
                                      workers=args.workers, progress=False)
            synth_s = time.perf_counter() - start
        records = read_scannet(work / "scannet")
        kinds = ("fundamental", "essential") if args.kind == "both" else (args.kind,)
        with MemorySampler() as pool_mem:
            start = time.perf_counter()
            built = build_pools(records, work / "pools", BuildConfig(kinds=kinds, num=args.num),
                                workers=args.workers, progress=False,
                                max_pairs_per_worker=args.max_pairs_per_worker)
            pools_s = time.perf_counter() - start
        result = {
            "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}",
            "image_size": list(args.size),
            "workers": args.workers,
            "synth": {
                "scenes": args.scenes,
                "pairs": summary["pairs"],
                "views": summary["views"],
                "seconds": round(synth_s, 2),
                "pairs_per_s": round(summary["pairs"] / synth_s, 3),
                "memory": synth_mem.report(),
            },
            "build_pools": {
                "kinds": list(kinds),
                "max_pairs_per_worker": args.max_pairs_per_worker,
                "num": args.num,
                "pairs": built["done"],
                "skipped": built["skipped"],
                "seconds": round(pools_s, 2),
                "pairs_per_s": round(built["done"] / pools_s, 3),
                "correspondences": {k: built["correspondences"][k] for k in ("0-100", "100-inf",
                                                                              "median")},
                "memory": pool_mem.report(),
            },
        }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()

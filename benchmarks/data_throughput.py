"""Throughput of synthetic generation and pool building at 640x480, and memory over the run.

Generates a ScanNet-layout synthetic set, then builds SIFT hypothesis pools from it, timing both
(pairs/s, process start-up included) and sampling the resident memory of this process and all its
workers every 0.25 s. Memory is "flat" when the peak of the last third of a stage is no higher
than the peak of its middle third plus 5 % + 50 MB (per-pair state is not accumulating; the first
third holds the workers' start-up).

    .venv/bin/python benchmarks/data_throughput.py --scenes 8 --pairs-per-scene 5 --workers 2

With `--recipe`, it measures instead the training split of `configs/synthetic_cpu.py` as a run
generates it (`training.data_setup.ensure_synthetic_data`: 256 x 256 renders in the pairs layout,
essential pools with inlier-sampled and depth-matched hypotheses), `--scenes` scenes, split into
rendering and pool building; `--before REPO` runs the same with REPO's `fsnet_jax` and config
(e.g. a checkout of an earlier commit), alternating the two sides over `--repeats`, each run in
its own process, and reports the ratios (> 1: the working tree is faster):

    .venv/bin/python benchmarks/data_throughput.py --recipe --scenes 40 --before ../base \
        --repeats 2

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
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


def _recipe_case(repo: str, scenes: int, workers: int) -> dict:
    """One side of `--recipe`: the recipe's training split generated with `repo`'s code."""
    sys.path.insert(0, repo)  # before importing fsnet_jax: this side's package is repo's
    from train_speed import synthetic_cpu_config  # the sibling benchmark's config loader

    import fsnet_jax
    from fsnet_jax.training.data_setup import ensure_synthetic_data

    config = synthetic_cpu_config(repo)
    s = config.data.synthetic
    s.train_scenes, s.val_scenes, s.test_scenes, s.workers = scenes, 0, 0, workers
    config.progress = False
    with tempfile.TemporaryDirectory() as tmp:
        s.data_dir = tmp
        start = time.perf_counter()
        ensure_synthetic_data(config, Path(tmp))
        total_s = time.perf_counter() - start
        train = json.loads((Path(tmp) / "READY.json").read_text())["train"]
    return {"repo": repo, "package": str(Path(fsnet_jax.__file__).parent), "scenes": scenes,
            "workers": workers, "pairs": train["done"], "total_s": round(total_s, 2),
            "render_s": round(total_s - train["seconds"], 2),
            "pools_s": round(train["seconds"], 2)}


def _recipe(args: argparse.Namespace) -> dict:
    # Here, not at the top: each case runs this file with a "before" checkout's fsnet_jax.
    from fsnet_jax.runtime.worker_pools import run_command

    repos = {"current": str(Path(__file__).resolve().parents[1])}
    if args.before:
        repos["before"] = str(Path(args.before).resolve())
    runs: dict[str, list[dict]] = {name: [] for name in repos}
    for rep in range(args.repeats):
        order = list(repos) if rep % 2 == 0 else list(reversed(repos))
        for name in order:
            out = run_command(
                [sys.executable, __file__, "--recipe-case", repos[name], "--scenes",
                 str(args.scenes), "--workers", str(args.workers)],
                check=True, capture_output=True, text=True).stdout
            runs[name].append(json.loads(out))
            print(f"repeat {rep + 1}/{args.repeats}: {name} {runs[name][-1]['total_s']} s",
                  file=sys.stderr, flush=True)
    result: dict = {"machine": f"{platform.machine()}, {os.cpu_count()} CPUs, "
                               f"{platform.platform()}", "runs": runs}
    if args.before:
        result["speedup_of_best"] = {
            stage: round(min(r[stage] for r in runs["before"])
                         / min(r[stage] for r in runs["current"]), 2)
            for stage in ("total_s", "render_s", "pools_s")}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--recipe", action="store_true",
                        help="the recipe's training split (configs/synthetic_cpu.py) instead")
    parser.add_argument("--before", help="with --recipe: also run with this repository's code")
    parser.add_argument("--repeats", type=int, default=1, help="with --recipe: runs per side")
    parser.add_argument("--recipe-case", help=argparse.SUPPRESS)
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
    if args.recipe_case:
        print(json.dumps(_recipe_case(args.recipe_case, args.scenes, args.workers)))
        return
    if args.recipe:
        print(json.dumps(_recipe(args), indent=2))
        return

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

"""Training throughput: steps/s, pairs/s, the share of step time spent waiting for input, peak
memory, for `configs/synthetic_cpu.py` and for the paper configuration (a few steps); and the
input pipeline alone (pairs/s and pairs/s per worker, no training step).

    .venv/bin/python benchmarks/train_speed.py [--data DIR] [--steps 60] [--paper-steps 4]
        [--paper-batch 4] [--cases input synthetic paper] [--before ../main] > train_speed.json

`--before REPO` runs the input and synthetic cases a second time with REPO's `fsnet_jax` (e.g.
the main branch's checkout, before a pipeline change), in the same invocation, so the two sides
see the same machine load; each side is labelled with its repository.

It runs the real training loop (`fsnet_jax.training.trainer.train`, workers and all) on the
synthetic pools in DIR (a `synthetic_cpu` workdir whose `data/READY.json` exists; generated,
small, if absent) and reads the per-window timings the loop logs to metrics.jsonl, leaving out the
first window (compilation). Each case runs in its own process so that its peak RSS (ru_maxrss of
the process, and of its input workers) is its own. Prints JSON.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import ml_collections

REPO = Path(__file__).resolve().parents[1]


def synthetic_cpu_config(repo: str | Path = REPO) -> ml_collections.ConfigDict:
    """`repo`'s own configs/synthetic_cpu.py (a "before" revision runs with its own config)."""
    spec = importlib.util.spec_from_file_location("synthetic_cpu",
                                                  Path(repo) / "configs" / "synthetic_cpu.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.get_config()


def _input_case(args: argparse.Namespace) -> dict:
    """The input pipeline alone: `--input-batches` batches of synthetic_cpu's shape after 3
    warm-up batches (worker start-up), with `--workers` workers."""
    sys.path.insert(0, args.repo)
    from fsnet_jax.training.input_pipeline import BatchIterator, list_pools

    config = synthetic_cpu_config(args.repo)
    kinds = tuple(config.data.synthetic.kinds)
    pools = [str(Path(args.data) / "data" / "train_pools" / k) for k in kinds]
    entries, _ = list_pools(pools, int(config.data.min_hypotheses))
    start = time.perf_counter()
    batches = BatchIterator(entries, global_batch_size=int(config.batch_size), seed=0,
                            image_size=int(config.model.image_size), loss=config.loss,
                            bin_edges=tuple(config.data.bin_edges), workers=args.workers,
                            prefetch=int(config.data.prefetch),
                            hypotheses_per_pair=int(config.data.hypotheses_per_pair))
    try:
        for _ in range(3):
            next(batches)
        warm = time.perf_counter()
        for _ in range(args.input_batches):
            next(batches)
        end = time.perf_counter()
    finally:
        batches.close()
    pairs_per_s = args.input_batches * int(config.batch_size) / (end - warm)
    return {"case": "input", "repo": args.repo, "workers": args.workers,
            "batch_size": int(config.batch_size), "timed_batches": args.input_batches,
            "pairs_per_s": round(pairs_per_s, 2),
            "pairs_per_s_per_worker": round(pairs_per_s / max(args.workers, 1), 2),
            "first_3_batches_s": round(warm - start, 2)}


def _case(args: argparse.Namespace) -> dict:
    sys.path.insert(0, args.repo)
    import jax
    import numpy as np

    from fsnet_jax.config import official_model_config
    from fsnet_jax.training.metrics_log import read_metrics
    from fsnet_jax.training.trainer import train

    config = synthetic_cpu_config(args.repo)
    data = Path(args.data)
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp) / "run"
        if (data / "data" / "READY.json").is_file():
            kinds = tuple(config.data.synthetic.kinds)
            config.data.synthetic.enabled = False
            config.data.train_pools = tuple(str(data / "data" / "train_pools" / k) for k in kinds)
        else:  # small data set generated inside the temporary workdir
            config.data.synthetic.train_scenes = 6
            config.data.synthetic.val_scenes = 1
            if "test_scenes" in config.data.synthetic:
                config.data.synthetic.test_scenes = 0
        config.data.val_pools = ()
        config.eval_every = 10**9
        config.checkpoint_every = 10**9
        config.tensorboard = False
        config.progress = False
        if "evals" in config:  # revisions before the evaluator config have no final methods
            config.evals.validation.final_methods = ()
        config.log_every = args.window
        if args.case == "paper":
            config.model = official_model_config()
            config.data.hypotheses_per_pair = 1  # the paper's sampling, not synthetic_cpu's
            config.batch_size = args.paper_batch
            config.total_steps = args.paper_steps + 1
            config.log_every = 1
        else:
            config.total_steps = args.steps + args.window
        start = time.perf_counter()
        train(config, workdir)
        wall = time.perf_counter() - start
        records = [r for r in read_metrics(workdir) if "steps_per_s" in r][1:]
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    steps = np.array([r["steps_per_s"] for r in records])
    return {
        "case": args.case,
        "repo": args.repo,
        "model": ("official (256 px, D=45)" if args.case == "paper" else
                  f"synthetic_cpu ({int(config.model.image_size)} px, "
                  f"D={int(config.model.num_samples)})"),
        "batch_size": int(config.batch_size),
        "input_workers": int(config.data.workers),
        "devices": len(jax.devices()),
        "timed_steps": int(len(records) * (1 if args.case == "paper" else args.window)),
        "steps_per_s": float(np.mean(steps)),
        "pairs_per_s": float(np.mean([r["pairs_per_s"] for r in records])),
        "input_wait_share": float(np.mean([r["input_wait_share"] for r in records])),
        "peak_rss_mb_trainer": round(self_kb / 1024, 1),
        "peak_rss_mb_largest_worker": round(child_kb / 1024, 1),
        "wall_s_including_compile": round(wall, 1),
    }


def _ensure_data(folder: Path) -> None:
    """A small synthetic_cpu data set (6 + 1 scenes) in `folder/data`, unless one is there."""
    if (folder / "data" / "READY.json").is_file():
        return
    sys.path.insert(0, str(REPO))
    from fsnet_jax.training.data_setup import ensure_synthetic_data

    config = synthetic_cpu_config()
    config.data.synthetic.train_scenes = 6
    config.data.synthetic.val_scenes = 1
    config.progress = False
    ensure_synthetic_data(config, folder)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="runs/synthetic_cpu",
                   help="synthetic_cpu workdir with data/READY.json (default runs/synthetic_cpu; "
                        "a small one is generated in a temporary folder if absent)")
    p.add_argument("--steps", type=int, default=60, help="timed synthetic_cpu steps")
    p.add_argument("--window", type=int, default=20, help="steps per timing window")
    p.add_argument("--paper-steps", type=int, default=4, help="timed paper-config steps")
    p.add_argument("--paper-batch", type=int, default=4,
                   help="pairs per step for the paper config (56 in the paper; CPU memory "
                        "limits it here)")
    p.add_argument("--cases", nargs="+", default=("input", "synthetic", "paper"),
                   choices=("input", "synthetic", "paper"), help="what to measure")
    p.add_argument("--input-workers", type=int, nargs="+", default=(1, 2),
                   help="worker counts of the input case (default 1 2)")
    p.add_argument("--input-batches", type=int, default=30, help="timed batches, input case")
    p.add_argument("--before", help="also run the input and synthetic cases with this "
                   "repository's fsnet_jax (e.g. the main branch's checkout)")
    p.add_argument("--case", choices=("synthetic", "paper", "input"), help=argparse.SUPPRESS)
    p.add_argument("--repo", default=str(REPO), help=argparse.SUPPRESS)
    p.add_argument("--workers", type=int, default=1, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.case:
        print(json.dumps(_input_case(args) if args.case == "input" else _case(args)))
        return 0
    # Here, not at the top: each case runs this file with a "before" checkout's fsnet_jax.
    from fsnet_jax.runtime.worker_pools import run_command

    results = {"machine": f"{platform.processor() or platform.machine()}, "
                          f"{os.cpu_count()} cores", "cases": []}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(args.data)
        if not (data / "data" / "READY.json").is_file():
            data = Path(tmp)
            _ensure_data(data)
        repos = [str(REPO)] + ([str(Path(args.before).absolute())] if args.before else [])
        runs = []
        for case in args.cases:
            for repo in repos if case != "paper" else repos[:1]:
                for workers in args.input_workers if case == "input" else (1,):
                    runs.append((case, repo, workers))
        for case, repo, workers in runs:
            cmd = [sys.executable, __file__, "--case", case, "--data", str(data), "--steps",
                   str(args.steps), "--window", str(args.window), "--paper-steps",
                   str(args.paper_steps), "--paper-batch", str(args.paper_batch), "--repo", repo,
                   "--workers", str(workers), "--input-batches", str(args.input_batches)]
            env = dict(os.environ, PYTHONPATH=repo)
            proc = run_command(cmd, capture_output=True, text=True, cwd=REPO, env=env)
            if proc.returncode != 0:
                results["cases"].append({"case": case, "repo": repo, "error": proc.stderr[-2000:]})
                continue
            results["cases"].append(json.loads(proc.stdout.strip().splitlines()[-1]))
            print(json.dumps(results["cases"][-1]), file=sys.stderr)
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

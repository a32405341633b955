"""Training throughput: steps/s, pairs/s, the share of step time spent waiting for input, peak
memory, for `configs/synthetic_cpu.py` and for the paper configuration (a few steps).

    .venv/bin/python benchmarks/train_speed.py [--data DIR] [--steps 60] [--paper-steps 4]
        [--paper-batch 4] > train_speed.json

It runs the real training loop (`fsnet_jax.training.trainer.train`, workers and all) on the
synthetic pools in DIR (a `synthetic_cpu` workdir whose `data/READY.json` exists; generated,
small, if absent) and reads the per-window timings the loop logs to metrics.jsonl, leaving out the
first window (compilation). Each case runs in its own process so that its peak RSS (ru_maxrss of
the process, and of its input workers) is its own. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _case(args: argparse.Namespace) -> dict:
    sys.path.insert(0, str(REPO))
    import importlib.util

    import jax
    import numpy as np

    from fsnet_jax.config import official_model_config
    from fsnet_jax.training.metrics_log import read_metrics
    from fsnet_jax.training.trainer import train

    loader = importlib.util.spec_from_file_location("synthetic_cpu",
                                                    REPO / "configs" / "synthetic_cpu.py")
    module = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(module)
    config = module.get_config()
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
        config.data.val_pools = ()
        config.eval_every = 10**9
        config.checkpoint_every = 10**9
        config.tensorboard = False
        config.progress = False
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
        "model": "official (256 px, D=45)" if args.case == "paper" else "synthetic_cpu (64 px)",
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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="runs/synthetic_cpu",
                   help="synthetic_cpu workdir with data/READY.json (default runs/synthetic_cpu)")
    p.add_argument("--steps", type=int, default=60, help="timed synthetic_cpu steps")
    p.add_argument("--window", type=int, default=20, help="steps per timing window")
    p.add_argument("--paper-steps", type=int, default=4, help="timed paper-config steps")
    p.add_argument("--paper-batch", type=int, default=4,
                   help="pairs per step for the paper config (56 in the paper; CPU memory "
                        "limits it here)")
    p.add_argument("--case", choices=("synthetic", "paper"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.case:
        print(json.dumps(_case(args)))
        return 0
    results = {"machine": f"{platform.processor() or platform.machine()}, "
                          f"{os.cpu_count()} cores", "cases": []}
    for case in ("synthetic", "paper"):
        cmd = [sys.executable, __file__, "--case", case, "--data", args.data, "--steps",
               str(args.steps), "--window", str(args.window), "--paper-steps",
               str(args.paper_steps), "--paper-batch", str(args.paper_batch)]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        if proc.returncode != 0:
            results["cases"].append({"case": case, "error": proc.stderr[-2000:]})
            continue
        results["cases"].append(json.loads(proc.stdout.strip().splitlines()[-1]))
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A short training run of the `gpu` recipe on one accelerator: steps/s, peak device memory and
the first validations.

    python benchmarks/gpu_train.py --workdir /tmp/gpu_train --out $OUT/gpu_train.json \
        [--config configs/synthetic_cpu.py:gpu] [--train-scenes 64] [--steps 600] \
        [--eval-every 300] [--val-scenes 8] [--test-scenes 8] [--config.key=value ...]

`configs/synthetic_cpu.py:gpu` (the official 256 px model, batch 32 pairs x 4 hypotheses) trained
from scratch by `train.py` on a few freshly generated scenes, sized to fit one call of a lent
device machine (data, compilation, training, two validations and the end-of-training report in
about 8 minutes is the aim; not yet run on a GPU). From the run's metrics it reports the median
steps/s after the first logged window (compilation), pairs/s, the share of step time spent
waiting for input, the peak device memory (`train_summary.json`), each validation's mAA@10 and
the test report's FSNet and MAGSAC++ mAA@10. The numbers say whether the recipe runs and how fast,
not what it learns: at 600 steps it has barely started.

It refuses to run on the CPU backend (`--allow-cpu` for trying the script itself with a small
config, e.g. `--config configs/synthetic_cpu.py:smoke --train-scenes 4 --val-scenes 2
--test-scenes 2 --steps 6 --eval-every 3`: about 2.5 minutes on 2 cores). The backend is asked
in a short child process, so that this one never holds accelerator memory beside `train.py`.
On a device machine, the packages its image lacks travel as wheels (BENCHMARKS.md, "GPU
training").
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

from fsnet_jax.atomic_io import check_output_file, write_json
from fsnet_jax.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, InputError, Terminated
from fsnet_jax.runtime.worker_pools import run_command
from fsnet_jax.training.metrics_log import read_metrics

REPO = Path(__file__).resolve().parents[1]


def summarise(workdir: Path) -> dict:
    """The numbers of a finished run in `workdir` (its metrics.jsonl, train_summary.json and
    report.json)."""
    rows = read_metrics(workdir)
    windows = [r for r in rows if "steps_per_s" in r][1:]  # the first window holds compilation
    summary = json.loads((workdir / "train_summary.json").read_text())
    out = {
        "steps": summary["step"], "train_pairs": summary["train_pairs"],
        "val_pairs": summary["val_pairs"], "devices": summary["devices"],
        **{f"{key}_median": statistics.median(r[key] for r in windows) if windows else None
           for key in ("steps_per_s", "pairs_per_s", "input_wait_share")},
        "peak_device_memory_mib": summary.get("peak_device_memory_mib"),
        "validations": [{"step": r["step"], "val_maa": r["val_maa"]}
                        for r in rows if "val_maa" in r],
    }
    report_file = workdir / "report.json"
    if report_file.is_file():
        splits = json.loads(report_file.read_text())["splits"]
        out["test_maa"] = {split: {m: splits[split][m]["mAA_max"] for m in ("fsnet", "magsac")
                                   if m in splits[split]} for split in ("0-25", "all")
                           if split in splits}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workdir", required=True, help="the run's folder (data and checkpoints)")
    p.add_argument("--out", required=True, help="result JSON file")
    p.add_argument("--config", default=str(REPO / "configs" / "synthetic_cpu.py") + ":gpu",
                   help="config file[:variant] (default the gpu variant)")
    p.add_argument("--train-scenes", type=int, default=64, help="training scenes (default 64)")
    p.add_argument("--steps", type=int, default=600, help="training steps (default 600)")
    p.add_argument("--eval-every", type=int, default=300, help="validation interval, steps")
    p.add_argument("--val-scenes", type=int, default=8, help="validation scenes (default 8)")
    p.add_argument("--test-scenes", type=int, default=8, help="test scenes (default 8)")
    p.add_argument("--allow-cpu", action="store_true",
                   help="run on the CPU backend too (for trying the script)")
    args, overrides = p.parse_known_args(argv)
    bad = [o for o in overrides if not o.startswith("--config.")]
    if bad:
        p.error(f"unrecognised arguments {bad} (only --config.key=value overrides pass through)")
    for name in ("train_scenes", "steps", "eval_every", "val_scenes", "test_scenes"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    try:
        check_output_file(args.out, "--out")
    except InputError as err:
        print(f"{p.prog}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    probe_code = ("import jax, json; print(json.dumps([jax.default_backend(), "
                  "jax.devices()[0].device_kind, jax.__version__]))")
    probe = run_command([sys.executable, "-c", probe_code], capture_output=True, text=True)
    if probe.returncode != 0:
        print(f"{p.prog}: error: JAX does not start here:\n{probe.stderr[-2000:]}",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    backend, device_kind, jax_version = json.loads(probe.stdout.strip().splitlines()[-1])
    if backend == "cpu" and not args.allow_cpu:
        print(f"{p.prog}: error: JAX sees no accelerator (backend cpu); this benchmark is for "
              "one GPU or TPU (--allow-cpu to try it anyway)", file=sys.stderr)
        return EXIT_BAD_INPUT
    workdir = Path(args.workdir)
    cmd = [sys.executable, str(REPO / "train.py"), "--config", args.config,
           "--workdir", str(workdir / "run"),
           f"--config.data.synthetic.data_dir={workdir / 'data'}",
           f"--config.data.synthetic.train_scenes={args.train_scenes}",
           f"--config.data.synthetic.val_scenes={args.val_scenes}",
           f"--config.data.synthetic.test_scenes={args.test_scenes}",
           "--config.data.max_val_pairs=40", f"--config.total_steps={args.steps}",
           f"--config.eval_every={args.eval_every}", f"--config.checkpoint_every={args.steps}",
           "--config.warmup_steps=50", "--config.progress=False", *overrides]
    workdir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    try:
        with open(workdir / "train.log", "a") as log:
            code = run_command(cmd, stdout=log, stderr=log).returncode
    except (Terminated, KeyboardInterrupt) as err:
        print(f"{p.prog}: interrupted ({str(err) or 'SIGINT'})", file=sys.stderr)
        return EXIT_INTERRUPTED
    minutes = (time.perf_counter() - start) / 60
    if code != 0 or not (workdir / "run" / "train_summary.json").is_file():
        print(f"{p.prog}: train.py exited {code} without finishing; see {workdir / 'train.log'}",
              file=sys.stderr)
        return 1
    result = {"benchmark": "gpu_train", "date": time.strftime("%Y-%m-%d", time.gmtime()),
              "machine": {"device": device_kind, "backend": backend, "jax": jax_version,
                          "host": platform.processor() or platform.machine()},
              "command": " ".join(cmd), "minutes_with_data": round(minutes, 2),
              **summarise(workdir / "run")}
    write_json(args.out, result)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

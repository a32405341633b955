"""Running a sweep's training runs: the shared synthetic data, GPU discovery, and the
subprocesses (`run_all`), `parallel` at a time."""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import ml_collections

from fsnet_jax.errors import InputError
from fsnet_jax.training.sweep.plan import Run

log = logging.getLogger(__name__)


def prepare_data(root: Path, runs: Sequence[Run], configs: dict[str, ml_collections.ConfigDict],
                 ) -> None:
    """Generates each distinct synthetic data set once under DIR/data/<key>/data (a file lock
    keeps concurrent shards from generating it twice) and links it into every run's workdir.

    A `data.synthetic.data_dir` given on the command line is honoured, as `train.py` honours it:
    that folder is the data set (generated there when absent, refused by its settings check when
    it holds other data), and the runs' `data` links point to it. A sweep whose cells need
    several data sets (an axis over `data.synthetic.*`) cannot share one such folder: refused
    before anything is generated.
    """
    import fcntl

    from fsnet_jax.training.data_setup import ensure_synthetic_data, synthetic_data_root

    keyed = [run for run in runs if run.data_key]
    given = sorted({str(configs[run.name].data.synthetic.get("data_dir", "")) for run in keyed}
                   - {""})
    keys = {run.data_key for run in keyed}
    if given and len(keys) > 1:
        raise InputError(f"--config.data.synthetic.data_dir={given[0]}: the sweep's cells need "
                         f"{len(keys)} different synthetic data sets (an axis over "
                         "data.synthetic.* keys), which one folder cannot hold; leave data_dir "
                         "unset and the sweep keeps each under DIR/data/<key>")
    done: set[str] = set()
    for run in keyed:
        shared = root / "data" / run.data_key
        if run.data_key not in done:
            shared.mkdir(parents=True, exist_ok=True)
            with open(shared / ".lock", "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                # A copy: generation fills the config's pool folders.
                ensure_synthetic_data(ml_collections.ConfigDict(configs[run.name].to_dict()),
                                      shared)
            done.add(run.data_key)
        # The user's data_dir, else the sweep's DIR/data/<key>/data.
        target = synthetic_data_root(configs[run.name], shared).absolute()
        run.workdir.mkdir(parents=True, exist_ok=True)
        link = run.workdir / "data"
        if not link.exists():
            link.symlink_to(os.path.relpath(target, run.workdir), target_is_directory=True)


def visible_gpus() -> list[str]:
    """GPU ids a run can be pinned to: CUDA_VISIBLE_DEVICES, else `nvidia-smi -L`, else []."""
    env = os.environ.get("CUDA_VISIBLE_DEVICES")
    if env is not None:
        return [g for g in env.split(",") if g.strip()]
    if shutil.which("nvidia-smi") is None:
        return []
    try:
        out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError):
        return []
    return [str(i) for i, line in enumerate(out.stdout.splitlines()) if line.startswith("GPU")]


def last_trained_step(workdir: Path) -> int:
    """The largest step with a training record in WORKDIR/metrics.jsonl; -1 when there is none
    yet (or a line is being written). The file itself appears, empty, before the first step."""
    from fsnet_jax.training.metrics_log import read_metrics

    try:
        rows = read_metrics(workdir)
    except (OSError, ValueError):
        return -1
    return max((int(r["step"]) for r in rows if "loss" in r), default=-1)


def run_all(runs: Sequence[Run], commands: dict[str, list[str]], parallel: int,
            gpus: Sequence[str]) -> dict[str, int]:
    """Runs the commands, `parallel` at a time (each pinned to one of `gpus` when given).

    Each run's stdout/stderr go to RUN/train.log. A failed run is reported and the others go
    on. On Ctrl-C / SIGTERM the running children are terminated and waited for.

    Returns:
      {run name: return code}.
    """
    pending = list(runs)
    active: dict[str, tuple[subprocess.Popen, Any, str, Run]] = {}
    free = list(gpus[:parallel]) if gpus else [""] * parallel
    codes: dict[str, int] = {}
    env0 = dict(os.environ)
    # Runs of one sweep compile the same programs: share an XLA cache between them.
    env0.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(runs[0].workdir).parents[1]
                                                     / "xla_cache") if runs else "")
    env0.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    first: tuple[Run, int] | None = None  # the first run, its last trained step at start

    try:
        while pending or active:
            # The first run starts alone until it has logged a trained step (or ended): the
            # others then find its compiled programs in the shared XLA cache instead of
            # compiling the same ones side by side.
            warming = (first is not None and first[0].name in active
                       and last_trained_step(first[0].workdir) <= first[1])
            while pending and free and not warming:
                run, slot = pending.pop(0), free.pop(0)
                if first is None:
                    first = (run, last_trained_step(run.workdir))
                    warming = parallel > 1
                run.workdir.mkdir(parents=True, exist_ok=True)
                (run.workdir / "command.txt").write_text(
                    " ".join(_quote(a) for a in commands[run.name]) + "\n")
                env = dict(env0)
                if slot:
                    env["CUDA_VISIBLE_DEVICES"] = slot
                logf = open(run.workdir / "train.log", "a")
                log.info("start %s%s", run.name, f" on GPU {slot}" if slot else "")
                # A session of its own: a group-wide signal (Ctrl-C, a scheduler's SIGTERM)
                # reaches the sweep alone, which passes on one SIGTERM below (train.py takes a
                # second one as "stop now", before its checkpoint).
                proc = subprocess.Popen(commands[run.name], stdout=logf,
                                        stderr=subprocess.STDOUT, env=env, cwd=Path.cwd(),
                                        start_new_session=True)
                active[run.name] = (proc, logf, slot, run)
            time.sleep(0.5)
            for name, (proc, logf, slot, run) in list(active.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                logf.close()
                codes[name] = rc
                free.append(slot)
                del active[name]
                if rc == 0:
                    log.info("finished %s", name)
                else:
                    log.error("run %s failed (exit %d): see %s", name, rc,
                              run.workdir / "train.log")
    finally:
        procs = [proc for proc, _, _, _ in active.values()]
        try:
            for proc in procs:
                proc.terminate()
            deadline = time.monotonic() + 60
            for proc in procs:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=max(deadline - time.monotonic(), 0.0))
        finally:  # also when a second Ctrl-C / SIGTERM interrupts the wait
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            for _, logf, _, _ in active.values():
                logf.close()
    return codes


def _quote(arg: str) -> str:
    import shlex

    return shlex.quote(arg)

"""Training as several JAX processes on this machine (`jax.distributed` on CPU, gloo collectives),
as on a multi-host cluster: the 2-process x 2-device step against 1 process x 4 devices and 1
device, and a SIGTERM to one process that must stop every process at the same step.

Every run is a fresh `python` process (a process can initialise `jax.distributed` once), so the
cost is process start-up and compilation: the smallest model (one attention layer), three steps,
XLA's fast-compile options (`xla_options.CPU_FAST_COMPILE_OPTIONS`), one persistent compilation
cache for the module. The cache helps process 0 only: JAX writes entries from process 0 alone,
and process 1's cache keys differ from process 0's, so process 1 of each 2-process job compiles
the initialisation and the step again. Measured durations: BENCHMARKS.md (issue 12).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from fsnet_jax.hypotheses import pool_index_entry, save_pool, write_pool_index
from fsnet_jax.runtime.xla_options import CPU_FAST_COMPILE_OPTIONS, with_xla_flags

REPO = Path(__file__).resolve().parents[2]
TESTS = REPO / "tests"
HERE = Path(__file__).resolve().parent  # test_distributed, for the children
sys.path.insert(0, str(TESTS))
from fsnet_testing import random_fundamentals, random_images, tiny_config  # noqa: E402

# Opt-in (`python -m pytest -m cluster`): far above the default run's budget on 2 cores; see the
# module docstring for the measured duration.
pytestmark = pytest.mark.cluster

TOTAL_STEPS = 3
# Every run's XLA compiles with the suite's fast-compile options (conftest), set here in full
# because each run's XLA_FLAGS are its own; all runs compared here use them, so their arithmetic
# is the same program's.
# A job's limit, seconds: far above a job's duration on a 2-core machine shared with other work
# (a 2 x 2 job took 15 minutes at load average 25-60, process 1 compiling everything); a job
# that gets there has hung, and its processes' Python stacks are in the failure message.
RUN_TIMEOUT_S = 2400


def write_pools(folder: Path, num_pairs: int = 4, hypotheses: int = 4, seed: int = 0) -> Path:
    """Pools of random 64x64 image pairs with random fundamentals and random error labels (what
    the labels mean does not matter here; that every process sees the same ones does)."""
    import cv2

    rng = np.random.default_rng(seed)
    out = folder / "fundamental"
    entries = []
    for p in range(num_pairs):
        paths = []
        for name, img in zip("ab", random_images(64, seed=seed * 100 + p), strict=True):
            path = folder / "images" / f"{p}_{name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), img)
            paths.append(str(path))
        pool = {"kind": "fundamental", "keypoints0": rng.uniform(0, 64, (8, 2)),
                "keypoints1": rng.uniform(0, 64, (8, 2)),
                "fundamentals": random_fundamentals(hypotheses, seed=seed * 100 + p),
                "sample_indices": np.full((hypotheses, 7), -1, np.int32),
                "err_R": rng.uniform(0, 60, hypotheses), "err_t": rng.uniform(0, 90, hypotheses),
                "re1": rng.uniform(0, 10, hypotheses), "image0": paths[0], "image1": paths[1]}
        save_pool(out / f"pair{p}.npz", pool)
        entries.append(pool_index_entry(pool, f"pair{p}.npz"))
    write_pool_index(out, entries)
    return out


def smallest_config(pools: str, **overrides):
    """The training config of these runs: the smallest FSNet the trainer builds (64 px input,
    one attention layer: the epipolar cross-attention), batch 4, `TOTAL_STEPS` steps, one
    checkpoint at the end, no validation, no input workers."""
    from fsnet_jax.training.defaults import base_config

    c = base_config()
    c.model = tiny_config(layer_names=("cross-epi",))
    # adam_eps 1e-3: smooth in the gradient, so reduction-order noise stays tiny.
    c.update_from_flattened_dict({
        "total_steps": TOTAL_STEPS, "batch_size": 4, "learning_rate": 1e-3, "adam_eps": 1e-3,
        "log_every": 1, "checkpoint_every": 1000, "eval_every": 1000, "tensorboard": False,
        "progress": False, "cpu_fast_compile": True, "data.train_pools": (str(pools),),
        "data.workers": 0,
        "data.val_loss_batches": 0, "evals.validation.final_methods": ()})
    c.update_from_flattened_dict(overrides)  # {"data.workers": 1, ...}
    return c


# A training process. `pause` = [process, step, folder]: that process, after that step, writes
# folder/paused and waits for folder/resume (so the test can signal another process while this
# one holds it inside a collective).
_CHILD = textwrap.dedent("""
    import faulthandler, json, logging, os, signal, sys, time
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # the harness' hang report
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("fsnet_jax").setLevel(logging.INFO)
    sys.path.insert(0, {tests!r})
    from fsnet_jax.training.distributed import maybe_initialize_distributed
    from fsnet_jax.training.trainer import train
    maybe_initialize_distributed()  # before anything starts the XLA backend
    import jax
    from test_distributed import smallest_config
    assert len(jax.devices()) == {devices} * jax.process_count(), jax.devices()
    pause = json.loads({pause!r})

    def after_step(step):
        if pause and [jax.process_index(), step] == pause[:2]:
            open(os.path.join(pause[2], "paused"), "w").close()
            deadline = time.monotonic() + 600
            while not os.path.exists(os.path.join(pause[2], "resume")):
                assert time.monotonic() < deadline, "never told to resume"
                time.sleep(0.05)

    summary = train(smallest_config({pools!r}, **json.loads({overrides!r})), {workdir!r},
                    after_step=after_step)
    print(json.dumps({{"step": summary["step"], "preempted": summary["preempted"],
                       "process": jax.process_index()}}))
""")

@pytest.fixture(scope="module")
def xla_cache(tmp_path_factory) -> dict[str, str]:
    """The environment of one persistent XLA cache for all of this module's runs (each a
    subprocess): a program is compiled once, whatever its size. Only process 0 of a job
    writes entries, and another process' keys differ from its own, so process 1 of a
    2-process job compiles everything again."""
    return {"JAX_COMPILATION_CACHE_DIR": str(tmp_path_factory.mktemp("xla_cache")),
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1"}


class Job:
    """One training job as `processes` JAX processes (`devices` CPU devices each) started with
    `subprocess.Popen`; with processes > 1 (or `distributed`) they are coordinated through
    `jax.distributed` on a free local port. Output goes to files (a pipe that nobody drains
    would block a process that writes much, and with it every other process at the next
    collective). `cache`: the `xla_cache` environment."""

    def __init__(self, pools: Path, workdir: Path, cache: dict[str, str], processes: int = 2,
                 devices: int = 2, distributed: bool = True,
                 pause: tuple[int, int] | None = None, **overrides):
        self.workdir = workdir
        self.logs = workdir.parent / f"{workdir.name}_logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, JAX_PLATFORMS="cpu", **cache)
        env["XLA_FLAGS"] = with_xla_flags(f"--xla_force_host_platform_device_count={devices}",
                                          CPU_FAST_COMPILE_OPTIONS)
        if distributed:
            with socket.socket() as s:
                s.bind(("localhost", 0))
                port = s.getsockname()[1]
            env.update(JAX_COORDINATOR_ADDRESS=f"localhost:{port}",
                       JAX_NUM_PROCESSES=str(processes))
        code = _CHILD.format(tests=str(HERE), devices=devices, pools=str(pools),
                             overrides=json.dumps(overrides), workdir=str(workdir),
                             pause=json.dumps([*pause, str(self.logs)] if pause else None))
        self.procs: list[subprocess.Popen] = []
        for i in range(processes):
            out = open(self.logs / f"{i}.out", "w")  # noqa: SIM115 - closed by the child's end
            err = open(self.logs / f"{i}.err", "w")  # noqa: SIM115
            with out, err:
                self.procs.append(subprocess.Popen(
                    [sys.executable, "-c", code], cwd=REPO, stdout=out, stderr=err,
                    env=dict(env, JAX_PROCESS_ID=str(i)) if distributed else env))

    def stderr(self, i: int) -> str:
        return (self.logs / f"{i}.err").read_text()

    def wait_for(self, name: str, timeout_s: float = RUN_TIMEOUT_S) -> None:
        """Waits until the paused process has written `logs/name` (fails if a process ends)."""
        deadline = time.monotonic() + timeout_s
        while not (self.logs / name).exists():
            if any(p.poll() is not None for p in self.procs) or time.monotonic() > deadline:
                with contextlib.suppress(AssertionError):
                    self.finish(timeout_s=0)  # stops every process, with a stack dump
                pytest.fail(f"{name} never appeared; {self.report()}")
            time.sleep(0.05)

    def finish(self, timeout_s: float = RUN_TIMEOUT_S) -> list[dict]:
        """Waits for every process; on timeout dumps their Python stacks into their stderr and
        kills them. Returns each process' summary line ({} when it printed none)."""
        deadline = time.monotonic() + timeout_s
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(deadline - time.monotonic(), 0.1))
        hung = [p for p in self.procs if p.poll() is None]
        for p in hung:
            p.send_signal(signal.SIGUSR1)
        time.sleep(2 if hung else 0)
        for p in hung:
            p.kill()
            p.wait()
        summaries = []
        for i in range(len(self.procs)):
            lines = (self.logs / f"{i}.out").read_text().strip().splitlines()
            summaries.append(json.loads(lines[-1]) if lines else {})
        assert not hung, f"processes {[self.procs.index(p) for p in hung]} hung; {self.report()}"
        return summaries

    def report(self) -> str:
        return "\n".join(f"--- process {i}: exit {p.returncode}\n{self.stderr(i)[-4000:]}"
                         for i, p in enumerate(self.procs))

    def succeed(self) -> list[dict]:
        """`finish`, and every process exited 0."""
        summaries = self.finish()
        assert all(p.returncode == 0 for p in self.procs), self.report()
        return summaries


def final_params(workdir: Path, export: str = "model_last") -> list[np.ndarray]:
    import jax

    from fsnet_jax.checkpoint.io import load_checkpoint

    _, variables = load_checkpoint(workdir / export)
    return [np.asarray(x) for x in jax.tree.leaves(variables)]


def checkpoint_steps(workdir: Path) -> list[int]:
    return sorted(int(p.name) for p in (workdir / "checkpoints").iterdir() if p.name.isdigit())


def step_metrics(workdir: Path) -> list[tuple[float, float]]:
    from fsnet_jax.training.metrics_log import read_metrics

    return [(r["loss"], r["grad_norm"]) for r in read_metrics(workdir) if "loss" in r]


@pytest.fixture(scope="module")
def pools(tmp_path_factory):
    return write_pools(tmp_path_factory.mktemp("pools"))


@pytest.fixture(scope="module")
def two_hosts(pools, xla_cache, tmp_path_factory) -> Path:
    """An uninterrupted run as 2 processes x 2 devices (the reference of both tests)."""
    workdir = tmp_path_factory.mktemp("runs") / "two_hosts"
    summaries = Job(pools, workdir, xla_cache).succeed()
    assert [s["step"] for s in summaries] == [TOTAL_STEPS] * 2
    return workdir


def test_2_hosts_match_1_process_with_4_devices_and_1_device(pools, xla_cache, two_hosts,
                                                              tmp_path):
    """2 processes x 2 devices (each building its half of every batch) against 1 process x 4
    devices with `jax.distributed` initialised, 1 process x 4 devices without, and 1 device.

    Changing the all-reduce order moves activations by ~1e-5 in float32, enough to flip a ReLU
    whose input sits that close to zero, and everything below it: runs with different
    collective orders agree on the loss and the gradient norm (rtol 1e-3), not leaf by leaf.
    The 2 x 2 run and the 1 x 4 run with `jax.distributed` reduce in the same (gloo) order and
    agree on every parameter leaf after every step."""
    one_step = dict(total_steps=1)
    # One after the other: "four" reuses the initialisation "one" compiled.
    Job(pools, tmp_path / "one", xla_cache, processes=1, devices=1, distributed=False,
        **one_step).succeed()
    Job(pools, tmp_path / "four", xla_cache, processes=1, devices=4, distributed=False,
        **one_step).succeed()
    Job(pools, tmp_path / "dist4", xla_cache, processes=1, devices=4).succeed()
    runs = {"one": tmp_path / "one", "two_hosts": two_hosts, "four": tmp_path / "four",
            "dist4": tmp_path / "dist4"}
    first = {d: step_metrics(w)[0] for d, w in runs.items()}
    assert first["one"][1] > 1e-3  # a non-zero gradient with lr > 0: the step moved something
    for d in ("four", "two_hosts", "dist4"):
        np.testing.assert_allclose(first[d], first["one"], rtol=1e-3, err_msg=d)
    np.testing.assert_allclose(step_metrics(two_hosts), step_metrics(tmp_path / "dist4"),
                               rtol=1e-6)
    hosts, dist = final_params(two_hosts), final_params(tmp_path / "dist4")
    assert len(hosts) == len(dist) == len(final_params(tmp_path / "one"))
    for a, b in zip(hosts, dist, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    summary = json.loads((two_hosts / "train_summary.json").read_text())
    assert summary["processes"] == 2 and summary["devices"] == 4


def test_sigterm_to_one_process_stops_all_at_one_step_and_resumes(pools, xla_cache, two_hosts,
                                                                   tmp_path):
    """SIGTERM to process 1 alone, while process 0 is held after step 1 (so process 1 is, in
    all likelihood, waiting for it in the collective that reduces the stop flags of step 1):
    both processes stop after the same step (2 when the signal came during that collective, 1
    when process 1 was still before it), save one checkpoint of it together, log the rerun hint
    and exit 0; rerunning the same job ends with the parameters of the uninterrupted run."""
    workdir = tmp_path / "preempted"
    job = Job(pools, workdir, xla_cache, pause=(0, 1))
    job.wait_for("paused")
    job.procs[1].send_signal(signal.SIGTERM)
    _wait_until_delivered(job.procs[1].pid, signal.SIGTERM)
    (job.logs / "resume").touch()
    summaries = job.succeed()
    stop = summaries[0]["step"]
    assert stop in (1, 2), summaries
    assert summaries == [{"step": stop, "preempted": True, "process": i} for i in range(2)]
    assert f"preempted at step {stop}; rerun the same command to resume" in job.stderr(0)
    assert "SIGTERM received" in job.stderr(1) and "SIGTERM received" not in job.stderr(0)
    assert checkpoint_steps(workdir) == [stop]
    assert not (workdir / "model_last").exists()

    rerun = Job(pools, workdir, xla_cache).succeed()
    assert rerun == [{"step": TOTAL_STEPS, "preempted": False, "process": i} for i in range(2)]
    assert checkpoint_steps(workdir) == [stop, TOTAL_STEPS]
    for a, b in zip(final_params(two_hosts), final_params(workdir), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


def _wait_until_delivered(pid: int, sig: signal.Signals, timeout_s: float = 60) -> None:
    """Waits until `sig` is no longer pending for process `pid` (its handler has run at the C
    level, so the Python handler runs at the process' next bytecode), from /proc/PID/status."""
    bit = 1 << (int(sig) - 1)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = Path(f"/proc/{pid}/status").read_text().splitlines()
        pending = {k: int(v, 16) for k, v in (line.split(":\t") for line in status
                                              if line.startswith(("SigPnd", "ShdPnd")))}
        if not any(v & bit for v in pending.values()):
            return
        time.sleep(0.01)
    pytest.fail(f"{sig.name} stayed pending for process {pid}")

"""No orphaned workers: every long command, signalled during its parallel phase, leaves no
process behind, and a worker whose parent was killed exits by itself.

Each command is started as a subprocess; once it has worker processes (its parallel phase) it is
sent SIGTERM (or SIGINT), and every process that descended from it must be gone a few seconds
later. Descendants are read from /proc (Linux)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a live process, None when it is gone (zombies count as gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    state, ppid = text.rsplit(")", 1)[1].split()[:2]
    return None if state in "ZX" else (state, int(ppid))


def descendants(pid: int) -> set[int]:
    """Pids of every live process below `pid`."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None:
                children.setdefault(st[1], []).append(int(entry.name))
    out, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def workers_of(pid: int) -> set[int]:
    """The multiprocessing workers (spawned, `spawn_main`) among `pid`'s descendants."""
    out = set()
    for p in descendants(pid):
        try:
            if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes():
                out.add(p)
        except OSError:
            pass
    return out


def _ignores_sigterm(pid: int) -> bool:
    """Whether a live process ignores SIGTERM (its SigIgn mask in /proc/PID/status)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next(line.split()[1] for line in status.splitlines() if line.startswith("SigIgn:"))
    return bool(int(mask, 16) & (1 << (signal.SIGTERM - 1)))


def _env() -> dict[str, str]:
    return dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(REPO))


def left_after(pids: set[int] | list[int], timeout_s: float = 10.0) -> list[int]:
    """The processes of `pids` still alive after waiting up to `timeout_s` for them to go."""
    deadline = time.monotonic() + timeout_s
    while any(_stat(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    return [p for p in pids if _stat(p)]


@contextlib.contextmanager
def reaped(proc: subprocess.Popen) -> Iterator[subprocess.Popen]:
    """Kills `proc` and everything below it on the way out, whatever the test asserted."""
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in descendants(proc.pid):
            os.kill(p, signal.SIGKILL)


def signal_in_parallel_phase(cmd: list[str], cwd: Path, workers: int = 2,
                             sig: int = signal.SIGTERM, timeout_s: float = 240.0,
                             group: bool = False, stderr: list[str] | None = None) -> int:
    """Starts `cmd`, waits until it has `workers` worker processes, sends `sig` (to the whole
    process group where `group`, as a scheduler does) and checks that the command and all its
    descendants are gone within 10 s; returns the exit status (and appends its stderr to
    `stderr` when given)."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=group)
    with reaped(proc):
        deadline = time.monotonic() + timeout_s
        seen: set[int] = set()
        while len(seen) < workers:
            assert proc.poll() is None, f"{cmd} ended before its parallel phase: " \
                                        f"{proc.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, f"{cmd}: no {workers} workers in {timeout_s} s"
            seen = workers_of(proc.pid)
            time.sleep(0.2)
        time.sleep(0.5)
        seen |= descendants(proc.pid)
        if group:
            # Workers ignore SIGTERM once their initializer has run; before that a group
            # signal kills one (and the parent reports that as the signal, spawn_pool).
            while not all(_ignores_sigterm(p) for p in workers_of(proc.pid)):
                assert time.monotonic() < deadline, f"{cmd}: workers never ignore SIGTERM"
                time.sleep(0.1)
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        code = proc.wait(timeout=60)
        if stderr is not None:
            stderr.append(proc.stderr.read())
        left = left_after(seen)
        assert not left, f"{cmd}: processes left after {signal.Signals(sig).name}: {left}"
        return code


def test_a_worker_exits_when_its_parent_is_killed(tmp_path):
    """SIGKILL runs no cleanup in the parent: the workers' watchdog must end them."""
    script = textwrap.dedent("""
        import os, sys, time
        from fsnet_jax.runtime.worker_pools import spawn_pool
        with spawn_pool(2) as pool:
            futures = [pool.submit(time.sleep, 120) for _ in range(2)]
            while len(pool._processes) < 2:
                time.sleep(0.1)
            print(" ".join(str(p) for p in pool._processes), flush=True)
            time.sleep(120)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], env=_env(), cwd=tmp_path,
                            stdout=subprocess.PIPE, text=True)
    with reaped(proc):
        workers = [int(p) for p in proc.stdout.readline().split()]
        assert len(workers) == 2 and all(_stat(p) for p in workers)
        time.sleep(1.0)  # the workers are up (their initializer ran before the first task)
        proc.kill()
        proc.wait()
        assert not left_after(workers), "workers outlived their killed parent"


def test_synth_and_build_pools_leave_no_workers(tmp_path):
    cli = [sys.executable, "-m", "fsnet_jax.cli"]
    small = ["--layout", "pairs", "--size", "96", "72", "--no-progress"]
    code = signal_in_parallel_phase(cli + ["synth", "--out", str(tmp_path / "big"),
                                           "--scenes", "200", "--pairs-per-scene", "2",
                                           "--workers", "2"] + small, tmp_path)
    assert code != 0
    # A small data set, generated serially, for build-pools.
    subprocess.run(cli + ["synth", "--out", str(tmp_path / "data"), "--scenes", "2",
                          "--pairs-per-scene", "4"] + small,
                   env=_env(), cwd=tmp_path, check=True, capture_output=True, timeout=300)
    data = tmp_path / "data"
    code = signal_in_parallel_phase(
        cli + ["build-pools", "--dataset", "pairs", "--pairs-file", str(data / "pairs_with_gt.txt"),
               "--images", str(data / "images"), "--out", str(tmp_path / "pools"),
               "--num", "2000", "--workers", "2", "--no-progress"], tmp_path, sig=signal.SIGINT)
    assert code != 0


def test_a_signal_to_the_whole_group_stops_cleanly(tmp_path):
    """SIGTERM to every process of the command (Slurm's scancel, `timeout`): the workers leave
    the stop to their parent, which exits as interrupted instead of with a BrokenProcessPool."""
    err: list[str] = []
    code = signal_in_parallel_phase(
        [sys.executable, "-m", "fsnet_jax.cli", "synth", "--out", str(tmp_path / "big"),
         "--scenes", "200", "--pairs-per-scene", "2", "--workers", "2", "--layout", "pairs",
         "--size", "96", "72", "--no-progress"], tmp_path, group=True, stderr=err)
    assert code == 130, err[0][-2000:]
    assert "Traceback" not in err[0] and "BrokenProcessPool" not in err[0], err[0][-2000:]


def test_train_and_evaluate_leave_no_workers(tmp_path):
    # train.py generating its synthetic data (the case of the issue), then evaluate.py building
    # its embedded benchmark.
    code = signal_in_parallel_phase(
        [sys.executable, str(REPO / "train.py"), "--config", str(REPO / "configs/synthetic_cpu.py"),
         "--workdir", str(tmp_path / "run"), "--config.progress=False",
         "--config.data.synthetic.workers=2"], tmp_path)
    assert code != 0
    code = signal_in_parallel_phase(
        [sys.executable, str(REPO / "evaluate.py"), "--cache", str(tmp_path / "cache"),
         "--workers", "2", "--no-progress"], tmp_path)
    assert code != 0


def _native_thread_counts() -> dict[str, int]:
    import cv2
    import threadpoolctl

    counts = {p["internal_api"]: p["num_threads"] for p in threadpoolctl.threadpool_info()}
    return {**counts, "opencv": cv2.getNumThreads()}


def test_workers_run_native_libraries_on_one_thread():
    """Each worker of a pool sized to the cores must not start a BLAS pool sized to them too
    (rendering ran 2.4x slower so)."""
    from fsnet_jax.runtime.worker_pools import spawn_pool

    with spawn_pool(1) as pool:
        counts = pool.submit(_native_thread_counts).result(timeout=60)
    assert counts["opencv"] == 1
    assert counts.get("openblas", 1) == 1 and counts.get("mkl", 1) == 1, counts
    assert len(counts) >= 2, f"no BLAS found in the worker: {counts}"


_CHILD = textwrap.dedent("""
    import signal, sys, time
    mode = sys.argv[1]
    asked = []
    def on_term(signum, frame):  # records, as train.py's preemption handler does
        asked.append(signum)
        with open("child_sigterms", "a") as f:
            f.write("SIGTERM\\n")
    signal.signal(signal.SIGTERM, on_term)
    print("child up", flush=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (asked and mode == "polite"):
        time.sleep(0.05)
    time.sleep(1.0)  # a checkpoint being saved: a second SIGTERM would arrive now
    sys.exit(3)
""")


def _run_command_parent(mode: str, stop_timeout_s: float) -> str:
    return textwrap.dedent(f"""
        import sys
        from fsnet_jax.errors import Terminated
        from fsnet_jax.runtime.worker_pools import run_command
        try:
            run_command([sys.executable, "-c", {_CHILD!r}, {mode!r}],
                        stop_timeout_s={stop_timeout_s}, poll_s=0.05, stdout=sys.stdout)
        except Terminated:
            print("parent: terminated", flush=True)
            sys.exit(143)
    """)


@pytest.mark.parametrize("mode, group", [("polite", False), ("stubborn", False),
                                         ("polite", True)])
def test_run_command_stops_its_child_when_the_parent_is_signalled(tmp_path, mode, group):
    """SIGTERM to a command that runs another (`learning_recipe.py` runs `train.py`), to it alone
    or to its whole process group (a scheduler): the child gets exactly one SIGTERM (`train.py`
    takes a second as "stop now"), is killed when it does not exit in time, and the parent
    then fails."""
    proc = subprocess.Popen([sys.executable, "-c", _run_command_parent(mode, 2.0)], env=_env(),
                            cwd=tmp_path, stdout=subprocess.PIPE, text=True,
                            start_new_session=group)
    with reaped(proc):
        assert proc.stdout.readline().strip() == "child up"
        children = descendants(proc.pid)
        assert children
        if group:
            os.killpg(proc.pid, signal.SIGTERM)
        else:
            proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 143
        assert proc.stdout.read().strip() == "parent: terminated"
        assert (tmp_path / "child_sigterms").read_text().split() == ["SIGTERM"]
        assert not left_after(children, timeout_s=0.0), "the child outlived its parent"


def test_a_second_signal_kills_the_child_at_once(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", _run_command_parent("stubborn", 600.0)],
                            env=_env(), cwd=tmp_path, stdout=subprocess.PIPE, text=True)
    with reaped(proc):
        assert proc.stdout.readline().strip() == "child up"
        children = descendants(proc.pid)
        proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        while not (tmp_path / "child_sigterms").exists():
            assert time.monotonic() < deadline, "the child got no SIGTERM"
            time.sleep(0.05)
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 143
        assert time.monotonic() - start < 10  # not the 600 s the child was given
        assert not left_after(children, timeout_s=0.0), "the child outlived its parent"


def test_run_command_returns_like_subprocess_run(tmp_path):
    from fsnet_jax.runtime.worker_pools import run_command

    # More output than a pipe buffer holds: a plain wait() on a captured child would hang.
    big = [sys.executable, "-c", "import sys; sys.stdout.write('x' * 300000); sys.exit(4)"]
    done = run_command(big, capture_output=True, text=True, poll_s=0.05)
    assert done.returncode == 4 and len(done.stdout) == 300000 and done.stderr == ""
    with pytest.raises(subprocess.CalledProcessError):
        run_command(big, capture_output=True, check=True)
    assert run_command([sys.executable, "-c", "pass"], cwd=tmp_path).returncode == 0


def test_a_sweep_signalled_as_a_group_passes_one_sigterm_to_its_runs(tmp_path):
    """The sweep runner's children (train.py runs) in sessions of their own: a scheduler's
    SIGTERM to the whole group reaches each run once, from the sweep, which waits for it."""
    parent = textwrap.dedent(f"""
        import signal, sys
        from pathlib import Path
        from fsnet_jax.training.sweep.plan import Run
        from fsnet_jax.training.sweep.run import run_all
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))  # the CLI's
        run = Run("a", (), 0, Path("sweep/runs/a"), "")
        run_all([run], {{"a": [sys.executable, "-c", {_CHILD!r}, "polite"]}}, 1, [])
    """)
    proc = subprocess.Popen([sys.executable, "-c", parent], env=_env(), cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    with reaped(proc):
        deadline = time.monotonic() + 60
        log = tmp_path / "sweep" / "runs" / "a" / "train.log"
        while not (log.is_file() and "child up" in log.read_text()):
            assert proc.poll() is None, proc.stderr.read()[-2000:]
            assert time.monotonic() < deadline, "the run never started"
            time.sleep(0.05)
        children = descendants(proc.pid)
        # Out of the group's reach: a group signal and the sweep's own SIGTERM could otherwise
        # both arrive (they coalesce only when close enough in time).
        assert all(os.getsid(c) != os.getsid(proc.pid) for c in children)
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=60) == 143
        assert (tmp_path / "child_sigterms").read_text().split() == ["SIGTERM"]
        assert not left_after(children, timeout_s=0.0), "a run outlived the sweep"

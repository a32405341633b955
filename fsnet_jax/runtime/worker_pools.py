"""Spawned worker processes, and child commands, that never outlive the command that started them.

Every parallel phase of a long command (synthetic generation, pool building, the training input
pipeline) runs in spawned processes; forked ones would inherit JAX's threads, which do not survive a
fork. Three ways a worker could be left behind, and what closes each:
- the parent is signalled (SIGTERM from a scheduler, Ctrl-C): `spawn_pool` turns SIGTERM and
  SIGINT into exceptions in the main thread (`stop_on_signals`) and kills its workers on the way
  out; a signal to the whole process group (Ctrl-C, a scheduler's SIGTERM to every process of
  a job) is ignored by `spawn_pool`'s workers, so that the parent's stop is the clean one;
- the parent fails (any exception, including a failed task): the same path;
- the parent dies without running any code (SIGKILL, OOM killer): each worker runs
  `watch_parent`, a thread that ends the worker as soon as it has been re-parented.
`PR_SET_PDEATHSIG` is not used: it fires when the *thread* that started the worker exits, and
both `ProcessPoolExecutor` and grain start workers from helper threads.
Commands that run other commands (the benchmarks that time `train.py` or one case a process)
start them with `run_command`, which stops the child before the parent goes.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

from fsnet_jax.errors import Terminated

# How often a worker checks that its parent is alive, seconds.
PARENT_POLL_S = 0.5


def watch_parent(poll_s: float = PARENT_POLL_S) -> None:
    """Ends this process (exit status 1) once its parent has died; call it in a worker.

    A daemon thread compares `os.getppid()` with the process that spawned this one (known to
    multiprocessing from the start, so a parent that died while this worker was still importing is
    caught too): an orphan is re-parented to init (or a subreaper), so a changed parent means the
    original one is gone.
    """
    spawner = multiprocessing.parent_process()
    parent = spawner.pid if spawner is not None else os.getppid()
    if os.getppid() != parent:
        os._exit(1)

    def poll() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)  # no cleanup: nobody is left to receive this worker's results

    threading.Thread(target=poll, name="fsnet-parent-watchdog", daemon=True).start()


def single_threaded_native_libraries() -> None:
    """Limits OpenCV and the BLAS / OpenMP pools (OpenBLAS, MKL: `threadpoolctl`) of this
    process to one thread each.

    A worker is one of a pool sized to the cores; each native pool sized to the cores as well
    oversubscribes them: rendering synthetic scenes in 2 workers on 2 cores took 1.04 s a scene
    with OpenBLAS' default threads and 0.44 s with one (its small matrix products spin
    threads that wait for each other; `benchmarks/data_throughput.py --recipe`, BENCHMARKS.md).
    """
    import cv2
    import threadpoolctl

    cv2.setNumThreads(1)
    threadpoolctl.threadpool_limits(1)  # called, not entered: the limit stays for the process


def _initialize_worker(initializer: Callable[..., None] | None, initargs: tuple,
                       ignore_sigterm: bool = False) -> None:
    watch_parent()
    # Ctrl-C reaches the whole process group: the parent decides what stops (and stops us).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if ignore_sigterm:
        # So does a scheduler's SIGTERM to every process of a job (Slurm's scancel, `timeout`):
        # a worker that died of it would surface in the parent as a BrokenProcessPool
        # traceback instead of its clean stop. `kill_workers` uses SIGKILL.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    single_threaded_native_libraries()  # the workers are the parallelism
    if initializer is not None:
        initializer(*initargs)


def initialize_worker(*_: Any) -> None:
    """Worker set-up for pools that are not `spawn_pool` (grain's `worker_init_fn`): the
    parent-death watchdog and single-threaded native libraries."""
    _initialize_worker(None, ())


_RECEIVED: list[int] = []  # signals recorded by `stop_on_signals`, oldest first


def check_signals() -> None:
    """Raises `Terminated` (SIGTERM) or KeyboardInterrupt (SIGINT) if one arrived within a
    `stop_on_signals` block."""
    if _RECEIVED:
        signum = _RECEIVED[0]
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(f"signal {signal.Signals(signum).name}")


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within the block, SIGTERM and SIGINT are recorded and `check_signals` (which
    `as_completed` calls) raises them as `Terminated` / KeyboardInterrupt in the main thread, so
    `except` / `finally` clauses run; the previous handlers are restored on exit.

    The handler does not raise itself: a Python signal handler runs wherever the main thread is,
    including inside a garbage-collection callback (JAX registers one), where an exception is
    printed and dropped. Outside the main thread this does nothing (only it receives signals).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        _RECEIVED.append(signum)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    mark = len(_RECEIVED)  # an enclosing block's signals stay recorded for it
    try:
        yield
        check_signals()
    finally:
        for sig, handler_before in previous.items():
            signal.signal(sig, handler_before)
        del _RECEIVED[mark:]


def kill_workers(pool: cf.ProcessPoolExecutor, timeout_s: float = 5.0) -> None:
    """Kills the pool's worker processes now and waits for them (up to `timeout_s`)."""
    # ProcessPoolExecutor has no public way to stop running tasks before Python 3.14
    # (terminate_workers); its process table is the only handle on them.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for p in processes:
        with contextlib.suppress(Exception):
            p.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    deadline = time.monotonic() + timeout_s
    for p in processes:
        with contextlib.suppress(Exception):
            p.join(max(deadline - time.monotonic(), 0.0))
    # The executor's manager thread closes its wake-up pipe on the way out; the interpreter's
    # exit hook writes to that pipe while the thread lives, and a close between its check and
    # its write prints "Exception ignored ... Bad file descriptor" after the command's own
    # message. Once the thread has ended, the hook finds the pipe closed and leaves it.
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        with contextlib.suppress(Exception):
            manager.join(max(deadline - time.monotonic(), 0.0))


def as_completed(futures: Iterable[cf.Future], poll_s: float = PARENT_POLL_S
                 ) -> Iterator[cf.Future]:
    """`concurrent.futures.as_completed` that wakes every `poll_s` seconds to `check_signals`.

    A signal's Python handler runs only when the main thread executes bytecode; a main thread
    blocked in a wait without timeout (as in `cf.as_completed`) would notice SIGTERM / SIGINT only
    once a task finishes, minutes later.
    """
    pending = set(futures)
    while pending:
        check_signals()
        done, pending = cf.wait(pending, timeout=poll_s, return_when=cf.FIRST_COMPLETED)
        yield from done


@contextlib.contextmanager
def spawn_pool(workers: int, initializer: Callable[..., None] | None = None,
               initargs: tuple = (), max_tasks_per_child: int | None = None
               ) -> Iterator[cf.ProcessPoolExecutor]:
    """A `ProcessPoolExecutor` of `workers` spawned processes that cannot be orphaned.

    On leaving the block normally the pool is shut down (waiting for its tasks); on any exception,
    SIGINT or SIGTERM (`stop_on_signals`) its workers are killed first, then the exception
    propagates. Each worker runs `watch_parent` and then `initializer(*initargs)`, and ignores
    SIGINT and SIGTERM (the parent stops them). Wait for results with `as_completed` (or
    `cf.wait` with a timeout, then `check_signals`), and let a `BrokenProcessPool` propagate: it
    is what brings the remaining workers to `kill_workers` (the executor's own clean-up would
    wait for their tasks, since they ignore its SIGTERM).

    Args:
      workers: number of processes (>= 1).
      initializer, initargs: per-worker set-up, as for ProcessPoolExecutor.
      max_tasks_per_child: replace a worker after this many tasks (Python >= 3.11; None = never).
    """
    extra = {}
    if max_tasks_per_child is not None and sys.version_info >= (3, 11):
        extra["max_tasks_per_child"] = int(max_tasks_per_child)
    pool = cf.ProcessPoolExecutor(max_workers=int(workers),
                                  mp_context=multiprocessing.get_context("spawn"),
                                  initializer=_initialize_worker,
                                  initargs=(initializer, tuple(initargs), True), **extra)
    with stop_on_signals():
        try:
            yield pool
            pool.shutdown(wait=True)
        except BaseException:
            kill_workers(pool)
            # A group-wide SIGTERM can reach a worker still starting up (before it ignores
            # SIGTERM): the pool then breaks, and the signal, not the broken pool, is the cause.
            check_signals()
            raise


def run_command(cmd: Sequence[str], stop_timeout_s: float = 60.0, poll_s: float = PARENT_POLL_S,
                **popen_kwargs: Any) -> subprocess.CompletedProcess:
    """`subprocess.run(cmd, **popen_kwargs)` whose child does not outlive a signalled parent.

    A SIGTERM or SIGINT to this process (`stop_on_signals`) sends SIGTERM to the child, waits up
    to `stop_timeout_s` seconds for it to exit (`train.py` finishes its step and saves a
    checkpoint, so a rerun resumes), kills it after that or at a second signal, and then raises
    `Terminated` / KeyboardInterrupt here. Without this, a SIGTERM from a scheduler or `kill`
    ends the parent only and leaves the child running. The child runs in a session of its own
    (`start_new_session`): a signal to the terminal's or the job's process group reaches the
    parent alone, which passes on one SIGTERM (`train.py` takes a second one as "stop now").

    Args:
      cmd: the command, as for `subprocess.Popen`.
      stop_timeout_s: seconds the child gets to exit after SIGTERM before it is killed.
      poll_s: how often the wait wakes to look for a signal, seconds.
      popen_kwargs: `subprocess.Popen` arguments (`stdout`, `capture_output=True`, `text`,
        `env`, `cwd`, ...); `check=True` raises `CalledProcessError` on a non-zero exit.

    Returns:
      The `CompletedProcess` (`returncode`, and `stdout` / `stderr` where captured).
    """
    check = bool(popen_kwargs.pop("check", False))
    if popen_kwargs.pop("capture_output", False):
        popen_kwargs.update(stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    popen_kwargs.setdefault("start_new_session", True)
    with stop_on_signals():
        signals_before = len(_RECEIVED)
        proc = subprocess.Popen(list(cmd), **popen_kwargs)
        try:
            while True:
                try:
                    # communicate, not wait: it keeps draining captured output.
                    out, err = proc.communicate(timeout=poll_s)
                    break
                except subprocess.TimeoutExpired:
                    check_signals()
        except BaseException:
            if proc.poll() is None:
                proc.terminate()
                deadline = time.monotonic() + stop_timeout_s
                while proc.poll() is None:
                    if time.monotonic() > deadline or len(_RECEIVED) > signals_before + 1:
                        proc.kill()
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        proc.communicate(timeout=poll_s)  # drains captured output meanwhile
            raise
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    if check:
        done.check_returncode()
    return done

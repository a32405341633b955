"""Coordination of the processes of a training job: `jax.distributed` start-up, barriers, and
preemption (SIGTERM / SIGINT -> a checkpoint at a step every process agrees on)."""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable
from typing import Any

import jax
import orbax.checkpoint as ocp

log = logging.getLogger(__name__)


def maybe_initialize_distributed() -> bool:
    """Calls `jax.distributed.initialize` when the environment describes a multi-process job.

    Triggered by JAX_COORDINATOR_ADDRESS (with JAX_NUM_PROCESSES and JAX_PROCESS_ID) or by
    FSNET_DISTRIBUTED=1 (auto-detection on TPU pods, SLURM, ...). Returns whether it initialised.
    """
    # Not jax.process_count(): it would start the XLA backend, after which initialize() fails.
    if jax.distributed.is_initialized():
        return False
    address = os.environ.get("JAX_COORDINATOR_ADDRESS")
    if address:
        jax.distributed.initialize(
            coordinator_address=address,
            num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
            process_id=int(os.environ["JAX_PROCESS_ID"]))
        return True
    if os.environ.get("FSNET_DISTRIBUTED") == "1":
        jax.distributed.initialize()
        return True
    return False


# A process of a multi-process job may wait this long for the others at a barrier, seconds: the
# chief may be generating the synthetic data set meanwhile.
BARRIER_TIMEOUT_S = 24 * 3600


def wait_for_every_process(name: str, timeout_s: float = BARRIER_TIMEOUT_S) -> None:
    """Blocks until every process of the job has called this with the same (unique) `name`; a
    no-op in a single-process run.

    A barrier of the coordination service (`jax.distributed`'s client), not a device
    collective: the first collective between a set of devices waits only 30 s for every process
    to join it (gloo's rendezvous on the CPU), so a collective must never be the first thing
    one process reaches after the others did something long (compiling, generating data).
    """
    if jax.process_count() > 1:
        ocp.multihost.get_barrier_sync_fn()(key=f"fsnet_jax:{name}",
                                            timeout_ms=int(timeout_s * 1000))



class PreemptionRequest:
    """SIGTERM / SIGINT during training -> stop at a step boundary every process agrees on.

    Within the `with` block the first SIGTERM or SIGINT only sets a flag (the current step
    finishes); a second one stops at once (KeyboardInterrupt, or death by SIGTERM) for a user who
    does not want to wait. `agreed()` is True on every process at the same step once any
    process has been signalled before it: one process alone reads its flag; several reduce
    their flags with `any_process` (`StateSetup.any_process`: one compiled max over every
    device, called by every process after every step).

    The handler only records the signal, whatever the main thread is doing (waiting in a
    collective, compiling, writing a checkpoint): the decision is taken at the next
    `agreed()`, so every process reaches the same collectives in the same order.
    JAX's own `multihost_utils.reached_preemption_sync_point` listens for SIGTERM in C++ (a
    handler that `jax.distributed.initialize` installs and this one replaces while active) and
    knows nothing of SIGINT or of a Python handler, so the flag is reduced here instead.

    Args:
      any_process: flag -> whether any process' flag is set (a collective); default: this
        process' flag alone.
    """

    def __init__(self, any_process: Callable[[bool], bool] = bool):
        self.signal: str | None = None
        self.any_process = any_process
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> PreemptionRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handle(self, signum, frame) -> None:
        if self.signal is not None:  # the second one: stop now (grain's workers follow)
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
        self.signal = signal.Signals(signum).name
        log.warning("%s received: finishing the current step, then saving a checkpoint",
                    self.signal)

    def agreed(self) -> bool:
        """Whether every process stops now (a collective when there are several)."""
        return self.any_process(self.signal is not None)


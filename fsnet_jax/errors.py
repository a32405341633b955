"""Exceptions for bad user input, and the exit codes every command shares.

`InputError` is a `ValueError` whose message names the offending file or argument and what was
expected; every command (`fsnet-jax ...`, `train.py`, `evaluate.py`, the sweep) prints it without
a traceback and exits with status 2. The exit codes, the same for every command:

- 0 (`EXIT_OK`): success.
- 1 (`EXIT_NO_ANSWER`): the inputs were fine but the computation found no answer: `estimate`
  when estimation fails, `select` on an empty pool, a training run that diverged, a sweep with a
  failed run.
- 2 (`EXIT_BAD_INPUT`): bad input or environment: a missing or malformed file, a bad argument,
  an output that cannot be written (checked before the work starts); also argparse's own usage
  errors.
- 130 (`EXIT_INTERRUPTED`): interrupted (Ctrl-C, SIGTERM during a parallel phase or a child
  command, or a second SIGTERM during training).
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable

EXIT_OK = 0
EXIT_NO_ANSWER = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class InputError(ValueError):
    """Bad user input: a file or argument that is missing, unreadable or of the wrong shape."""


class CheckpointError(InputError):
    """A checkpoint that cannot be read, refuses to load safely, or does not match the model."""


class InputWarning(UserWarning):
    """Input that is used, but probably not what the user meant (matches outside the images,
    rows dropped for NaN); commands print it as `prog: warning: ...`."""


def check_at_least(flag: str, value: float | None, low: float) -> None:
    """InputError `FLAG: expected >= LOW, got VALUE` when `value` is below `low` (None passes: a
    flag that was not given)."""
    if value is not None and value < low:
        raise InputError(f"{flag}: expected >= {low}, got {value}")


def check_pixels(flag: str, value: float) -> None:
    """InputError naming `flag` unless `value` is a positive, finite number of pixels."""
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{flag}: expected a positive number of pixels, got {value}")


class Terminated(Exception):  # noqa: N818 - named for the signal, like KeyboardInterrupt
    """SIGTERM arrived while a `runtime.worker_pools.stop_on_signals` block was running."""


def describe_os_error(err: OSError) -> str:
    """'PATH: reason' for an OSError, naming the file it was about where it says."""
    reason = err.strerror or str(err) or type(err).__name__
    if err.filename is not None:
        return f"{err.filename}: {reason}"
    return reason


def run_reporting_errors(prog: str, command: Callable[[], int | None]) -> int:
    """Runs `command` and returns its exit code; an `InputError` or an `OSError` (a file that
    vanished, a full disk) is printed as `prog: error: ...` on stderr and gives EXIT_BAD_INPUT,
    Ctrl-C or SIGTERM (`Terminated`) gives EXIT_INTERRUPTED. `InputWarning`s are printed as
    `prog: warning: ...`."""

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, InputWarning):
            print(f"{prog}: warning: {message}", file=sys.stderr)
        else:
            default_show(message, category, filename, lineno, file, line)

    default_show = warnings.showwarning
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", InputWarning)
            warnings.showwarning = show
            return int(command() or EXIT_OK)
    except InputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
    except OSError as err:
        print(f"{prog}: error: {describe_os_error(err)}", file=sys.stderr)
    except (Terminated, KeyboardInterrupt) as err:
        print(f"{prog}: interrupted ({str(err) or 'SIGINT'})", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_BAD_INPUT

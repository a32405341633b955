"""Exceptions for bad user input.

`InputError` is a `ValueError` whose message names the offending file or argument and what was
expected; the CLI prints it without a traceback and exits with status 2.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input: a file or argument that is missing, unreadable or of the wrong shape."""


class CheckpointError(InputError):
    """A checkpoint that cannot be read, refuses to load safely, or does not match the model."""

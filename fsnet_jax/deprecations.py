"""Old spellings of renamed names, accepted with a `DeprecationWarning`.

One convention holds across the API, the command line and the JSON files: the two views of a
pair are 0 and 1 (`kpts0`, `K0`, `image0`; `--image0`, `--K0`; `"image0"`), as in the estimator,
and each method has one name (`fsnet_candidate_filter`, as `evaluate.py` calls it). The names
below were public before that and still work, with a warning that says what to write instead.
"""

from __future__ import annotations

import argparse
import functools
import sys
import warnings
from collections.abc import Callable
from typing import Any

# Old method name -> the one name it has now (the estimator, `fsnet-jax estimate --method`,
# `evaluate.py --methods`).
RENAMED_METHODS = {
    "fsnet_candidates": "fsnet_candidate_filter",
    "estimator_fsnet_candidates": "estimator_fsnet_candidate_filter",
}


def warn_renamed(old: str, new: str, what: str = "name", stacklevel: int = 3) -> None:
    """A `DeprecationWarning`: `old` is now called `new`."""
    warnings.warn(f"{what} {old!r} is deprecated; use {new!r}", DeprecationWarning,
                  stacklevel=stacklevel)


def canonical_method(name: str) -> str:
    """`name`, or the current name of a renamed method (with a DeprecationWarning)."""
    new = RENAMED_METHODS.get(name)
    if new is None:
        return name
    warn_renamed(name, new, "method", stacklevel=4)
    return new


def renamed_keywords(**old_to_new: str) -> Callable:
    """Decorator: keyword arguments under their old names are passed under the new ones, with a
    DeprecationWarning (a TypeError when both spellings are given)."""

    def decorate(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            for old, new in old_to_new.items():
                if old in kwargs:
                    if new in kwargs:
                        raise TypeError(f"{fn.__qualname__}: got both {old!r} (deprecated) and "
                                        f"{new!r}")
                    warn_renamed(old, new, f"{fn.__qualname__}: argument")
                    kwargs[new] = kwargs.pop(old)
            return fn(*args, **kwargs)

        return wrapper

    return decorate


class _DeprecatedFlag(argparse.Action):
    """Stores like `store`; said under an old option string, warns on stderr first (command
    lines do not show DeprecationWarnings by default)."""

    def __init__(self, option_strings, dest, new=None, old=(), **kwargs):
        self.new, self.old = new, tuple(old)
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        if option_string in self.old:
            print(f"{parser.prog}: warning: {option_string} is deprecated; use {self.new}",
                  file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_renamed_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup, new: str,
                         *old: str, **kwargs: Any) -> argparse.Action:
    """`parser.add_argument(new, **kwargs)` that also accepts the `old` option strings, with a
    warning. `dest` follows `new` (`--K0` -> `K0`); the help lists the old spellings."""
    kwargs.setdefault("dest", new.lstrip("-").replace("-", "_"))
    if kwargs.get("help") and kwargs["help"] is not argparse.SUPPRESS:
        kwargs["help"] += f" (formerly {', '.join(old)})"
    return parser.add_argument(new, *old, action=_DeprecatedFlag, new=new, old=old, **kwargs)


def choice_with_renames(choices: tuple[str, ...], flag: str) -> Callable[[str], str]:
    """An argparse `type` for a method flag: the current names, or a renamed one (a warning on
    stderr, then its new name); argparse reports anything else against `flag`."""

    def parse(value: str) -> str:
        new = RENAMED_METHODS.get(value)
        if new is not None and new in choices:
            print(f"fsnet-jax: warning: {flag} {value} is deprecated; use {flag} {new}",
                  file=sys.stderr)
            return new
        if value not in choices:
            raise argparse.ArgumentTypeError(
                f"invalid choice: {value!r} (choose from {', '.join(choices)})")
        return value

    parse.__name__ = flag
    return parse

"""The `fsnet-jax` command line: one subcommand per module under `fsnet_jax.commands`.

Each command module exposes `register(subparsers)`, which adds its parser and sets `func`, a
callable taking the parsed arguments and returning the process exit code. Heavy imports (JAX,
OpenCV) live inside the command functions so that `fsnet-jax --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from fsnet_jax.errors import InputError

# Subcommand modules, in the order `--help` lists them.
COMMAND_MODULES = (
    "fsnet_jax.commands.score",
    "fsnet_jax.commands.convert",
    "fsnet_jax.commands.hypotheses",
    "fsnet_jax.commands.select",
    "fsnet_jax.commands.synth",
    "fsnet_jax.commands.build_pools",
    "fsnet_jax.commands.estimate",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fsnet-jax",
        description="FSNet: two-view geometry scoring without correspondences (JAX/Flax).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (InputError, FileNotFoundError) as err:
        print(f"fsnet-jax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

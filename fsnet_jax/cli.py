"""The `fsnet-jax` command line: one subcommand per module under `fsnet_jax.commands`, plus the
training and evaluation entry points (`train`, `evaluate`, `sweep`, `validate`).

Each command module exposes `add_arguments(parser)` and `run(args)`, which returns the process
exit code; the second paragraph of its docstring is the command's `--help` description, and its
one-line help is in `COMMANDS` below. The forwarded commands
keep their own parsers (absl flags with `--config.KEY=VALUE` overrides for `train`, the sweep's
grid syntax) and get the rest of the command line; `train.py`, `evaluate.py`,
`python -m fsnet_jax.training.sweep` and `python -m fsnet_jax.training.validation` call the same
functions. Heavy imports (JAX, OpenCV) live inside the command functions so that
`fsnet-jax --help` stays fast. Exit codes, the same for every command: `fsnet_jax.errors`
(0 success, 1 no answer, 2 bad input or environment, 130 interrupted).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from fsnet_jax.errors import run_reporting_errors

# Commands parsed here, in the order `--help` lists them: name -> (module, help).
COMMANDS = {
    "score": ("fsnet_jax.commands.score",
              "score fundamental/essential hypotheses of an image pair with FSNet"),
    "convert": ("fsnet_jax.commands.convert",
                "convert an official FSNet .pth to an orbax checkpoint directory"),
    "hypotheses": ("fsnet_jax.commands.hypotheses",
                   "make the hypothesis pool (F or E) of one image pair"),
    "select": ("fsnet_jax.commands.select",
               "select the best hypothesis of a pool (RANSAC / MAGSAC++) and refine it"),
    "synth": ("fsnet_jax.commands.synth",
              "generate synthetic indoor scenes with exact ground truth"),
    "build-pools": ("fsnet_jax.commands.build_pools",
                    "build hypothesis pools for a pairs file, ScanNet or MegaDepth"),
    "estimate": ("fsnet_jax.commands.estimate",
                 "estimate E (with --K0/--K1) or F of one image pair from its matches"),
}

# Commands with parsers of their own: name -> (module, its `main(argv, prog=...)`, help).
FORWARDED_COMMANDS = {
    "train": ("fsnet_jax.commands.train", "train FSNet from a config file (as train.py)"),
    "evaluate": ("fsnet_jax.evaluation.cli",
                 "the paper's tables and analyses on hypothesis pools (as evaluate.py)"),
    "sweep": ("fsnet_jax.training.sweep",
              "a grid of training runs with paired statistics (the loss ablation)"),
    "validate": ("fsnet_jax.training.validation",
                 "selection metrics of a trained run's exported model on validation pools"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fsnet-jax",
        description="FSNet: two-view geometry scoring without correspondences (JAX/Flax).",
        epilog="Exit status: 0 success, 1 the computation found no answer (estimate failed, "
        "empty pool in select, diverged training), 2 bad input or environment (including an "
        "output that cannot be written, checked before the work), 130 interrupted.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        # argparse rewraps a description: the docstring's line breaks do not show. (None under
        # `python -OO`, which strips docstrings.)
        paragraphs = (module.__doc__ or "").split("\n\n")
        description = paragraphs[1] if len(paragraphs) > 1 else None
        p = sub.add_parser(name, help=help_text, description=description)
        module.add_arguments(p)
        p.set_defaults(func=module.run)
    for name, (_, help_text) in FORWARDED_COMMANDS.items():
        # Listed here for --help; `main` hands their arguments to their own parsers.
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    if argv and argv[0] in FORWARDED_COMMANDS:
        module = importlib.import_module(FORWARDED_COMMANDS[argv[0]][0])
        return int(module.main(argv[1:], prog=f"fsnet-jax {argv[0]}") or 0)
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_reporting_errors(f"fsnet-jax {args.command}", lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())

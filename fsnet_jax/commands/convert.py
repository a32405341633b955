"""`fsnet-jax convert IN.pth OUT_DIR`: an official checkpoint to orbax + config.json."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "convert", help="convert an official FSNet .pth to an orbax checkpoint directory",
        description="Reads an official PyTorch FSNet state dict (without PyTorch and without "
        "executing any code from it), maps it to Flax variables and writes OUT_DIR/config.json "
        "and OUT_DIR/variables (orbax). Every command that takes weights accepts either.")
    p.add_argument("input", metavar="IN.pth", help="official FSNet checkpoint")
    p.add_argument("output", metavar="OUT_DIR", help="directory to create")
    p.add_argument("--force", action="store_true", help="replace OUT_DIR if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import jax

    from fsnet_jax.checkpoint.io import load_checkpoint, save_checkpoint

    config, variables = load_checkpoint(args.input)
    out = save_checkpoint(args.output, config, variables, overwrite=args.force)
    n = sum(x.size for x in jax.tree.leaves(variables))
    print(f"wrote {out} ({n:,} values; image size {config.image_size}, "
          f"{len(config.layer_names)} attention layers)")
    return 0

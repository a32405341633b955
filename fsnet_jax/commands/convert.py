"""`fsnet-jax convert IN.pth OUT_DIR`: an official checkpoint to orbax + config.json.

Reads an official PyTorch FSNet state dict (without PyTorch and without executing any code from it),
maps it to Flax variables and writes OUT_DIR/config.json and OUT_DIR/variables (orbax). Every
command that takes weights accepts either.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="IN.pth", help="official FSNet checkpoint")
    p.add_argument("output", metavar="OUT_DIR", help="directory to create")
    p.add_argument("--force", action="store_true", help="replace OUT_DIR if it exists")


def run(args: argparse.Namespace) -> int:
    import jax

    from fsnet_jax.atomic_io import check_output_dir
    from fsnet_jax.checkpoint.io import load_checkpoint, save_checkpoint
    from fsnet_jax.errors import InputError

    # The output before the work: reading and mapping a checkpoint takes a while.
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise InputError(f"OUT_DIR {out}: is a file; expected a folder to create")
    if out.exists() and not args.force:
        raise InputError(f"OUT_DIR {out}: already exists (pass --force to replace it)")
    check_output_dir(out.parent if out.exists() else out, "OUT_DIR")
    config, variables = load_checkpoint(args.input)
    out = save_checkpoint(args.output, config, variables, overwrite=args.force)
    n = sum(x.size for x in jax.tree.leaves(variables))
    print(f"wrote {out} ({n:,} values; image size {config.image_size}, "
          f"{len(config.layer_names)} attention layers)")
    return 0

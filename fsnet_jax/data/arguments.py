"""The dataset flags of `build-pools` and `evaluate`: one set of arguments, one reader.

In `data` (below `commands` and `evaluation`, which both use it) so that the evaluation's command
line does not import the `commands` package, whose `train` imports `training`, which imports
`evaluation`.

A pairs file (`--dataset pairs --pairs-file F`, or `--root R` holding `pairs_with_gt.txt`,
`images/` and optionally `depth/`), ScanNet or MegaDepth in the LoFTR layout (`--dataset scannet |
megadepth --root R [--index ...]`), filtered by overlap and per-scene counts, cut by `--limit`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fsnet_jax.deprecations import add_renamed_argument
from fsnet_jax.errors import InputError, check_at_least

DATASETS = ("pairs", "scannet", "megadepth")
DEFAULT_DEPTH_SUFFIX = ".png"
# The dataset flags each reader of `dataset_records` uses (--dataset, --pairs-file and --limit
# are checked on their own): any other given with a dataset would be ignored, so it is refused.
DATASET_FLAGS: dict[str, tuple[str, ...]] = {
    "--root": DATASETS,
    "--images": ("pairs",),
    "--depth": ("pairs",),
    "--depth-suffix": ("pairs",),
    "--index": ("scannet", "megadepth"),
    "--intrinsics": ("scannet",),
    "--overlap": ("scannet", "megadepth"),
    "--max-pairs-per-scene": ("scannet", "megadepth"),
    "--matches": DATASETS,
}


def add_dataset_arguments(group: argparse._ActionsContainer, required: bool) -> None:
    """Adds the dataset flags to a parser or argument group (`--dataset` required or not)."""
    group.add_argument("--dataset", choices=DATASETS, required=required,
                       help="pairs: a pairs-with-ground-truth file; scannet / megadepth: the "
                       "LoFTR layout under --root" + ("" if required else
                                                     " (implied by --pairs-file)"))
    group.add_argument("--root", help="the dataset folder (scannet / megadepth: what paths are "
                       "relative to; pairs: holds pairs_with_gt.txt, images/ and optionally "
                       "depth/)")
    add_renamed_argument(group, "--pairs-file", "--pairs",
                         help="pairs: the pairs-with-ground-truth file (name0 name1 rot0 rot1 "
                         "K0 K1 T_0to1 per line; default ROOT/pairs_with_gt.txt)")
    group.add_argument("--images", help="pairs: folder the image names are relative to "
                       "(default: images/ beside the pairs file, or ROOT/images)")
    group.add_argument("--depth", help="pairs: folder of depth maps named like the images "
                       "(default: a depth/ folder beside --images, when it exists)")
    # No default here: a --depth-suffix given with scannet / megadepth must be seen to be refused.
    group.add_argument("--depth-suffix", help="pairs: depth file suffix (.png uint16 mm, .h5, "
                       f".npy metres; default {DEFAULT_DEPTH_SUFFIX})")
    add_renamed_argument(group, "--index", "--scene-info",
                         help="scannet: index .npz or folder of them (default ROOT/index); "
                         "megadepth: scene-info .npz or folder (default ROOT/scene_info)")
    group.add_argument("--intrinsics", help="scannet: intrinsics .npz "
                       "(default ROOT/intrinsics.npz)")
    group.add_argument("--overlap", type=float, nargs=2, metavar=("MIN", "MAX"),
                       help="scannet / megadepth: keep pairs whose index overlap score is in "
                       "range")
    group.add_argument("--max-pairs-per-scene", type=int,
                       help="scannet / megadepth: at most this many pairs per index file")
    group.add_argument("--matches", help="folder of external matches <pair name>.npz "
                       "(keypoints0, keypoints1, scores); default SIFT")
    group.add_argument("--limit", type=int, help="only the first N pairs")


def chosen_dataset(args: argparse.Namespace) -> str | None:
    """The dataset the flags name (`--pairs-file` alone means pairs), or None."""
    return args.dataset or ("pairs" if args.pairs_file else None)


def given_dataset_flags(args: argparse.Namespace) -> list[str]:
    """The flags of DATASET_FLAGS the command line gave (those with a value)."""
    return [flag for flag in DATASET_FLAGS
            if getattr(args, flag[2:].replace("-", "_")) is not None]


def check_dataset_arguments(args: argparse.Namespace) -> None:
    """InputError naming the flag for dataset flags that are missing, contradictory, bad, or
    that the chosen dataset's reader does not use."""
    dataset = chosen_dataset(args)
    for flag in given_dataset_flags(args):
        if dataset is None:  # only evaluate's --dataset is optional
            raise InputError(f"{flag}: needs --dataset (or --pairs-file); without them "
                             "evaluate runs the embedded synthetic benchmark")
        if dataset not in DATASET_FLAGS[flag]:
            raise InputError(f"{flag}: not used with --dataset {dataset} (it serves --dataset "
                             f"{' / '.join(DATASET_FLAGS[flag])})")
    if dataset == "pairs" and args.pairs_file is None and args.root is None:
        raise InputError("--dataset pairs needs --pairs-file or --root")
    if dataset in ("scannet", "megadepth") and args.root is None:
        raise InputError(f"--dataset {dataset} needs --root")
    if args.pairs_file and dataset != "pairs":
        raise InputError(f"--pairs-file serves --dataset pairs, not --dataset {dataset}")
    check_at_least("--limit", args.limit, 0)
    check_at_least("--max-pairs-per-scene", args.max_pairs_per_scene, 1)
    if args.matches and not Path(args.matches).is_dir():
        raise InputError(f"--matches {args.matches}: not a folder (expected <pair name>.npz "
                         "files)")


def dataset_records(args: argparse.Namespace) -> tuple[list, dict[str, Any]]:
    """(PairRecords, description) of the dataset the flags name, after `--limit`.

    The description says where the data came from (what `evaluate` keys its built pools by): for
    a pairs file its resolved path, images folder and size / mtime (an edited file is another
    dataset); for ScanNet / MegaDepth the root, the index and any filter.
    """
    from fsnet_jax.data import readers

    check_dataset_arguments(args)
    dataset = chosen_dataset(args)
    root = Path(args.root) if args.root else None
    if dataset == "pairs":
        pairs_file = Path(args.pairs_file) if args.pairs_file else root / "pairs_with_gt.txt"
        images = Path(args.images) if args.images else (
            root if root is not None else pairs_file.parent) / "images"
        depth = Path(args.depth) if args.depth else images.parent / "depth"
        if not args.depth and not depth.is_dir():
            depth = None
        records = readers.read_pairs_file(
            pairs_file, images, depth,
            DEFAULT_DEPTH_SUFFIX if args.depth_suffix is None else args.depth_suffix)
        stat = pairs_file.stat()
        desc = {"source": "pairs", "pairs": str(pairs_file.resolve()),
                "images": str(images.resolve()),
                # An edited pairs file must not reuse the pools of its old contents.
                "pairs_file_version": [stat.st_size, stat.st_mtime_ns]}
    else:
        overlap = tuple(args.overlap) if args.overlap else None
        if dataset == "scannet":
            records = readers.read_scannet(root, args.index, args.intrinsics, overlap,
                                           args.max_pairs_per_scene)
        else:
            records = readers.read_megadepth(root, args.index or root / "scene_info", overlap,
                                             args.max_pairs_per_scene)
        desc = {"source": dataset, "root": str(root.resolve()), "index": args.index}
        if overlap or args.max_pairs_per_scene:
            desc.update(overlap=overlap, max_pairs_per_scene=args.max_pairs_per_scene)
    if args.limit is not None:
        records = records[: args.limit]
    return records, desc

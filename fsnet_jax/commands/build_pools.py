"""`fsnet-jax build-pools`: hypothesis pools for every pair of a dataset, parallel and resumable."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fsnet_jax.errors import InputError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "build-pools",
        help="build hypothesis pools for a pairs file, ScanNet or MegaDepth",
        description="Correspondences (SIFT or --matches) and F and/or E hypothesis pools with "
        "ground-truth errors (RE1 where depth exists) for every pair, written to OUT/<kind>/ with "
        "a pools.json index. Pairs whose pools exist are skipped, so an interrupted run resumes. "
        "Bad pairs (corrupt image, missing depth, NaN pose) are skipped and counted.",
    )
    p.add_argument("--dataset", required=True, choices=("pairs", "scannet", "megadepth"))
    p.add_argument("--root", help="dataset folder (scannet / megadepth: what paths are relative "
                   "to; pairs: holds pairs_with_gt.txt, images/ and optionally depth/)")
    p.add_argument("--pairs-file", help="pairs: the pairs-with-ground-truth file "
                   "(default ROOT/pairs_with_gt.txt)")
    p.add_argument("--images", help="pairs: folder the image names are relative to "
                   "(default ROOT/images)")
    p.add_argument("--depth", help="pairs: folder of depth maps named like the images "
                   "(default ROOT/depth when it exists)")
    p.add_argument("--depth-suffix", default=".png", help="pairs: depth file suffix (.png uint16 "
                   "mm, .h5, .npy metres; default .png)")
    p.add_argument("--index", help="scannet: index .npz or folder of them (default ROOT/index)")
    p.add_argument("--intrinsics", help="scannet: intrinsics .npz (default ROOT/intrinsics.npz)")
    p.add_argument("--scene-info", help="megadepth: scene-info .npz or folder of them "
                   "(default ROOT/scene_info)")
    p.add_argument("--overlap", type=float, nargs=2, metavar=("MIN", "MAX"),
                   help="scannet / megadepth: keep pairs whose index overlap score is in range")
    p.add_argument("--max-pairs-per-scene", type=int,
                   help="scannet / megadepth: at most this many pairs per index file")
    p.add_argument("--limit", type=int, help="only the first N pairs")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--kind", choices=("fundamental", "essential", "both"), default="fundamental",
                   help="pool kind (default fundamental)")
    p.add_argument("--num", type=int, default=500, help="hypotheses per pool (default 500)")
    p.add_argument("--add-gt", action="store_true",
                   help="put the ground-truth model in every pool (training pools)")
    p.add_argument("--matches", help="folder of external matches <pair name>.npz "
                   "(keypoints0, keypoints1, scores); default SIFT")
    p.add_argument("--max-keypoints", type=int, default=2048, help="SIFT keypoints per image")
    p.add_argument("--dense-step", type=int, default=8,
                   help="grid step in pixels of the dense ground truth for RE1 (default 8)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--strict", action="store_true",
                   help="skip (and count) pairs whose --matches lie outside their images "
                   "(default: a warning with the count)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _records(args: argparse.Namespace):
    from fsnet_jax.data import readers

    root = Path(args.root) if args.root else None
    if args.dataset == "pairs":
        if args.pairs_file is None and root is None:
            raise InputError("--dataset pairs needs --pairs-file or --root")
        pairs_file = Path(args.pairs_file) if args.pairs_file else root / "pairs_with_gt.txt"
        images = Path(args.images) if args.images else (root or pairs_file.parent) / "images"
        depth = args.depth
        if depth is None and root is not None and (root / "depth").is_dir():
            depth = root / "depth"
        return readers.read_pairs_file(pairs_file, images, depth, args.depth_suffix)
    if root is None:
        raise InputError(f"--dataset {args.dataset} needs --root")
    overlap = tuple(args.overlap) if args.overlap else None
    if args.dataset == "scannet":
        return readers.read_scannet(root, args.index, args.intrinsics, overlap,
                                    args.max_pairs_per_scene)
    scene_info = args.scene_info or root / "scene_info"
    return readers.read_megadepth(root, scene_info, overlap, args.max_pairs_per_scene)


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import check_output_dir
    from fsnet_jax.data.build_pools import BuildConfig, build_pools

    for flag, value, low in (("--num", args.num, 1), ("--workers", args.workers, 1),
                             ("--dense-step", args.dense_step, 1),
                             ("--max-keypoints", args.max_keypoints, 0)):
        if value < low:
            raise InputError(f"{flag}: expected >= {low}, got {value}")
    if args.matches and not Path(args.matches).is_dir():
        raise InputError(f"--matches {args.matches}: not a folder (expected <pair name>.npz "
                         "files)")
    check_output_dir(args.out, "--out")
    records = _records(args)
    if args.limit is not None:
        records = records[: max(args.limit, 0)]
    if not records:
        raise InputError("no pairs to build: the dataset (after --overlap / --limit) is empty")
    kinds = ("fundamental", "essential") if args.kind == "both" else (args.kind,)
    config = BuildConfig(
        kinds=kinds, num=args.num, seed=args.seed, add_ground_truth=args.add_gt,
        matches_dir=args.matches, max_keypoints=args.max_keypoints, dense_step=args.dense_step,
        strict_keypoints=args.strict,
    )
    summary = build_pools(records, args.out, config, workers=args.workers,
                          progress=not args.no_progress)
    print(json.dumps(summary, indent=2))
    return 0

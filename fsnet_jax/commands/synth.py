"""`fsnet-jax synth`: procedural indoor scenes written in the ScanNet, MegaDepth or pairs layout.

Ray-cast box rooms with textured boxes (some with untextured walls) and write image pairs with
intrinsics, poses, depth and overlap scores in a standard layout. The same --seed gives the same
data whatever --workers is.
"""

from __future__ import annotations

import argparse
import json
import sys

from fsnet_jax.errors import InputError, check_at_least


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--layout", required=True, choices=("scannet", "megadepth", "pairs"),
                   help="scannet: LoFTR's ScanNet layout; megadepth: scene-info npz + HDF5 depth; "
                   "pairs: pairs_with_gt.txt + images/ (+ depth/)")
    p.add_argument("--scenes", type=int, required=True, help="number of scenes")
    p.add_argument("--pairs-per-scene", type=int, required=True, help="pairs mined per scene")
    p.add_argument("--overlap", type=float, nargs=2, default=(0.1, 0.4), metavar=("MIN", "MAX"),
                   help="visual overlap range of a pair (default 0.1 0.4, the paper's range)")
    p.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"),
                   help="image size in pixels (default 640 480)")
    p.add_argument("--baseline", type=float, nargs=2, default=(0.2, 1.5), metavar=("MIN", "MAX"),
                   help="camera-centre distance of a pair, metres (default 0.2 1.5)")
    p.add_argument("--rotation", type=float, nargs=2, default=(5.0, 50.0),
                   metavar=("MIN", "MAX"), help="relative rotation of a pair, degrees "
                   "(default 5 50)")
    p.add_argument("--boxes", type=int, nargs=2, default=(2, 5), metavar=("MIN", "MAX"),
                   help="boxes per room (default 2 5)")
    p.add_argument("--untextured-prob", type=float, default=0.35,
                   help="probability that a scene's walls are untextured (default 0.35)")
    p.add_argument("--noise", type=float, default=2.0,
                   help="pixel noise std in 8-bit levels, with random gain/offset; 0 = none "
                   "(default 2)")
    p.add_argument("--focal-jitter", type=float, default=0.0,
                   help="relative per-view focal change (megadepth/pairs only; default 0)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a non-empty --out (files of other runs are left in place)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import check_output_dir
    from fsnet_jax.data.layouts import write_synthetic
    from fsnet_jax.data.synthetic import SynthConfig

    check_at_least("--scenes", args.scenes, 1)
    check_at_least("--pairs-per-scene", args.pairs_per_scene, 1)
    check_at_least("--workers", args.workers, 1)
    if args.layout == "scannet" and args.focal_jitter:
        raise InputError("--focal-jitter: the scannet layout holds one K per scene; use 0")
    config = SynthConfig(
        image_size=(args.size[0], args.size[1]),
        overlap_range=(args.overlap[0], args.overlap[1]),
        baseline_range=(args.baseline[0], args.baseline[1]),
        rotation_range=(args.rotation[0], args.rotation[1]),
        num_boxes=(args.boxes[0], args.boxes[1]),
        untextured_prob=args.untextured_prob,
        noise=args.noise,
        focal_jitter=args.focal_jitter,
    )
    try:
        config.validate()
    except ValueError as err:
        raise InputError(str(err)) from err
    check_output_dir(args.out, "--out")
    summary = write_synthetic(args.out, args.layout, args.scenes, args.pairs_per_scene, config,
                              seed=args.seed, workers=args.workers,
                              progress=not args.no_progress, overwrite=args.overwrite)
    print(json.dumps(summary, indent=2))
    if summary["scenes_short"]:
        print(f"fsnet-jax synth: warning: {len(summary['scenes_short'])} scene(s) gave fewer than "
              f"{args.pairs_per_scene} pairs in the overlap/rotation ranges: "
              f"{summary['scenes_short'][:10]}", file=sys.stderr)
    return 0

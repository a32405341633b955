"""`fsnet-jax build-pools`: hypothesis pools for every pair of a dataset, parallel and resumable.

Correspondences (SIFT or --matches) and F and/or E hypothesis pools with ground-truth errors (RE1
where depth exists) for every pair, written to OUT/<kind>/ with a pools.json index. Pairs whose
pools exist are skipped, so an interrupted run resumes. Bad pairs (corrupt image, missing depth, NaN
pose) are skipped and counted.
"""

from __future__ import annotations

import argparse
import json

from fsnet_jax.data.arguments import (
    add_dataset_arguments,
    check_dataset_arguments,
    dataset_records,
)
from fsnet_jax.errors import InputError, check_at_least


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_dataset_arguments(p, required=True)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--kind", choices=("fundamental", "essential", "both"), default="fundamental",
                   help="pool kind (default fundamental)")
    p.add_argument("--num", type=int, default=500, help="hypotheses per pool (default 500)")
    p.add_argument("--add-gt", action="store_true",
                   help="put the ground-truth model in every pool (training pools)")
    p.add_argument("--max-keypoints", type=int, default=2048, help="SIFT keypoints per image")
    p.add_argument("--dense-step", type=int, default=8,
                   help="grid step in pixels of the dense ground truth for RE1 (default 8)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--strict", action="store_true",
                   help="skip (and count) pairs whose --matches lie outside their images "
                   "(default: a warning with the count)")
    p.add_argument("--depth-matches-below", type=int, default=0, metavar="N",
                   help="training pools: pairs with fewer than N correspondences are built from "
                   "matches drawn from their depth maps instead (ground truth with pixel noise "
                   "and uniform outliers; their pools.json records say matches_source 'depth'); "
                   "needs depth in the dataset (default 0: off)")
    p.add_argument("--depth-matches-num", type=int, default=30,
                   help="matches drawn from depth per such pair (default 30)")
    p.add_argument("--depth-matches-noise", type=float, default=1.0,
                   help="Gaussian noise of the depth-drawn matches, pixels (default 1.0)")
    p.add_argument("--depth-matches-outliers", type=float, default=0.3,
                   help="share of the depth-drawn matches that are outliers, uniform in the "
                   "images (default 0.3)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import check_output_dir
    from fsnet_jax.correspondences import SiftConfig
    from fsnet_jax.data.build_pools import BuildConfig, build_pools

    check_at_least("--num", args.num, 1)
    check_at_least("--workers", args.workers, 1)
    check_at_least("--dense-step", args.dense_step, 1)
    check_at_least("--max-keypoints", args.max_keypoints, 0)
    check_at_least("--depth-matches-below", args.depth_matches_below, 0)
    check_at_least("--depth-matches-num", args.depth_matches_num, 0)
    check_at_least("--depth-matches-noise", args.depth_matches_noise, 0.0)
    if not 0.0 <= args.depth_matches_outliers < 1.0:
        raise InputError(f"--depth-matches-outliers: expected a share in [0, 1), got "
                         f"{args.depth_matches_outliers}")
    check_dataset_arguments(args)
    check_output_dir(args.out, "--out")
    records, _ = dataset_records(args)
    if not records:
        raise InputError("no pairs to build: the dataset (after --overlap / --limit) is empty")
    if args.depth_matches_below > 0 and not any(r.depth0_path for r in records):
        raise InputError(f"--depth-matches-below {args.depth_matches_below}: the dataset's pairs "
                         "have no depth maps to draw matches from")
    kinds = ("fundamental", "essential") if args.kind == "both" else (args.kind,)
    config = BuildConfig(
        kinds=kinds, num=args.num, seed=args.seed, add_ground_truth=args.add_gt,
        matches_dir=args.matches, sift=SiftConfig(max_keypoints=args.max_keypoints),
        dense_step=args.dense_step, strict_keypoints=args.strict,
        depth_matches_below=args.depth_matches_below, depth_matches_num=args.depth_matches_num,
        depth_matches_noise_px=args.depth_matches_noise,
        depth_matches_outlier_share=args.depth_matches_outliers,
    )
    summary = build_pools(records, args.out, config, workers=args.workers,
                          progress=not args.no_progress)
    print(json.dumps(summary, indent=2))
    return 0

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
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import check_output_dir
    from fsnet_jax.correspondences import SiftConfig
    from fsnet_jax.data.build_pools import BuildConfig, build_pools

    check_at_least("--num", args.num, 1)
    check_at_least("--workers", args.workers, 1)
    check_at_least("--dense-step", args.dense_step, 1)
    check_at_least("--max-keypoints", args.max_keypoints, 0)
    check_dataset_arguments(args)
    check_output_dir(args.out, "--out")
    records, _ = dataset_records(args)
    if not records:
        raise InputError("no pairs to build: the dataset (after --overlap / --limit) is empty")
    kinds = ("fundamental", "essential") if args.kind == "both" else (args.kind,)
    config = BuildConfig(
        kinds=kinds, num=args.num, seed=args.seed, add_ground_truth=args.add_gt,
        matches_dir=args.matches, sift=SiftConfig(max_keypoints=args.max_keypoints),
        dense_step=args.dense_step, strict_keypoints=args.strict,
    )
    summary = build_pools(records, args.out, config, workers=args.workers,
                          progress=not args.no_progress)
    print(json.dumps(summary, indent=2))
    return 0

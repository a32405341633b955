"""`fsnet-jax hypotheses`: the hypothesis pool of one image pair, written as a pool `.npz`.

Correspondences (SIFT, or --matches), then hypotheses from random minimal samples (7-point F /
5-point E), with pose errors when --K0/--K1 and --T-0to1 are given.

It reads images, runs SIFT and derives the sampling seed exactly as `build-pools` does
(`preprocessing.read_image`, `correspondences.sift_correspondences_rgb`, `build_pools.pair_seed` of
the pair's name), so one pair and one `--seed` give the same pool from either command.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fsnet_jax.commands.inputs import (
    add_correspondence_arguments,
    add_two_view_arguments,
    check_both_intrinsics,
    check_correspondence_arguments,
)
from fsnet_jax.deprecations import add_renamed_argument
from fsnet_jax.errors import InputError


def read_depth(path: str, scale: float) -> np.ndarray:
    """A depth map: `.npy` as stored, or a 16-bit `.png` times `scale` (0 = no depth)."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{path}: no such depth file")
    if p.suffix.lower() == ".npy":
        try:
            depth = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise InputError(f"{path}: not a readable .npy depth map ({err})") from err
        depth = np.asarray(depth, dtype=np.float64)
    else:
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"{path}: not a depth image OpenCV can read (.png / .npy expected)")
        depth = raw.astype(np.float64) * float(scale)
    if depth.ndim != 2:
        raise InputError(f"{path}: expected an [H, W] depth map, got shape {depth.shape}")
    return depth


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_two_view_arguments(p, "with --K1: essential pools and, with --T-0to1, pose errors")
    add_renamed_argument(p, "--T-0to1", "--T-ab", dest="T_0to1",
                         help="4x4 ground-truth pose T_0to1 (x1 = R x0 + t), text")
    p.add_argument("--kind", choices=("fundamental", "essential"), default="fundamental")
    p.add_argument("--num", type=int, default=500, help="hypotheses per pair (default 500)")
    p.add_argument("--seed", type=int, default=0, help="base sampling seed (default 0); the "
                   "pair's seed derives from it and --name, as in build-pools")
    p.add_argument("--out", required=True, help="output pool .npz")
    p.add_argument("--name", help="the pair's name, for its seed (default: --out's file stem, "
                   "which is how build-pools names a pair's pool)")
    add_renamed_argument(p, "--depth0", "--depth-a",
                         help="depth of image 0 (.npy, or 16-bit .png times --depth-scale)")
    add_renamed_argument(p, "--depth1", "--depth-b",
                         help="depth of image 1, for the depth-consistency check")
    p.add_argument("--depth-scale", type=float, default=0.001,
                   help="PNG depth units to T's units (default 0.001: millimetres to metres)")
    p.add_argument("--add-gt", action="store_true", help="put the ground-truth model in the pool")
    p.add_argument("--index", action="store_true",
                   help="also record the pool in pools.json next to --out")
    add_correspondence_arguments(p)


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import check_output_file
    from fsnet_jax.commands.inputs import read_correspondences, read_intrinsics, read_matrix
    from fsnet_jax.data.build_pools import pair_seed
    from fsnet_jax.hypotheses import (
        POOL_INDEX_NAME,
        add_to_pool_index,
        generate_pool,
        pool_index_entry,
        save_pool,
    )
    from fsnet_jax.preprocessing import read_image

    # Arguments first (each error naming its flag), then the outputs, then the inputs.
    if args.num < 1:
        raise InputError(f"--num: expected at least 1 hypothesis, got {args.num}")
    check_both_intrinsics(args)
    if args.T_0to1 and args.K0 is None:
        raise InputError("--T-0to1 needs --K0 and --K1: the pose errors of the hypotheses are "
                         "measured with the intrinsics")
    if (args.depth0 or args.depth1) and (args.K0 is None or args.T_0to1 is None):
        raise InputError("--depth0 / --depth1 need --K0, --K1 and --T-0to1 (the depth check "
                         "projects through the ground-truth pose)")
    if args.kind == "essential" and args.K0 is None:
        raise InputError("--kind essential needs --K0 and --K1")
    if args.add_gt and (args.K0 is None or args.T_0to1 is None):
        raise InputError("--add-gt needs --K0, --K1 and --T-0to1")
    if not (args.depth_scale > 0 and np.isfinite(args.depth_scale)):
        raise InputError(f"--depth-scale: expected a positive factor, got {args.depth_scale}")
    check_correspondence_arguments(args)
    out = check_output_file(args.out, "--out")
    if args.index:
        check_output_file(out.parent / POOL_INDEX_NAME, "--index")
    K0 = read_intrinsics(args.K0, "--K0") if args.K0 else None
    K1 = read_intrinsics(args.K1, "--K1") if args.K1 else None
    T = read_matrix(args.T_0to1, (4, 4), "pose", "--T-0to1") if args.T_0to1 else None
    depth0 = read_depth(args.depth0, args.depth_scale) if args.depth0 else None
    depth1 = read_depth(args.depth1, args.depth_scale) if args.depth1 else None

    image0, image1 = read_image(args.image0), read_image(args.image1)
    kpts0, kpts1, scores, source = read_correspondences(args, image0, image1)

    pool = generate_pool(
        kpts0, kpts1, kind=args.kind, num=args.num,
        seed=pair_seed(args.seed, args.name or out.stem), K0=K0, K1=K1, T_0to1=T,
        depth0=depth0, depth1=depth1, add_ground_truth=args.add_gt, scores=scores,
    )
    pool["image0"], pool["image1"] = str(args.image0), str(args.image1)
    pool["image_shape0"] = np.array(image0.shape[:2], dtype=np.int64)
    pool["image_shape1"] = np.array(image1.shape[:2], dtype=np.int64)
    save_pool(out, pool)
    if args.index:
        add_to_pool_index(out.parent, pool_index_entry(pool, out.name))

    h, m = len(pool["fundamentals"]), len(kpts0)
    note = f" (empty: {pool['empty_reason']})" if h == 0 else ""
    print(f"{args.out}: {h} {args.kind} hypotheses from {m} correspondences ({source}){note}")
    return 0

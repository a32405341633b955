"""`fsnet-jax select`: pick, refine and measure one model of a pool with RANSAC or MAGSAC++."""

from __future__ import annotations

import argparse
import json


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "select",
        help="select the best hypothesis of a pool (RANSAC / MAGSAC++) and refine it",
        description="Scores every hypothesis of a pool, refines the best on its inliers (least "
        "squares + Levenberg-Marquardt) and prints R, t and, with ground truth, err_R / err_t.",
    )
    p.add_argument("--pool", required=True, help="pool .npz (from `fsnet-jax hypotheses`)")
    p.add_argument("--method", required=True, choices=("ransac", "magsac"))
    p.add_argument("--no-refine", action="store_true", help="report the hypothesis as it is")
    p.add_argument("--out", help="also write the JSON here")
    p.add_argument("--threshold", type=float, default=1.0,
                   help="RANSAC inlier threshold, pixels (default 1.0)")
    p.add_argument("--tau-max", type=float, default=3.0,
                   help="MAGSAC++ largest threshold tau_max, pixels (default 3.0)")
    p.add_argument("--inlier-threshold", type=float, default=1.0,
                   help="Sampson threshold of the refinement's inliers, pixels (default 1.0)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import write_json
    from fsnet_jax.errors import InputError
    from fsnet_jax.hypotheses import load_pool
    from fsnet_jax.selection import magsac_scorer, ransac_scorer, select

    for name in ("threshold", "tau_max", "inlier_threshold"):
        if not getattr(args, name) > 0:
            raise InputError(f"--{name.replace('_', '-')}: expected a positive number of pixels")
    pool = load_pool(args.pool)
    if args.method == "ransac":
        scorer = ransac_scorer(args.threshold)
    else:
        scorer = magsac_scorer(args.tau_max)
    sel = select(pool, scorer, refine=not args.no_refine, inlier_threshold_px=args.inlier_threshold)
    out = sel.to_json()
    out["method"] = args.method
    out["pool"] = str(args.pool)
    out["num_hypotheses"] = int(len(pool["fundamentals"]))
    if sel.index >= 0:
        out["score"] = float(sel.scores[sel.index])
    if args.out:
        write_json(args.out, out)
    print(json.dumps(out, indent=2))
    return 0

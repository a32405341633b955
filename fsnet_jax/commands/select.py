"""`fsnet-jax select`: pick, refine and measure one model of a pool with RANSAC or MAGSAC++.

Scores every hypothesis of a pool, refines the best on its inliers (least squares +
Levenberg-Marquardt) and prints R, t and, with ground truth, err_R / err_t. Exit status 1 for an
empty pool (nothing to select; the JSON says why).
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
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


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import check_output_file, write_json
    from fsnet_jax.errors import EXIT_NO_ANSWER, EXIT_OK, check_pixels
    from fsnet_jax.hypotheses import load_pool
    from fsnet_jax.selection import magsac_scorer, ransac_scorer, select

    check_pixels("--threshold", args.threshold)
    check_pixels("--tau-max", args.tau_max)
    check_pixels("--inlier-threshold", args.inlier_threshold)
    if args.out:
        check_output_file(args.out, "--out")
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
    if sel.index < 0:
        why = pool.get("empty_reason") or "no hypothesis"
        out["failure_reason"] = f"empty pool ({why})"
    if args.out:
        write_json(args.out, out)
    print(json.dumps(out, indent=2))
    if sel.index < 0:
        print(f"fsnet-jax select: {args.pool}: nothing to select, the pool holds no hypotheses "
              f"({why})", file=sys.stderr)
        return EXIT_NO_ANSWER
    return EXIT_OK

"""`fsnet-jax estimate`: the relative pose (E, R, t) or fundamental matrix of one image pair.

Correspondences (SIFT, or --matches), then adaptive MAGSAC++ with local optimisation and a robust
final refinement; FSNet rescoring with --weights and an fsnet_* method. Writes the estimate as JSON
(fsnet_jax.TwoViewEstimate.to_json).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from fsnet_jax.commands.inputs import (
    add_correspondence_arguments,
    add_two_view_arguments,
    check_both_intrinsics,
    check_correspondence_arguments,
)
from fsnet_jax.deprecations import choice_with_renames
from fsnet_jax.errors import (
    EXIT_NO_ANSWER,
    EXIT_OK,
    InputError,
    InputWarning,
    check_at_least,
    check_pixels,
)

METHODS = ("magsac", "fsnet_candidate_filter", "fsnet_corresp_filter", "fsnet")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_two_view_arguments(p, "with --K1: the relative pose (E, R, t), else F")
    p.add_argument("--weights", help="FSNet checkpoint (.pth or exported), for the fsnet_* "
                   "methods; with --method magsac it is not read (a warning says so; the JSON's "
                   "weights is null)")
    p.add_argument("--method", type=choice_with_renames(METHODS, "--method"), default="magsac",
                   help="magsac (default), fsnet_candidate_filter (formerly fsnet_candidates: "
                   "FSNet rescores the best MAGSAC++ "
                   "models), fsnet_corresp_filter (FSNet for pairs with <= 100 matches), fsnet "
                   "(FSNet scores the sampled hypotheses)")
    p.add_argument("--threshold", type=float, default=1.0,
                   help="inlier threshold on the Sampson distance, pixels (default 1)")
    p.add_argument("--confidence", type=float, default=0.9999, help="RANSAC confidence")
    p.add_argument("--max-iterations", type=int,
                   help="most minimal samples (default: the estimator's, "
                   "fsnet_jax.estimation.options.DEFAULT_MAX_ITERATIONS)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--no-prosac", action="store_true",
                   help="sample uniformly even when the matches have scores")
    add_correspondence_arguments(p)
    p.add_argument("--out", required=True, help="output .json")
    p.add_argument("--plot", help="picture (.jpg / .png): inliers and epipolar lines")


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import check_output_file, write_image, write_json
    from fsnet_jax.commands.inputs import read_correspondences, read_intrinsics
    from fsnet_jax.estimation import RansacOptions, estimate_fundamental, estimate_relative_pose
    from fsnet_jax.preprocessing import read_image

    # Arguments first, each error naming its own flag, then the outputs, then the inputs.
    check_both_intrinsics(args)
    if args.method != "magsac" and not args.weights:
        raise InputError(f"--method {args.method} needs --weights (an FSNet checkpoint)")
    if args.plot and Path(args.plot).suffix.lower() not in (".jpg", ".jpeg", ".png"):
        raise InputError(f"--plot {args.plot}: expected a .jpg or .png file name")
    check_at_least("--max-iterations", args.max_iterations, 1)
    check_pixels("--threshold", args.threshold)
    if not 0.0 < args.confidence < 1.0:
        raise InputError(f"--confidence: expected a probability in (0, 1), got {args.confidence}")
    check_correspondence_arguments(args)
    check_output_file(args.out, "--out")
    if args.plot:
        check_output_file(args.plot, "--plot")
    K0 = read_intrinsics(args.K0, "--K0") if args.K0 else None
    K1 = read_intrinsics(args.K1, "--K1") if args.K1 else None
    image0, image1 = read_image(args.image0), read_image(args.image1)
    kpts0, kpts1, scores, source = read_correspondences(args, image0, image1)
    scorer, weights = None, args.weights
    if weights and args.method == "magsac":
        # MAGSAC++ alone never calls FSNet: loading (and compiling) the model would be wasted.
        warnings.warn(f"--weights {weights} is not used by --method magsac (not read); pass an "
                      "fsnet_* method to score with FSNet", InputWarning, stacklevel=1)
        weights = None
    if weights:
        from fsnet_jax.checkpoint.io import load_checkpoint
        from fsnet_jax.scoring import FSNetScorer

        config, variables = load_checkpoint(weights)
        scorer = FSNetScorer(config, variables)
    budget = {} if args.max_iterations is None else {"max_iterations": args.max_iterations}
    # (The floor of min_iterations follows a smaller max_iterations down.)
    ransac = RansacOptions(confidence=args.confidence, **budget)
    kwargs = dict(image0=image0, image1=image1, scorer=scorer, method=args.method,
                  match_scores=None if args.no_prosac else scores, threshold_px=args.threshold,
                  ransac=ransac, seed=args.seed, progress=True)
    try:
        if K0 is not None:
            result = estimate_relative_pose(kpts0, kpts1, K0, K1, **kwargs)
        else:
            result = estimate_fundamental(kpts0, kpts1, **kwargs)
    except InputError as err:
        if str(err).startswith(("kpts0", "kpts1", "match_scores")):
            raise InputError(f"{source}: {err}") from err  # name the file the array came from
        raise
    record = {"image0": str(args.image0), "image1": str(args.image1), "matches": source,
              "num_matches": int(len(kpts0)), "weights": weights, **result.to_dict()}
    write_json(args.out, record)
    timing = f"{result.timings['total'] * 1e3:.0f} ms"
    if result.timings.get("compile"):  # the estimator's first call in this process
        timing += (f"; the first call's numba compilation or cache load, "
                   f"{result.timings['compile']:.1f} s, not included")
    if result.success:
        what = "relative pose (E, R, t)" if result.kind == "E" else "fundamental matrix"
        print(f"{what}: {result.num_inliers} of {len(kpts0)} matches are inliers "
              f"({result.iterations} samples, {timing})")
    else:
        print(f"estimation failed: {result.failure_reason} ({timing})", file=sys.stderr)
    print(f"wrote {args.out}")
    if args.plot:
        from fsnet_jax.plotting import draw_estimate

        write_image(args.plot, draw_estimate(image0, image1, kpts0, kpts1, result.inlier_mask,
                                             result.F))
        print(f"wrote {args.plot}")
    return EXIT_OK if result.success else EXIT_NO_ANSWER

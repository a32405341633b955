"""`fsnet-jax score`: FSNet's predicted errors for every hypothesis of an image pair."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from fsnet_jax.deprecations import add_renamed_argument
from fsnet_jax.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "score", help="score fundamental/essential hypotheses of an image pair with FSNet",
        description="Predicts the translation and rotation error (degrees) of every hypothesis, "
        "prints the best one (smallest max of the two), and optionally writes all predictions "
        "as JSON and a picture of the best hypothesis' epipolar lines.")
    p.add_argument("--weights", required=True,
                   help="official .pth checkpoint or a directory from `fsnet-jax convert`")
    add_renamed_argument(p, "--image0", "--image-a", required=True,
                         help="image 0 (any size; RGB, gray or RGBA)")
    add_renamed_argument(p, "--image1", "--image-b", required=True, help="image 1")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--fundamentals", help="[N, 3, 3] .npy (x1^T F x0 = 0, pixels) or a pool "
                     ".npz from `fsnet-jax hypotheses`")
    src.add_argument("--essentials", help="[N, 3, 3] .npy of essential matrices (needs --K0 and "
                     "--K1) or an essential pool .npz")
    add_renamed_argument(p, "--K0", "--K-a", help="3x3 intrinsics of image 0 (text file)")
    add_renamed_argument(p, "--K1", "--K-b", help="3x3 intrinsics of image 1 (text file)")
    p.add_argument("--out", help="write every prediction and the best index as JSON")
    p.add_argument("--plot", help="write the best hypothesis' epipolar lines on both images "
                   "(.jpg/.png)")
    p.add_argument("--chunk-size", type=int, default=16,
                   help="hypotheses per compiled call (memory vs. speed; default 16)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _load_matrices(path: str, key: str) -> tuple[np.ndarray, dict]:
    """[N, 3, 3] from a .npy, or `key` of a pool .npz (with the pool's other arrays)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{path}: no such file")
    if p.suffix == ".npz":
        from fsnet_jax.hypotheses import load_pool

        pool = load_pool(p)
        if key not in pool:
            raise InputError(f"{path}: pool has no {key!r} (it holds {sorted(pool)})")
        return np.asarray(pool[key]), pool
    try:
        arr = np.load(p, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise InputError(f"{path}: not a readable .npy array ({err})") from err
    if not isinstance(arr, np.ndarray):
        raise InputError(f"{path}: expected a single [N, 3, 3] array")
    return arr, {}


def _hypotheses(args: argparse.Namespace) -> np.ndarray:
    from fsnet_jax.commands.hypotheses import read_matrix
    from fsnet_jax.scoring import FSNetScorer, check_fundamentals

    if args.fundamentals:
        fs, _ = _load_matrices(args.fundamentals, "fundamentals")
        return check_fundamentals(fs, f"--fundamentals {args.fundamentals}").astype(np.float64)
    es, pool = _load_matrices(args.essentials, "essentials")
    if args.K0 and args.K1:
        k0 = read_matrix(args.K0, (3, 3), "intrinsics")
        k1 = read_matrix(args.K1, (3, 3), "intrinsics")
    elif "K0" in pool and "K1" in pool:
        k0, k1 = pool["K0"], pool["K1"]
    else:
        raise InputError("--essentials needs --K0 and --K1 (intrinsics text files)")
    es = check_fundamentals(es, f"--essentials {args.essentials}")
    return FSNetScorer.essential_to_fundamental(es, k0, k1)


def _json_number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def run(args: argparse.Namespace) -> int:
    import warnings

    from fsnet_jax.atomic_io import write_image, write_json
    from fsnet_jax.checkpoint.io import load_checkpoint
    from fsnet_jax.preprocessing import read_image
    from fsnet_jax.scoring import FSNetScorer

    if args.chunk_size < 1:
        raise InputError(f"--chunk-size must be >= 1, got {args.chunk_size}")
    if args.plot and Path(args.plot).suffix.lower() not in (".jpg", ".jpeg", ".png"):
        raise InputError(f"--plot {args.plot}: expected a .jpg or .png file name")
    image0, image1 = read_image(args.image0), read_image(args.image1)
    fundamentals = _hypotheses(args)
    if fundamentals.shape[0] == 0:
        raise InputError("no hypotheses to score (the hypothesis file is empty)")
    config, variables = load_checkpoint(args.weights)
    scorer = FSNetScorer(config, variables, chunk_size=args.chunk_size)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pred = scorer.score_images(image0, image1, fundamentals,
                                   progress=not args.no_progress and sys.stderr.isatty())
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    best = scorer.best(pred)
    print(f"best hypothesis: {best.index} of {len(pred)}  predicted error: translation "
          f"{best.error_t:.2f} deg, rotation {best.error_R:.2f} deg (max {best.error:.2f})")
    if args.out:
        write_json(args.out, {
            "weights": str(args.weights),
            "image0": str(args.image0),
            "image1": str(args.image1),
            "num_hypotheses": int(len(pred)),
            "best": {"index": best.index, "error_t": best.error_t, "error_R": best.error_R,
                     "error": best.error},
            "best_fundamental": fundamentals[best.index].tolist(),
            "columns": ["error_t", "error_R"],
            "predictions": [[_json_number(t), _json_number(r)] for t, r in pred.tolist()],
        })
        print(f"wrote {args.out}")
    if args.plot:
        from fsnet_jax.plotting import draw_epipolar_lines

        write_image(args.plot, draw_epipolar_lines(image0, image1, fundamentals[best.index]))
        print(f"wrote {args.plot}")
    return 0

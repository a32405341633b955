"""`fsnet-jax score`: FSNet's predicted errors for every hypothesis of an image pair.

Predicts the translation and rotation error (degrees) of every hypothesis, prints the best one
(smallest max of the two), and optionally writes all predictions as JSON and a picture of the best
hypothesis' epipolar lines.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import numpy as np

from fsnet_jax.commands.inputs import add_two_view_arguments, check_both_intrinsics
from fsnet_jax.errors import InputError, InputWarning


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", required=True,
                   help="official .pth checkpoint or a directory from `fsnet-jax convert`")
    add_two_view_arguments(p, "with --K1, for --essentials (default: a pool's own K0, K1)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--fundamentals", help="[N, 3, 3] .npy (x1^T F x0 = 0, pixels) or a pool "
                     ".npz from `fsnet-jax hypotheses`")
    src.add_argument("--essentials", help="[N, 3, 3] .npy of essential matrices (needs --K0 and "
                     "--K1) or an essential pool .npz")
    p.add_argument("--out", help="write every prediction and the best index as JSON")
    p.add_argument("--plot", help="write the best hypothesis' epipolar lines on both images "
                   "(.jpg/.png)")
    p.add_argument("--chunk-size", type=int, default=16,
                   help="hypotheses per compiled call (memory vs. speed; default 16)")
    p.add_argument("--allow-size-mismatch", action="store_true",
                   help="score a pool on images of another size than it was built on (a "
                   "warning instead of an error)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _load_matrices(path: str, key: str) -> tuple[np.ndarray, dict]:
    """[N, 3, 3] from a .npy, or `key` of a pool .npz (with the pool's other arrays)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{path}: is a folder; expected a .npy array or a pool .npz")
    if not p.is_file():
        raise InputError(f"{path}: no such file")
    if p.suffix == ".npz":
        from fsnet_jax.hypotheses import load_pool

        pool = load_pool(p)
        if key not in pool:
            raise InputError(f"{path}: pool has no {key!r} (it holds {sorted(pool)})")
        return np.asarray(pool[key]), pool
    with open(p, "rb") as f:
        if not f.read(6).startswith(b"\x93NUMPY"):
            raise InputError(f"{path}: not a .npy array (no NumPy header); expected an [N, 3, 3] "
                             "array written by numpy.save, or a pool .npz")
    try:
        arr = np.load(p, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise InputError(f"{path}: not a readable .npy array ({err})") from err
    if not isinstance(arr, np.ndarray):
        raise InputError(f"{path}: expected a single [N, 3, 3] array")
    return arr, {}


def _hypotheses(args: argparse.Namespace) -> tuple[np.ndarray, dict]:
    """([N, 3, 3] fundamental matrices, the pool they came from or {})."""
    from fsnet_jax.commands.inputs import check_intrinsics, read_intrinsics
    from fsnet_jax.scoring import FSNetScorer, check_fundamentals

    if args.fundamentals:
        fs, pool = _load_matrices(args.fundamentals, "fundamentals")
        return check_fundamentals(fs, f"--fundamentals {args.fundamentals}").astype(
            np.float64), pool
    es, pool = _load_matrices(args.essentials, "essentials")
    if args.K0 and args.K1:
        k0 = read_intrinsics(args.K0, "--K0")
        k1 = read_intrinsics(args.K1, "--K1")
    elif "K0" in pool and "K1" in pool:
        k0 = check_intrinsics(pool["K0"], f"--essentials {args.essentials}: K0")
        k1 = check_intrinsics(pool["K1"], f"--essentials {args.essentials}: K1")
    else:
        raise InputError("--essentials needs --K0 and --K1 (intrinsics text files)")
    es = check_fundamentals(es, f"--essentials {args.essentials}")
    return FSNetScorer.essential_to_fundamental(es, k0, k1), pool


def _check_image_sizes(pool: dict, images: tuple[np.ndarray, np.ndarray], source: str,
                       allow_mismatch: bool) -> None:
    """The pool's hypotheses are in pixels of the images it was built from: scoring them on
    images of another size would score other geometry."""
    for i, image in enumerate(images):
        want = pool.get(f"image_shape{i}")
        if want is None:
            continue
        want, got = tuple(int(v) for v in want), tuple(image.shape[:2])
        if want != got:
            msg = (f"{source}: the pool was built on a {want[1]}x{want[0]} image{i}, but "
                   f"--image{i} is {got[1]}x{got[0]} (its F is in the pool's pixels)")
            if not allow_mismatch:
                raise InputError(msg + "; pass --allow-size-mismatch to score it anyway")
            warnings.warn(msg, InputWarning, stacklevel=2)


def _json_number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def run(args: argparse.Namespace) -> int:
    from fsnet_jax.atomic_io import check_output_file, write_image, write_json
    from fsnet_jax.checkpoint.io import load_checkpoint
    from fsnet_jax.preprocessing import read_image
    from fsnet_jax.scoring import FSNetScorer

    if args.chunk_size < 1:
        raise InputError(f"--chunk-size must be >= 1, got {args.chunk_size}")
    if args.plot and Path(args.plot).suffix.lower() not in (".jpg", ".jpeg", ".png"):
        raise InputError(f"--plot {args.plot}: expected a .jpg or .png file name")
    if args.fundamentals and (args.K0 or args.K1):
        raise InputError("--K0 / --K1 serve --essentials only (fundamental matrices are in "
                         "pixels already); drop them or pass --essentials")
    # One of them alone would be ignored: an essential pool's own K0 and K1 would be used.
    check_both_intrinsics(args)
    if args.out:
        check_output_file(args.out, "--out")
    if args.plot:
        check_output_file(args.plot, "--plot")
    image0, image1 = read_image(args.image0), read_image(args.image1)
    fundamentals, pool = _hypotheses(args)
    _check_image_sizes(pool, (image0, image1), args.fundamentals or args.essentials,
                       args.allow_size_mismatch)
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

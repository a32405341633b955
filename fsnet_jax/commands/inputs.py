"""What the commands read, checked against what it must be and against each other.

Text matrices (intrinsics, poses) and intrinsics that a camera can have (matches against their
images: `correspondences.check_matches_in_images`). Each error names the flag or file and the
real cause: a NaN in K is reported as a NaN at its row and column, a negative focal length as
such, not as a shape or a degenerate point set further down.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fsnet_jax.deprecations import add_renamed_argument
from fsnet_jax.errors import InputError

# Largest focal length and principal-point coordinate accepted, pixels. A focal length of 1e7 px
# on a 10,000 px wide image is a 0.06 degree field of view; beyond that the normalised
# coordinates (x - c) / f lose the precision that the solvers need, and K far larger (1e300)
# overflows them outright.
MAX_INTRINSIC_PX = 1e7


def read_matrix(path: str, shape: tuple[int, int], what: str, flag: str = "") -> np.ndarray:
    """A whitespace-separated text matrix of `shape` (9 or 16 values on one line are fine).

    Raises:
      InputError naming `flag` and the file: missing, a folder, not numbers, the wrong number of
      values, or a NaN / inf (with its row and column).
    """
    where = f"{flag} {path}" if flag else str(path)
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{where}: is a folder; expected a {what} text file")
    if not p.is_file():
        raise InputError(f"{where}: no such {what} file")
    try:
        m = np.loadtxt(p, dtype=np.float64, ndmin=2)
    except (ValueError, UnicodeDecodeError) as err:
        raise InputError(
            f"{where}: expected a {shape[0]}x{shape[1]} {what} of numbers ({err})"
        ) from err
    if m.size == shape[0] * shape[1] and m.shape != shape:
        m = m.reshape(shape)  # tolerate the 9 or 16 values on one line
    if m.shape != shape:
        raise InputError(f"{where}: expected a {shape[0]}x{shape[1]} {what}, got "
                         f"{m.size} values in shape {m.shape}")
    bad = np.argwhere(~np.isfinite(m))
    if len(bad):
        r, c = (int(v) for v in bad[0])
        raise InputError(f"{where}: the {what} holds {m[r, c]} at row {r}, column {c} "
                         f"({len(bad)} non-finite value(s)); expected finite numbers")
    return m


def check_intrinsics(K: np.ndarray, name: str) -> np.ndarray:
    """`K` as [3, 3] float64 if a pinhole camera can have it: positive focal lengths, at most
    MAX_INTRINSIC_PX, the last row (0, 0, 1).

    Raises:
      InputError naming `name` and what is wrong with K.
    """
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3):
        raise InputError(f"{name}: expected a 3x3 intrinsics matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        r, c = (int(v) for v in np.argwhere(~np.isfinite(K))[0])
        raise InputError(f"{name}: intrinsics hold {K[r, c]} at row {r}, column {c}")
    fx, fy = K[0, 0], K[1, 1]
    if fx <= 0 or fy <= 0:
        raise InputError(f"{name}: focal lengths must be positive, got fx={fx:g}, fy={fy:g} "
                         "(K[0, 0], K[1, 1])")
    if not np.allclose(K[2], (0.0, 0.0, 1.0)):
        raise InputError(f"{name}: the last row of K must be 0 0 1, got {K[2].tolist()}")
    big = np.abs(K[:2]).max()
    if big > MAX_INTRINSIC_PX:
        raise InputError(f"{name}: intrinsics entries up to {big:.3g} px; expected focal lengths "
                         f"and principal point within {MAX_INTRINSIC_PX:.0e} px (pixels, not "
                         "metres or a scaled matrix?)")
    return K


def read_intrinsics(path: str, flag: str) -> np.ndarray:
    """A 3x3 intrinsics text file that `check_intrinsics` accepts (InputError naming `flag`)."""
    return check_intrinsics(read_matrix(path, (3, 3), "intrinsics", flag), f"{flag} {path}")


def add_two_view_arguments(parser: argparse.ArgumentParser, intrinsics_use: str) -> None:
    """The two views of a pair: `--image0`, `--image1` (required) and `--K0`, `--K1` (optional;
    what the command does with them is `intrinsics_use`), each also under its old `-a` / `-b`
    spelling."""
    add_renamed_argument(parser, "--image0", "--image-a", required=True,
                         help="image 0 (any size; RGB, gray or RGBA)")
    add_renamed_argument(parser, "--image1", "--image-b", required=True, help="image 1")
    add_renamed_argument(parser, "--K0", "--K-a",
                         help=f"3x3 intrinsics of image 0 (text file); {intrinsics_use}")
    add_renamed_argument(parser, "--K1", "--K-b", help="3x3 intrinsics of image 1 (text file)")


def check_both_intrinsics(args: argparse.Namespace) -> None:
    """InputError unless `--K0` and `--K1` (`add_two_view_arguments`) are given together: every
    use of intrinsics needs both cameras', so one alone could only be ignored."""
    if (args.K0 is None) != (args.K1 is None):
        raise InputError("--K0 and --K1: give both intrinsics or neither")


def add_correspondence_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of a command's correspondences: `--matches`, else SIFT's settings; `--strict`."""
    parser.add_argument("--matches", help=".npz with keypoints0, keypoints1 [M, 2] (pixels), "
                        "scores [M] (default: SIFT matches of the two images)")
    parser.add_argument("--max-keypoints", type=int, default=2048, help="SIFT keypoint cap")
    parser.add_argument("--ratio", type=float, default=0.8, help="Lowe's ratio for SIFT")
    parser.add_argument("--no-mutual", action="store_true",
                        help="skip the mutual-NN check for SIFT")
    parser.add_argument("--strict", action="store_true", help="refuse matches outside the "
                        "images (default: a warning with the count)")


def check_correspondence_arguments(args: argparse.Namespace) -> None:
    """InputError naming the flag for SIFT settings no matcher can use."""
    if args.max_keypoints < 1 or not 0.0 < args.ratio <= 1.0:
        raise InputError(f"--max-keypoints / --ratio: expected >= 1 and a ratio in (0, 1], got "
                         f"{args.max_keypoints} / {args.ratio}")


def read_correspondences(args: argparse.Namespace, image0: np.ndarray, image1: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, str]:
    """(kpts0, kpts1, scores or None, source) of a pair: `--matches` (NaN rows dropped and
    counted, matches outside the images warned about or, with `--strict`, refused), else SIFT
    by the one image-to-SIFT path of `hypotheses`, `build-pools` and `estimate`."""
    from fsnet_jax.correspondences import (
        SiftConfig,
        check_matches_in_images,
        load_matches,
        sift_correspondences_rgb,
    )

    if args.matches:
        kpts0, kpts1, scores = load_matches(args.matches)
        check_matches_in_images(kpts0, kpts1, image0.shape, image1.shape,
                                f"--matches {args.matches}", strict=args.strict)
        return kpts0, kpts1, scores, str(args.matches)
    config = SiftConfig(max_keypoints=args.max_keypoints, ratio=args.ratio,
                        mutual=not args.no_mutual)
    kpts0, kpts1, scores = sift_correspondences_rgb(image0, image1, config)
    return kpts0, kpts1, scores, "SIFT"

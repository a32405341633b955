"""Correspondences for a pair: SIFT through OpenCV, or matches computed elsewhere.

SIFT: up to `max_keypoints` keypoints per image (OpenCV keeps the strongest), L2 nearest
neighbours both ways, Lowe's ratio test on the forward match and, optionally, the mutual
nearest-neighbour check. Scores are 1 - d1 / d2 (higher is more distinctive).

External matches (SuperPoint+SuperGlue, LoFTR, ...): an `.npz` with `keypoints0`, `keypoints1`
[M, 2] pixel coordinates (x, y) in the original images, and optionally `scores` [M].
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fsnet_jax.atomic_io import read_npz
from fsnet_jax.errors import InputError, InputWarning


@dataclass(frozen=True)
class SiftConfig:
    """SIFT matching settings.

    Attributes:
      max_keypoints: cap on keypoints per image (0 = no cap).
      ratio: Lowe's ratio threshold on d1 / d2.
      mutual: keep only mutual nearest neighbours.
      contrast_threshold, edge_threshold, sigma: OpenCV SIFT detector settings.
    """

    max_keypoints: int = 2048
    ratio: float = 0.8
    mutual: bool = True
    contrast_threshold: float = 0.04
    edge_threshold: float = 10.0
    sigma: float = 1.6


def _to_gray_uint8(image: np.ndarray, name: str) -> np.ndarray:
    image = np.asarray(image)
    was_uint8 = image.dtype == np.uint8
    if image.ndim == 3 and image.shape[2] in (3, 4):
        # BGR(A) -> luma with the ITU-R BT.601 weights OpenCV uses; works for any dtype.
        image = image[..., :3].astype(np.float64) @ np.array([0.114, 0.587, 0.299])
    if image.ndim != 2:
        raise InputError(f"{name}: expected an [H, W] or [H, W, 3] image, got shape {image.shape}")
    if image.dtype != np.uint8:
        # Float images in [0, 1] are common; anything else is rescaled to its own range.
        image = np.nan_to_num(image.astype(np.float64))
        hi = 255.0 if was_uint8 else (1.0 if image.max() <= 1.0 else image.max())
        image = np.clip(np.rint(image / max(hi, 1e-12) * 255.0), 0, 255).astype(np.uint8)
    return image


def sift_correspondences_rgb(
    image0: np.ndarray, image1: np.ndarray, config: SiftConfig = SiftConfig()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SIFT correspondences between two RGB images as `fsnet_jax.preprocessing.read_image`
    reads them: the one image-to-SIFT path of `build-pools` and `hypotheses`, so that one pair gives
    the same keypoints whichever command builds its pool (see `sift_correspondences`)."""
    # sift_correspondences takes OpenCV's BGR order.
    return sift_correspondences(np.asarray(image0)[..., ::-1], np.asarray(image1)[..., ::-1],
                                config)


def sift_correspondences(
    image0: np.ndarray, image1: np.ndarray, config: SiftConfig = SiftConfig()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SIFT correspondences between two images.

    Args:
      image0, image1: [H, W] grayscale or [H, W, 3] BGR images (uint8, or float in [0, 1]).
      config: matching settings.

    Returns:
      (kpts0 [M, 2], kpts1 [M, 2], scores [M]): float64 pixel coordinates (x, y) and 1 - d1/d2.
    """
    g0 = _to_gray_uint8(image0, "image0")
    g1 = _to_gray_uint8(image1, "image1")
    sift = cv2.SIFT_create(
        nfeatures=int(config.max_keypoints),
        contrastThreshold=float(config.contrast_threshold),
        edgeThreshold=float(config.edge_threshold),
        sigma=float(config.sigma),
    )
    kp0, d0 = sift.detectAndCompute(g0, None)
    kp1, d1 = sift.detectAndCompute(g1, None)
    empty = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    if d0 is None or d1 is None or len(kp0) < 2 or len(kp1) < 2:
        return empty
    # OpenCV may return a few more than nfeatures (ties in response); the cap is a promise.
    if config.max_keypoints > 0:
        kp0, d0 = kp0[: config.max_keypoints], d0[: config.max_keypoints]
        kp1, d1 = kp1[: config.max_keypoints], d1[: config.max_keypoints]
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    forward = matcher.knnMatch(d0, d1, k=2)
    i0, i1, ratio = [], [], []
    for pair in forward:
        if len(pair) < 2:
            continue
        best, second = pair
        r = best.distance / max(second.distance, 1e-12)
        if r < config.ratio:
            i0.append(best.queryIdx)
            i1.append(best.trainIdx)
            ratio.append(r)
    if not i0:
        return empty
    i0, i1, ratio = np.array(i0), np.array(i1), np.array(ratio)
    if config.mutual:
        backward = matcher.match(d1, d0)
        back = np.full(len(kp1), -1)
        for m in backward:
            back[m.queryIdx] = m.trainIdx
        keep = back[i1] == i0
        i0, i1, ratio = i0[keep], i1[keep], ratio[keep]
    pts0 = np.array([kp.pt for kp in kp0], dtype=np.float64).reshape(-1, 2)
    pts1 = np.array([kp.pt for kp in kp1], dtype=np.float64).reshape(-1, 2)
    return pts0[i0], pts1[i1], 1.0 - ratio


def load_matches(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Reads external matches from an `.npz` with `keypoints0`, `keypoints1` [M, 2], `scores` [M].

    Args:
      path: the `.npz` file.

    Returns:
      (kpts0 [M, 2], kpts1 [M, 2], scores [M] or None), float64; pixel coordinates (x, y).
      Rows with a NaN or inf (in either keypoint or the score) are dropped with an
      `InputWarning` giving their count.

    Raises:
      InputError naming the file for a missing or unreadable file, missing keys, non-numeric
      data or inconsistent shapes.
    """
    path = Path(path)
    arrays = read_npz(path, "matches file")
    missing = [k for k in ("keypoints0", "keypoints1") if k not in arrays]
    if missing:
        raise InputError(
            f"{path}: missing {missing}; expected keypoints0, keypoints1 [M, 2] and optional "
            f"scores [M] (found {sorted(arrays)})"
        )
    out = []
    for key in ("keypoints0", "keypoints1"):
        a = arrays[key]
        if not np.issubdtype(a.dtype, np.number):
            raise InputError(f"{path}: {key} must be numeric, got dtype {a.dtype}")
        if a.ndim != 2 or a.shape[1] != 2:
            raise InputError(f"{path}: {key} must have shape [M, 2], got {a.shape}")
        out.append(a.astype(np.float64))
    if len(out[0]) != len(out[1]):
        raise InputError(
            f"{path}: keypoints0 has {len(out[0])} rows but keypoints1 has {len(out[1])}"
        )
    scores = None
    if "scores" in arrays:
        s = arrays["scores"]
        if not np.issubdtype(s.dtype, np.number) or s.reshape(-1).shape != (len(out[0]),):
            raise InputError(
                f"{path}: scores must be {len(out[0])} numbers, got {s.dtype} {s.shape}"
            )
        scores = s.reshape(-1).astype(np.float64)
    finite = np.all(np.isfinite(out[0]), axis=1) & np.all(np.isfinite(out[1]), axis=1)
    if scores is not None:
        finite &= np.isfinite(scores)
    if not finite.all():
        # One policy for every command that reads matches (hypotheses, build-pools, estimate):
        # a NaN row is no match; it is dropped, and said.
        bad = np.flatnonzero(~finite)
        warnings.warn(f"{path}: dropped {len(bad)} of {len(finite)} matches with non-finite "
                      f"coordinates or scores (first: row {bad[0]})", InputWarning, stacklevel=2)
        out = [a[finite] for a in out]
        scores = scores[finite] if scores is not None else None
    return out[0], out[1], scores


def keypoints_outside(kpts: np.ndarray, image_shape: tuple[int, ...]) -> np.ndarray:
    """[M] bool: the keypoints (x, y pixels) outside the image rectangle [0, W] x [0, H]."""
    h, w = int(image_shape[0]), int(image_shape[1])
    x, y = kpts[:, 0], kpts[:, 1]
    return (x < 0) | (x > w) | (y < 0) | (y > h)


def check_matches_in_images(kpts0: np.ndarray, kpts1: np.ndarray, shape0: tuple[int, ...],
                            shape1: tuple[int, ...], source: str, strict: bool = False) -> None:
    """Matches whose keypoints lie outside their images (found on other images, or at another
    scale): an `InputWarning` with the count, an InputError when `strict`."""
    outside = keypoints_outside(kpts0, shape0) | keypoints_outside(kpts1, shape1)
    n = int(outside.sum())
    if not n:
        return
    first = int(np.flatnonzero(outside)[0])
    msg = (f"{source}: {n} of {len(outside)} matches lie outside the images (image0 "
           f"{shape0[1]}x{shape0[0]}, image1 {shape1[1]}x{shape1[0]} px; first: row {first}, "
           f"{kpts0[first].tolist()} -> {kpts1[first].tolist()})")
    if strict:
        raise InputError(msg + "; were they found on these images, at this size?")
    warnings.warn(msg + " (--strict refuses them)", InputWarning, stacklevel=2)

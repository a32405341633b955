"""The official FSNet image preprocessing: centre crop to a square, resize, ImageNet normalisation.

The crop offset and resize factor are returned in the official convention so that epipolar lines,
which live in ORIGINAL image coordinates, can be mapped onto the network's feature maps:
`disp = ((W - s) // 2, (H - s) // 2)` pixels and `scale = (size / s, size / s)` with s = min(H, W).
"""

from __future__ import annotations

import os
from typing import NamedTuple

import cv2
import numpy as np

from fsnet_jax.errors import InputError

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


class Preprocessed(NamedTuple):
    """A network-ready image.

    Attributes:
      image: [1, S, S, 3] float32, NHWC, ImageNet-normalised RGB.
      disp: [2] float32 (x, y) crop offset, original pixels.
      scale: [2] float32 network pixels per original pixel.
    """

    image: np.ndarray
    disp: np.ndarray
    scale: np.ndarray


def to_rgb_uint8(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Accepts HxW grayscale, HxWx1, HxWx3 RGB or HxWx4 RGBA uint8 and returns HxWx3 RGB uint8.

    Alpha is dropped without compositing, as PIL's convert('RGB') does in the official loader.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InputError(f"{name}: expected a uint8 image, got dtype {image.dtype}")
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[2] not in (1, 3, 4):
        raise InputError(f"{name}: expected an HxW, HxWx1, HxWx3 or HxWx4 image, got shape "
                         f"{image.shape}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise InputError(f"{name}: empty image of shape {image.shape}")
    if image.shape[2] == 1:
        image = np.repeat(image, 3, axis=2)
    return np.ascontiguousarray(image[:, :, :3])


def preprocess(image: np.ndarray, size: int = 256, name: str = "image") -> Preprocessed:
    """Centre crop, bilinear resize (half-pixel centres, no antialiasing) and normalisation.

    Args:
      image: uint8 image, see `to_rgb_uint8` for accepted layouts; any H x W.
      size: the network input side, pixels.
    Returns:
      `Preprocessed`.
    """
    rgb = to_rgb_uint8(image, name)
    h, w = rgb.shape[:2]
    s = min(h, w)
    ox, oy = (w - s) // 2, (h - s) // 2
    crop = rgb[oy:oy + s, ox:ox + s].astype(np.float32) / 255.0
    # Resizing the float image (not the uint8 one) avoids OpenCV's fixed-point uint8 path.
    resized = cv2.resize(crop, (size, size), interpolation=cv2.INTER_LINEAR)
    normalised = (resized - IMAGENET_MEAN) / IMAGENET_STD
    return Preprocessed(normalised[None].astype(np.float32),
                        np.array([ox, oy], np.float32),
                        np.array([size / s, size / s], np.float32))


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Reads an image file as HxWx3 RGB uint8; a clear error names the file if it cannot."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"image file {path} does not exist")
    data = np.fromfile(path, dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise InputError(f"image file {path} could not be decoded (not an image OpenCV can read)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

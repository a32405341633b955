"""The official FSNet image preprocessing: centre crop to a square, resize, ImageNet normalisation.

`resize` chooses the resampling: "bilinear" (the official code's, without antialiasing; what the
official checkpoints expect) or "area" (OpenCV's INTER_AREA, antialiased when shrinking: a
textured surface under a sub-pixel shift stays correlated with itself, which a model trained from
scratch at a small input size needs). A model's config carries its choice (`model.resize`).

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
RESIZE_MODES = {"bilinear": cv2.INTER_LINEAR, "area": cv2.INTER_AREA}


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


def crop_geometry(height: int, width: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The centre crop and resize of an image of `height` x `width` pixels to `size`.

    Returns:
      (disp [2] float32 (x, y) crop offset, original pixels; scale [2] float32 network pixels
      per original pixel), the official convention (see the module docstring).
    """
    s = min(int(height), int(width))
    return (np.array([(width - s) // 2, (height - s) // 2], np.float32),
            np.array([size / s, size / s], np.float32))


def preprocess(image: np.ndarray, size: int = 256, name: str = "image",
               resize: str = "bilinear") -> Preprocessed:
    """Centre crop, resize and normalisation.

    Args:
      image: uint8 image, see `to_rgb_uint8` for accepted layouts; any H x W.
      size: the network input side, pixels.
      resize: "bilinear" (half-pixel centres, no antialiasing: the official preprocessing) or
        "area" (antialiased; for models trained that way, `model.resize`).
    Returns:
      `Preprocessed`.
    """
    if resize not in RESIZE_MODES:
        raise InputError(f"resize: expected one of {sorted(RESIZE_MODES)}, got {resize!r}")
    rgb = to_rgb_uint8(image, name)
    h, w = rgb.shape[:2]
    disp, scale = crop_geometry(h, w, size)
    s = min(h, w)
    ox, oy = int(disp[0]), int(disp[1])
    crop = rgb[oy:oy + s, ox:ox + s].astype(np.float32) / 255.0
    # Resizing the float image (not the uint8 one) avoids OpenCV's fixed-point uint8 path.
    resized = cv2.resize(crop, (size, size), interpolation=RESIZE_MODES[resize])
    normalised = (resized - IMAGENET_MEAN) / IMAGENET_STD
    return Preprocessed(normalised[None].astype(np.float32), disp, scale)


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Reads an image file (any size; RGB, gray or RGBA) as [H, W, 3] RGB uint8.

    The one image reader of the commands, the datasets and training. Raises InputError naming the
    file when it is a folder, missing, unreadable or not an image OpenCV can decode.
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        raise InputError(f"image file {path} is a folder; expected an image file")
    if not os.path.isfile(path):
        raise InputError(f"image file {path} does not exist")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise InputError(f"image file {path} could not be read ({err.strerror or err})") from err
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise InputError(f"image file {path} could not be decoded (not an image OpenCV can read)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

"""The one pair record every reader returns, and the depth loader (images:
`fsnet_jax.preprocessing.read_image`).

Conventions (those of the pairs-with-ground-truth files, ScanNet and MegaDepth as LoFTR reads them):
- `K0`, `K1` are 3x3 intrinsics in pixels for the image as stored on disk; integer pixel coordinates
  are pixel centres (OpenCV).
- `T_0to1` is 4x4 and maps camera-0 coordinates to camera-1 coordinates: x1 = R x0 + t, with t in
  metres when depth is known (depth and translation share units).
- `rot0`, `rot1` are EXIF-style quarter turns carried from pairs files. Intrinsics and pose refer
  to the image as stored, so correspondences and pools built on the stored image are consistent
  without applying them; they matter only to consumers that want the upright image.
- Depth maps are float32 metres, 0 where unknown.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import cv2
import numpy as np

from fsnet_jax.errors import InputError

# Depth PNGs (ScanNet, and the synthetic pairs layout) hold uint16 millimetres.
DEPTH_PNG_SCALE = 1000.0


@dataclasses.dataclass(frozen=True)
class PairRecord:
    """One image pair with its calibration and ground truth.

    Attributes:
      name: unique, filesystem-safe id of the pair (used for pool file names), e.g.
        'scene0000_00/3_7'.
      image0_path, image1_path: image files.
      K0, K1: [3, 3] float64 intrinsics in pixels.
      T_0to1: [4, 4] float64 relative pose, camera-0 to camera-1 coordinates (may hold NaN when
        the source pose is invalid; `problem()` then says so).
      depth0_path, depth1_path: optional depth files (ScanNet-style uint16 mm PNG, HDF5 with a
        `depth` dataset in metres, or `.npy` metres).
      overlap: visual overlap score from the source index, or None when unknown.
      rot0, rot1: EXIF-style quarter turns (0..3).
      skip_reason: set by a reader that already knows the pair is unusable (e.g. a pose file that
        cannot be parsed); long jobs skip such pairs and count the reason.
    """

    name: str
    image0_path: str
    image1_path: str
    K0: np.ndarray
    K1: np.ndarray
    T_0to1: np.ndarray
    depth0_path: str | None = None
    depth1_path: str | None = None
    overlap: float | None = None
    rot0: int = 0
    rot1: int = 0
    skip_reason: str | None = None

    @property
    def has_depth(self) -> bool:
        return self.depth0_path is not None and self.depth1_path is not None

    def problem(self) -> str | None:
        """Why this pair cannot be used, or None: the reader's reason, then non-finite geometry."""
        if self.skip_reason is not None:
            return self.skip_reason
        if not np.all(np.isfinite(self.T_0to1)):
            return "pose not finite"
        if not (np.all(np.isfinite(self.K0)) and np.all(np.isfinite(self.K1))):
            return "intrinsics not finite"
        return None


def relative_pose(T_a: np.ndarray, T_b: np.ndarray, convention: str) -> np.ndarray:
    """The camera-0 to camera-1 pose from two absolute poses.

    Args:
      T_a, T_b: [4, 4] absolute poses of cameras 0 and 1.
      convention: 'cam_to_world' (ScanNet pose files: T_0to1 = inv(T_b) @ T_a) or
        'world_to_cam' (MegaDepth scene info: T_0to1 = T_b @ inv(T_a)).

    Returns:
      [4, 4] float64 T_0to1 (NaN when an input pose is singular or not finite).
    """
    T_a = np.asarray(T_a, dtype=np.float64)
    T_b = np.asarray(T_b, dtype=np.float64)
    if not (np.all(np.isfinite(T_a)) and np.all(np.isfinite(T_b))):
        return np.full((4, 4), np.nan)
    try:
        if convention == "cam_to_world":
            return np.linalg.inv(T_b) @ T_a
        if convention == "world_to_cam":
            return T_b @ np.linalg.inv(T_a)
    except np.linalg.LinAlgError:
        return np.full((4, 4), np.nan)
    raise ValueError(f"convention: expected 'cam_to_world' or 'world_to_cam', got {convention!r}")


def load_depth(path: str | os.PathLike) -> np.ndarray:
    """Reads a depth map as float32 metres [H, W], 0 where unknown (NaN / inf / <= 0 become 0).

    The format follows the suffix: `.png` uint16 millimetres (ScanNet), `.h5` / `.hdf5` with a
    `depth` dataset in metres (MegaDepth), `.npy` metres. Raises InputError naming the file when
    it is missing, unreadable or not a 2-D map.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise InputError(f"{path}: depth file not found")
    if suffix == ".png":
        raw = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"{path}: not a decodable depth PNG")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputError(
                f"{path}: expected a single-channel uint16 PNG in millimetres, got "
                f"{raw.dtype} with shape {raw.shape}"
            )
        depth = raw.astype(np.float32) / np.float32(DEPTH_PNG_SCALE)
    elif suffix in (".h5", ".hdf5"):
        import h5py

        try:
            with h5py.File(path, "r") as f:
                if "depth" not in f:
                    raise InputError(f"{path}: HDF5 file has no 'depth' dataset")
                depth = np.asarray(f["depth"], dtype=np.float32)
        except OSError as err:
            raise InputError(f"{path}: not a readable HDF5 file ({err})") from err
    elif suffix == ".npy":
        try:
            depth = np.load(path, allow_pickle=False).astype(np.float32)
        except (OSError, ValueError) as err:
            raise InputError(f"{path}: not a readable .npy depth map ({err})") from err
    else:
        raise InputError(f"{path}: unknown depth format {suffix!r}; expected .png, .h5 or .npy")
    if depth.ndim != 2:
        raise InputError(f"{path}: expected a 2-D depth map, got shape {depth.shape}")
    depth[~(np.isfinite(depth) & (depth > 0))] = 0.0
    return depth

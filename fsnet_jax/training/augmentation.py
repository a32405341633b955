"""Label-preserving augmentation of a training pair: both images mirrored left to right.

Mirroring both images is the same as mirroring the world: with M = diag(-1, 1, 1) every camera
point X becomes M X, so the relative pose (R, t) becomes (M R M, M t) and the intrinsics K
become P K M, where P maps a pixel x to W - 1 - x (pixel centres at integer coordinates, the
convention of OpenCV and of the synthetic renderer). A conjugation by M keeps the angle of a
rotation and M keeps the angle between two directions, so a hypothesis' rotation and
translation errors (and its RE1: distances are kept) are those of the unmirrored pair: each
mirrored pair is a new pair with exactly known labels. Its fundamental matrices are
P_B^T F P_A (P is its own inverse). The network's own pixel convention (`preprocessing`: map
pixel q at original pixel q / s + disp) is mirrored with the image, so the mirrored example is
what the network would see of a mirrored scene, to the pixel.

An addition to the paper's protocol (`config.data.flip_prob`, default 0: off).
"""

from __future__ import annotations

import numpy as np

_MIRROR = np.diag([-1.0, 1.0, 1.0])


def flip_matrix(width: int) -> np.ndarray:
    """[3, 3] homogeneous map of pixel (x, y) to (width - 1 - x, y), original pixels."""
    return np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def flip_fundamentals(fundamentals: np.ndarray, width_a: int, width_b: int) -> np.ndarray:
    """Fundamental matrices [..., 3, 3] (x_B^T F x_A = 0, pixels) of the pair with both images
    mirrored (widths in pixels), each with the Frobenius norm of its input."""
    F = np.asarray(fundamentals, np.float64)
    out = flip_matrix(width_b).T @ F @ flip_matrix(width_a)
    norm_in = np.linalg.norm(F, axis=(-2, -1), keepdims=True)
    norm_out = np.linalg.norm(out, axis=(-2, -1), keepdims=True)
    return out * np.divide(norm_in, norm_out, out=np.zeros_like(norm_in), where=norm_out > 0)


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """[3, 3] intrinsics (pixels) of a camera whose image of `width` pixels is mirrored: P K M,
    again upper triangular with a positive focal length (cx -> width - 1 - cx)."""
    return flip_matrix(width) @ np.asarray(K, np.float64) @ _MIRROR


def flip_relative_pose(T_ab: np.ndarray) -> np.ndarray:
    """[4, 4] (or [3, 4]) relative pose A -> B of the mirrored pair: (M R M, M t)."""
    T = np.array(T_ab, np.float64)
    T[:3, :3] = _MIRROR @ T[:3, :3] @ _MIRROR
    T[:3, 3] = _MIRROR @ T[:3, 3]
    return T


def flip_image(image: np.ndarray) -> np.ndarray:
    """[H, W, ...] image or depth map mirrored left to right (a contiguous copy)."""
    return np.ascontiguousarray(np.asarray(image)[:, ::-1])

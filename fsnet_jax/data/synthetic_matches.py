"""Synthetic correspondences for the estimator's tests and benchmarks (`benchmarks/estimator_*.py`,
`benchmarks/magsac_speed.py`); in the package rather than under tests/ because the benchmarks,
which do not import the tests' helpers, use it too.

A random scene (points in a box in front of camera 0) seen by two cameras with a random relative
pose; inliers are the projections with Gaussian pixel noise, outliers are uniform in the image.
Independent of the training data generator (`fsnet_jax.data.synthetic`), which renders images.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fsnet_jax.geometry.two_view import essential_from_pose, fundamental_from_essential


def _rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.deg2rad(rng.uniform(0.0, max_deg))
    W = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * W + (1 - np.cos(a)) * W @ W


def synthetic_pair(rng: np.random.Generator, num: int, outlier_ratio: float,
                   noise_px: float = 1.0, width: int = 640, height: int = 480,
                   calibrated: bool = True) -> dict[str, Any]:
    """One pair of matched keypoints with ground truth.

    Args:
      rng: the generator (the only source of randomness).
      num: correspondences in all; outlier_ratio: their share of uniform outliers.
      noise_px: standard deviation of the inliers' Gaussian pixel noise in both images.
      width, height: image size (pixels); calibrated: same known K for both cameras if True,
        otherwise two different random focal lengths (the uncalibrated F variant).

    Returns:
      dict with kpts0, kpts1 [num, 2] (pixels), K0, K1 [3, 3], R [3, 3], t [3] (unit,
      x1 = R x0 + t), F [3, 3] (pixels, unit norm), is_inlier [num] bool.
    """
    def intrinsics():
        f = rng.uniform(0.8, 1.2) * width if not calibrated else 0.9 * width
        return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])

    K0 = intrinsics()
    K1 = intrinsics() if not calibrated else K0.copy()
    R = _rotation(rng, 30.0)
    c = rng.normal(size=3)
    c *= rng.uniform(0.3, 1.5) / np.linalg.norm(c)  # camera 1's centre in camera 0's frame
    t = -R @ c
    n_in = int(round(num * (1.0 - outlier_ratio)))
    pts0 = np.zeros((0, 2))
    pts1 = np.zeros((0, 2))
    while len(pts0) < n_in:
        # Points in the view frustum of camera 0 at depths 2..8; keep those both cameras see.
        z = rng.uniform(2.0, 8.0, 4 * n_in + 16)
        uv = rng.uniform([0, 0], [width, height], (len(z), 2))
        X = (np.linalg.inv(K0) @ np.c_[uv, np.ones(len(z))].T).T * z[:, None]
        Y = X @ R.T + t
        ok = Y[:, 2] > 0.1
        p1 = (Y[ok] @ K1.T)
        p1 = p1[:, :2] / p1[:, 2:]
        vis = (p1[:, 0] >= 0) & (p1[:, 0] < width) & (p1[:, 1] >= 0) & (p1[:, 1] < height)
        pts0 = np.r_[pts0, uv[ok][vis]]
        pts1 = np.r_[pts1, p1[vis]]
    pts0 = pts0[:n_in] + rng.normal(0.0, noise_px, (n_in, 2))
    pts1 = pts1[:n_in] + rng.normal(0.0, noise_px, (n_in, 2))
    n_out = num - n_in
    out0 = rng.uniform([0, 0], [width, height], (n_out, 2))
    out1 = rng.uniform([0, 0], [width, height], (n_out, 2))
    perm = rng.permutation(num)
    kpts0 = np.r_[pts0, out0][perm]
    kpts1 = np.r_[pts1, out1][perm]
    is_inlier = np.r_[np.ones(n_in, bool), np.zeros(n_out, bool)][perm]
    tu = t / np.linalg.norm(t)
    F = np.asarray(fundamental_from_essential(essential_from_pose(R, tu), K0, K1))
    return {"kpts0": kpts0, "kpts1": kpts1, "K0": K0, "K1": K1, "R": R, "t": tu,
            "F": F / np.linalg.norm(F), "is_inlier": is_inlier}

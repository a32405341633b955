"""Training hypotheses made by perturbing the ground-truth pose by known angles (opt-in).

A pool of minimal-sample hypotheses holds few good ones (a few percent within 10 degrees on the
synthetic scenes), so the low-error bins of the bin sampler are drawn from the same handful of
matrices per pair again and again. Replacing a share of the drawn hypotheses by the ground-truth
pose rotated by up to `max_rotation_deg` and with its translation direction turned by up to
`max_translation_deg` gives every pair a continuum of near-correct hypotheses whose errors are
known, which is what the network has to learn to read off the epipolar lines.

The errors are not the perturbation angles but those `pools` computes for any hypothesis
(`pose_errors_of_fundamentals`: decomposition with the cheirality test on the pair's
correspondences), so perturbed and pool hypotheses are supervised alike. This is an addition to
the paper's protocol (`config.data.perturbed_fraction`, default 0: off).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from fsnet_jax.geometry.two_view import (
    essential_from_pose,
    fundamental_from_essential,
    pose_errors_of_fundamentals,
)

POOL_KEYS = ("K0", "K1", "T_0to1", "keypoints0", "keypoints1")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def perturbed_fundamentals(T_0to1: np.ndarray, K0: np.ndarray, K1: np.ndarray,
                           rng: np.random.Generator, count: int, max_rotation_deg: float,
                           max_translation_deg: float) -> np.ndarray:
    """`count` fundamental matrices of the ground-truth pose perturbed by random angles.

    The rotation is composed with a rotation of U(0, max_rotation_deg) degrees about a random
    axis; the translation direction is turned by U(0, max_translation_deg) degrees about a random
    axis perpendicular to it.

    Args:
      T_0to1: [4, 4] ground-truth relative pose (camera 0 to camera 1).
      K0, K1: [3, 3] intrinsics, pixels.
      rng: the example's generator.
      count: matrices wanted.

    Returns:
      [count, 3, 3] float64 fundamental matrices, unit Frobenius norm (x1^T F x0 = 0, pixels).
    """
    R, t = np.asarray(T_0to1, np.float64)[:3, :3], np.asarray(T_0to1, np.float64)[:3, 3]
    t_dir = _unit(t)
    out = np.empty((count, 3, 3))
    for i in range(count):
        a_R = np.radians(rng.uniform(0.0, max_rotation_deg))
        R_h = Rotation.from_rotvec(a_R * _unit(rng.normal(size=3))).as_matrix() @ R
        perp = rng.normal(size=3)
        perp = _unit(perp - perp.dot(t_dir) * t_dir)
        t_h = Rotation.from_rotvec(
            np.radians(rng.uniform(0.0, max_translation_deg)) * perp).as_matrix() @ t_dir
        F = fundamental_from_essential(essential_from_pose(R_h, t_h), K0, K1)
        out[i] = F / np.linalg.norm(F)
    return out


def replace_with_perturbed(pool: dict[str, Any], rng: np.random.Generator, count: int,
                           fraction: float, max_rotation_deg: float, max_translation_deg: float
                           ) -> dict[str, np.ndarray] | None:
    """Which of `count` drawn hypotheses to replace, and by what.

    Args:
      pool: pool arrays including `POOL_KEYS` (a pool without them, or whose ground-truth
        translation is zero, is left alone).
      rng: the example's generator (consumed only when `fraction` > 0).
      count: hypotheses drawn for the example.
      fraction: probability that each is replaced.

    Returns:
      None when nothing is replaced, else {'mask': [count] bool, 'fundamentals': [n, 3, 3],
      'err_R', 'err_t': [n] degrees} for the n replaced slots, in slot order.
    """
    if fraction <= 0 or any(pool.get(k) is None for k in POOL_KEYS):
        return None
    mask = rng.uniform(size=count) < fraction
    T = np.asarray(pool["T_0to1"], np.float64)
    if not mask.any() or not np.linalg.norm(T[:3, 3]) > 0:
        return None
    F = perturbed_fundamentals(T, pool["K0"], pool["K1"], rng, int(mask.sum()),
                               max_rotation_deg, max_translation_deg)
    err_R, err_t = pose_errors_of_fundamentals(F, pool["K0"], pool["K1"], pool["keypoints0"],
                                               pool["keypoints1"], T)
    return {"mask": mask, "fundamentals": F, "err_R": err_R, "err_t": err_t}

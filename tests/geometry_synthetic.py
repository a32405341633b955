"""Synthetic two-view scenes for the geometry tests: random 3D points seen by two cameras."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

K_DEFAULT = np.array([[520.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def rotation(axis_angle) -> np.ndarray:
    """Rodrigues' formula, so the tests do not depend on the code under test."""
    w = np.asarray(axis_angle, dtype=np.float64)
    theta = np.linalg.norm(w)
    if theta == 0:
        return np.eye(3)
    k = w / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


def skew(t) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]], dtype=np.float64)


def unit(M) -> np.ndarray:
    M = np.asarray(M, dtype=np.float64)
    M = M / np.linalg.norm(M)
    return M * np.sign(M.flat[np.argmax(np.abs(M))])


@dataclass
class Scene:
    K0: np.ndarray
    K1: np.ndarray
    T: np.ndarray  # T_0to1
    E: np.ndarray  # unit ground-truth essential matrix
    F: np.ndarray  # unit ground-truth fundamental matrix
    kpts0: np.ndarray  # [N, 2] pixels
    kpts1: np.ndarray
    inlier: np.ndarray  # [N] bool
    points: np.ndarray  # [N, 3] camera-0 coordinates


def make_scene(
    seed: int,
    n: int = 200,
    noise_px: float = 0.0,
    outlier_ratio: float = 0.0,
    planar: bool = False,
    K0: np.ndarray = K_DEFAULT,
    K1: np.ndarray = K_DEFAULT,
) -> Scene:
    rng = np.random.default_rng(seed)
    R = rotation(rng.normal(0.0, 0.15, 3))
    t = np.array([rng.uniform(-1, 1), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])
    t = t / np.linalg.norm(t) * 0.8
    if planar:
        X = np.c_[rng.uniform(-2, 2, (n, 2)), np.full(n, 6.0)]
    else:
        X = rng.uniform([-2.5, -2, 4], [2.5, 2, 9], (n, 3))
    p0 = X @ K0.T
    p0 = p0[:, :2] / p0[:, 2:]
    X1 = X @ R.T + t
    p1 = X1 @ K1.T
    p1 = p1[:, :2] / p1[:, 2:]
    p0 = p0 + rng.normal(0, noise_px, p0.shape) if noise_px else p0
    p1 = p1 + rng.normal(0, noise_px, p1.shape) if noise_px else p1
    inlier = np.ones(n, bool)
    n_out = int(round(outlier_ratio * n))
    if n_out:
        idx = rng.choice(n, n_out, replace=False)
        p1[idx] = rng.uniform([0, 0], [640, 480], (n_out, 2))
        inlier[idx] = False
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    E = skew(t) @ R
    F = np.linalg.inv(K1).T @ E @ np.linalg.inv(K0)
    return Scene(K0, K1, T, unit(E), unit(F), p0, p1, inlier, X)


def model_distance(A, B) -> float:
    """Distance between two models up to scale and sign."""
    A, B = unit(A), unit(B)
    return float(min(np.linalg.norm(A - B), np.linalg.norm(A + B)))


def _same_up_to_sign(A, B) -> float:
    """Largest entry difference between two models up to scale and sign."""
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    return min(np.abs(A - B).max(), np.abs(A + B).max())


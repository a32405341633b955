"""Mirroring a training pair keeps its labels: the geometry by hand on projected points, and a
mirrored training example against the unmirrored one (images, hypotheses, labels, matches)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fsnet_jax.errors import InputError
from fsnet_jax.geometry.dense_correspondences import warp_pixels
from fsnet_jax.geometry.two_view import (
    essential_from_pose,
    fundamental_from_essential,
    rotation_error_deg,
    translation_error_deg,
)
from fsnet_jax.hypotheses import save_pool
from fsnet_jax.training import augmentation
from fsnet_jax.training.input_pipeline import BatchIterator, list_pools, load_example

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_trainer import make_pools  # noqa: E402


def _unit(F):
    F = F / np.linalg.norm(F)
    return F * np.sign(F.flat[np.argmax(np.abs(F))])


def test_mirrored_cameras_see_the_mirrored_pixels_and_keep_the_pose_errors():
    rng = np.random.default_rng(0)
    K0 = np.array([[500.0, 0, 300], [0, 510.0, 200], [0, 0, 1]])
    K1 = np.array([[450.0, 0, 330], [0, 450.0, 250], [0, 0, 1]])
    w0, w1 = 640, 600
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.2).as_matrix()
    t = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    X0 = np.c_[rng.uniform(-1, 1, (20, 2)), rng.uniform(4, 8, 20)].T  # camera-0 points
    X1 = R @ X0 + t[:, None]
    x0, x1 = K0 @ X0 / X0[2], K1 @ X1 / X1[2]
    # The mirrored cameras project the mirrored world to the mirrored pixels ...
    Tf = augmentation.flip_relative_pose(T)
    K0f, K1f = augmentation.flip_intrinsics(K0, w0), augmentation.flip_intrinsics(K1, w1)
    M = np.diag([-1.0, 1, 1])
    Y0 = M @ X0
    Y1 = Tf[:3, :3] @ Y0 + Tf[:3, 3:]
    np.testing.assert_allclose(K0f @ Y0 / Y0[2], augmentation.flip_matrix(w0) @ x0, atol=1e-9)
    np.testing.assert_allclose(K1f @ Y1 / Y1[2], augmentation.flip_matrix(w1) @ x1, atol=1e-9)
    assert K0f[0, 0] == 500.0 and K0f[0, 2] == w0 - 1 - 300 and K0f[1, 0] == K0f[2, 0] == 0
    # ... their fundamental matrix is the mirrored one, with the input's norm ...
    F = fundamental_from_essential(essential_from_pose(R, t), K0, K1)
    F /= np.linalg.norm(F)
    Ff = augmentation.flip_fundamentals(F, w0, w1)
    assert np.linalg.norm(Ff) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(
        _unit(Ff), _unit(fundamental_from_essential(essential_from_pose(Tf[:3, :3], Tf[:3, 3]),
                                                    K0f, K1f)), atol=1e-9)
    xf0, xf1 = augmentation.flip_matrix(w0) @ x0, augmentation.flip_matrix(w1) @ x1
    residual = np.abs(np.einsum("in,ij,jn->n", xf1, Ff, xf0))
    assert residual.max() < 1e-9
    # ... and a hypothesis' rotation and translation errors are those of the unmirrored pair.
    R_h = Rotation.from_rotvec(rng.normal(size=3) * 0.1).as_matrix() @ R
    t_h = t + rng.normal(size=3) * 0.3
    T_h = np.eye(4)
    T_h[:3, :3], T_h[:3, 3] = R_h, t_h
    T_hf = augmentation.flip_relative_pose(T_h)
    assert rotation_error_deg(T_hf[:3, :3], Tf[:3, :3]) == pytest.approx(
        rotation_error_deg(R_h, R), abs=1e-9)
    assert translation_error_deg(T_hf[:3, 3], Tf[:3, 3]) == pytest.approx(
        translation_error_deg(t_h, t), abs=1e-9)


@pytest.mark.parametrize("resize", ["area", "bilinear"])
def test_mirrored_example_is_the_unmirrored_one_mirrored(tmp_path, resize):
    # 80 x 64 images: a centre crop 8 pixels in from either side, the same in the mirror.
    entry = list_pools([make_pools(tmp_path, num_pairs=1, hypotheses=6, seed=3)])[0][0]
    # A small motion, so that most of A's cells see B's (constant) depth.
    pool = dict(np.load(entry.pool_file))
    pool["T_0to1"] = np.eye(4)
    pool["T_0to1"][:3, :3] = Rotation.from_rotvec([0.0, 0.05, 0.02]).as_matrix()
    pool["T_0to1"][:3, 3] = [0.3, 0.05, 0.0]
    save_pool(entry.pool_file, pool)
    args = dict(example=5, seed=1, image_size=32, loss="soft_l1",
                bin_edges=(0.0, 5.0, 20.0, 180.0), hypotheses_per_pair=3, resize=resize,
                matches=True)
    plain = load_example(entry, flip_prob=0.0, **args)
    flipped = load_example(entry, flip_prob=1.0, **args)
    for key in ("err_R", "err_t", "re1", "disp_a", "scale_a", "disp_b", "scale_b"):
        np.testing.assert_array_equal(flipped[key], plain[key])
    for key in ("image_a", "image_b"):
        np.testing.assert_allclose(flipped[key], plain[key][:, ::-1], atol=1e-5)
    np.testing.assert_allclose(flipped["fundamental"],
                               augmentation.flip_fundamentals(plain["fundamental"], 80, 80),
                               atol=1e-6)
    np.testing.assert_allclose(
        _unit(flipped["fundamental_gt"].astype(np.float64)),
        _unit(augmentation.flip_fundamentals(plain["fundamental_gt"], 80, 80)), atol=1e-5)
    # The mirrored pair's depth-derived matches, taken back to the unmirrored images, are that
    # pair's own matches of the same points.
    side, per_px = 8, 32 / 64 / 4  # map side; map pixels per original pixel
    ys, xs = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    cells = np.stack([xs.ravel(), ys.ravel()], axis=1) / per_px + plain["disp_a"]
    match = flipped["match_xy_ab"].astype(np.float64) / per_px + plain["disp_b"]
    ok = np.isfinite(match).all(axis=1)
    assert ok.sum() >= 40  # of 64 cells
    def unmirrored(xy):  # pixel x -> 79 - x in the 80-pixel-wide images
        return (augmentation.flip_matrix(80) @ np.c_[xy, np.ones(len(xy))].T)[:2].T

    T = np.vstack([pool["T_0to1"][:3], [0, 0, 0, 1]])
    expected = warp_pixels(unmirrored(cells[ok]), np.load(entry.depth0), pool["K0"], pool["K1"],
                           T, np.load(entry.depth1), image_shape1=(64, 80))
    np.testing.assert_allclose(unmirrored(match[ok]), expected, atol=1e-3)
    # Off, the example is drawn as before: no extra draw from the example's generator.
    np.testing.assert_array_equal(load_example(entry, **args)["fundamental"],
                                  plain["fundamental"])


def test_flip_prob_out_of_range_is_refused(tmp_path):
    entries = list_pools([make_pools(tmp_path, num_pairs=1, hypotheses=6)])[0]
    with pytest.raises(InputError, match="config.data.flip_prob"):
        BatchIterator(entries, 1, 0, 32, "soft_l1", (0.0, 180.0), workers=0, flip_prob=1.5)

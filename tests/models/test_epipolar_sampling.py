"""Epipolar line sampling: the official rule where it is well conditioned, and the edge cases."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from fsnet_jax.models.epipolar_sampling import bilinear_taps, epipolar_line_samples, query_grid

W = H = 16
DISP = np.array([80.0, 0.0])  # crop offset of a 640x480 image, original pixels
SCALE = np.array([64 / 480 / 4] * 2)  # feature-map pixels per original pixel (64-px network)
SPACING = 8.0 / (64 / 480)  # 8 network pixels, in original pixels


def official_rule(F, q_map, num, disp=DISP, scale=SCALE, spacing=SPACING):
    """The official sampling rule as ../shared/notes/official-model.md states it, in float64."""
    out = np.zeros((len(q_map), num, 2))
    for i, p in enumerate(q_map):
        x, y = p / scale + disp
        a, b, c = F @ np.array([x, y, 1.0])
        b = b if b != 0 else 1e-16
        m, k = -a / b, -c / b
        cands = []
        for xb in (0.0, W):  # left/right borders, feature px
            xo = xb / scale[0] + disp[0]
            yf = ((m * xo + k) - disp[1]) * scale[1]
            if 0 <= yf < H:
                cands.append(xb)
        for yb in (0.0, H):
            yo = yb / scale[1] + disp[1]
            xf = ((yo - k) / (m if m != 0 else 1e-16) - disp[0]) * scale[0]
            if 0 <= xf < W:
                cands.append(xf)
        x0 = min(cands) if cands else 2 * W
        x0o = x0 / scale[0] + disp[0]
        dx = spacing / np.sqrt(1 + m * m)
        xs = x0o + dx * np.arange(num)
        ys = m * xs + k
        out[i, :, 0] = (xs - disp[0]) * scale[0]
        out[i, :, 1] = (ys - disp[1]) * scale[1]
    return out


def samples(F, q, num=9):
    return np.asarray(epipolar_line_samples(jnp.asarray(F, jnp.float32), jnp.asarray(q), DISP,
                                            SCALE, DISP, SCALE, (H, W), num, SPACING))


def random_F(rng):
    scale = np.array([[1e-5, 1e-5, 1e-2], [1e-5, 1e-5, 1e-2], [1e-2, 1e-2, 1]])
    F = rng.normal(size=(3, 3)) * scale
    u, s, vt = np.linalg.svd(F)
    return u @ np.diag([s[0], s[1], 0.0]) @ vt


def test_matches_official_rule_on_well_conditioned_lines():
    rng = np.random.default_rng(0)
    q = query_grid(W, 2)
    checked = 0
    for _ in range(20):
        F = random_F(rng)
        ref = official_rule(F, q, 9)
        got = samples(F, q)
        # Only lines that are not steep are well conditioned in the official formulation, and only
        # points on the map matter (off-map points sample zeros whatever their coordinates).
        lines = (np.c_[q / SCALE + DISP, np.ones(len(q))] @ F.T)
        ok = np.abs(lines[:, 0]) < 5 * np.abs(lines[:, 1])
        inside = (ref[..., 0] >= 0) & (ref[..., 0] <= W - 1) & (ref[..., 1] >= 0) & (
            ref[..., 1] <= H - 1)
        sel = ok[:, None] & inside
        np.testing.assert_allclose(got[sel], ref[sel], atol=2e-3)
        checked += sel.sum()
    assert checked > 1000


def test_horizontal_line_runs_left_to_right_with_fixed_spacing():
    # Line y = 240 (original) for every query: F maps any point to (0, 1, -240).
    F = np.zeros((3, 3))
    F[1, 2], F[2, 2] = 1.0, -240.0  # l = F x = (0, 1, -240) for x = (., ., 1)
    got = samples(F, query_grid(W, 4))
    np.testing.assert_allclose(got[..., 1], 240 * SCALE[1], atol=1e-4)
    np.testing.assert_allclose(got[:, 0, 0], 0.0, atol=1e-4)  # starts at the left border
    np.testing.assert_allclose(np.diff(got[..., 0], axis=1), 2.0, atol=1e-4)  # 2 feature px


def test_vertical_line_is_sampled_along_its_direction():
    # l = (1, 0, -320): the vertical line x = 320 (original) = 8 feature px in the map.
    F = np.zeros((3, 3))
    F[0, 2], F[2, 2] = 1.0, -320.0
    got = samples(F, query_grid(W, 4))
    assert np.all(np.isfinite(got))
    x_expected = (320 - DISP[0]) * SCALE[0]
    np.testing.assert_allclose(got[..., 0], x_expected, atol=1e-4)
    np.testing.assert_allclose(got[:, 0, 1], 0.0, atol=1e-4)  # from the top
    np.testing.assert_allclose(np.diff(got[..., 1], axis=1), 2.0, atol=1e-4)
    # Nearly vertical: the official y = m x + k form is ill conditioned; here the points still
    # lie on the line and keep their spacing. With b > 0 and a > 0 the slope is hugely negative,
    # so "left to right" (the official orientation) walks up from the bottom border.
    F2 = F.copy()
    F2[1, 2] = 1e-7
    got2 = samples(F2, query_grid(W, 4))
    np.testing.assert_allclose(got2[..., 0], x_expected, atol=1e-3)
    np.testing.assert_allclose(got2[:, 0, 1], H, atol=1e-3)
    np.testing.assert_allclose(np.diff(got2[..., 1], axis=1), -2.0, atol=1e-3)


@pytest.mark.parametrize("scale", [1.0, 7.0, -1.0, -1e-4])
def test_scale_and_sign_of_F_do_not_matter(scale):
    rng = np.random.default_rng(1)
    F = random_F(rng)
    q = query_grid(W, 2)
    vertical = np.zeros((3, 3))
    vertical[0, 2], vertical[2, 2] = 1.0, -320.0
    for f in (F, vertical):
        np.testing.assert_allclose(samples(scale * f, q), samples(f, q), atol=1e-3)


def test_line_missing_the_map_samples_zeros():
    # y = -1000: far above the image.
    F = np.zeros((3, 3))
    F[1, 2], F[2, 2] = 1.0, 1000.0
    got = samples(F, query_grid(W, 4))
    idx, w = bilinear_taps(jnp.asarray(got), (H, W))
    assert np.all(np.isfinite(got))
    assert float(jnp.abs(w).max()) == 0.0
    assert int(idx.min()) >= 0 and int(idx.max()) < H * W


def test_bilinear_taps_interpolate_and_zero_pad():
    rng = np.random.default_rng(2)
    fmap = rng.normal(size=(H, W))
    pts = np.array([[3.25, 4.5], [0.0, 0.0], [15.0, 15.0], [-0.5, 3.0], [15.5, 2.0], [7.0, -3.0],
                    [np.nan, 1.0], [np.inf, 2.0]])
    idx, w = bilinear_taps(jnp.asarray(pts, jnp.float32), (H, W))
    vals = (np.asarray(w) * fmap.reshape(-1)[np.asarray(idx)]).sum(-1)
    expected = []
    for x, y in pts:
        if not np.isfinite(x) or not np.isfinite(y):
            expected.append(0.0)
            continue
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        acc = 0.0
        for dy in (0, 1):
            for dx in (0, 1):
                xi, yi = x0 + dx, y0 + dy
                if 0 <= xi < W and 0 <= yi < H:
                    acc += (1 - abs(x - xi)) * (1 - abs(y - yi)) * fmap[yi, xi]
        expected.append(acc)
    np.testing.assert_allclose(vals, expected, atol=1e-5)


def test_query_grid_order():
    g = query_grid(64, 2)
    assert g.shape == (1024, 2)
    i = 37
    np.testing.assert_array_equal(g[i], [2 * (i % 32), 2 * (i // 32)])

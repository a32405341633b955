"""Exact ray casting of a synthetic scene (slab tests) and its Lambertian shading with
mip-mapped textures: depth and images of a view (see `fsnet_jax.data.synthetic`)."""

from __future__ import annotations

import numpy as np

from fsnet_jax.data.synthetic.scene import _FACES_PER_BOX, Scene, View, _rot_z

# Rays per chunk: bounds the float64 temporaries of one render to a few tens of MB.
_CHUNK = 65536


# ----------------------------------------------------------------------------------------------
# Ray casting


def cast_rays(scene: Scene, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact first intersection of rays with the scene.

    Args:
      origin: [3] common ray origin (a camera centre inside the room), metres.
      dirs: [N, 3] ray directions (any length; the hit point is origin + t * dir).

    Returns:
      t [N] float64 ray parameters of the first hit (inf where none) and surface_id [N] int32
      (-1 where none).
    """
    dirs = np.asarray(dirs, dtype=np.float64)
    o = np.asarray(origin, dtype=np.float64)
    n = len(dirs)
    with np.errstate(divide="ignore", invalid="ignore"):
        # Inside a convex room the ray leaves through the nearest of the three facing walls.
        wall = np.where(dirs > 0, scene.room, 0.0)
        t_axes = (wall - o) / dirs
        t_axes = np.where(np.isfinite(t_axes) & (t_axes > 0), t_axes, np.inf)
        axis = np.argmin(t_axes, axis=1)
        t = t_axes[np.arange(n), axis]
        sid = (2 * axis + (dirs[np.arange(n), axis] > 0)).astype(np.int32)
        sid[~np.isfinite(t)] = -1
        for b, (cx, cy, hx, hy, height, yaw) in enumerate(scene.boxes):
            R = _rot_z(yaw)
            o_l = R.T @ (o - np.array([cx, cy, 0.0]))
            d_l = dirs @ R  # rows are R.T @ dir
            lo = np.array([-hx, -hy, 0.0])
            hi = np.array([hx, hy, height])
            t1 = (lo - o_l) / d_l
            t2 = (hi - o_l) / d_l
            # A ray parallel to a slab is inside it for all t or for none.
            inside = (o_l > lo) & (o_l < hi)
            t_near_ax = np.where(d_l == 0, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
            t_far_ax = np.where(d_l == 0, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
            ax = np.argmax(t_near_ax, axis=1)
            t_near = t_near_ax[np.arange(n), ax]
            t_far = np.min(t_far_ax, axis=1)
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < t)
            face = 2 * ax + (d_l[np.arange(n), ax] < 0)
            t = np.where(hit, t_near, t)
            sid = np.where(hit, 6 + _FACES_PER_BOX * b + face, sid).astype(np.int32)
    return t, sid


def pixel_rays(K: np.ndarray, T_wc: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """World-frame ray directions [N, 3] through `pixels` [N, 2] (x, y), scaled so that the ray
    parameter of a hit equals its depth (z in the camera frame)."""
    pixels = np.asarray(pixels, dtype=np.float64)
    homog = np.concatenate([pixels, np.ones((len(pixels), 1))], axis=1)
    K_inv = np.linalg.inv(np.asarray(K, np.float64))
    # K^-1 maps (x, y, 1) to a camera-frame direction with z = 1.
    return homog @ (np.asarray(T_wc, np.float64)[:3, :3] @ K_inv).T


def _pixel_grid(width: int, height: int) -> np.ndarray:
    v, u = np.mgrid[0:height, 0:width]
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)


def render_depth(
    scene: Scene, K: np.ndarray, T_wc: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Depth and surface id of every pixel.

    Args:
      K: [3, 3] intrinsics, pixels. T_wc: [4, 4] camera-to-world pose. size: (width, height).

    Returns:
      depth [H, W] float64 metres and surface_id [H, W] int32.
    """
    width, height = size
    pixels = _pixel_grid(width, height)
    centre = np.asarray(T_wc, np.float64)[:3, 3]
    depth = np.empty(len(pixels))
    sid = np.empty(len(pixels), dtype=np.int32)
    for start in range(0, len(pixels), _CHUNK):
        sl = slice(start, start + _CHUNK)
        depth[sl], sid[sl] = cast_rays(scene, centre, pixel_rays(K, T_wc, pixels[sl]))
    return depth.reshape(height, width), sid.reshape(height, width)


# ----------------------------------------------------------------------------------------------
# Shading


def _mirror(index: np.ndarray, n: int) -> np.ndarray:
    index = np.mod(index, 2 * n)
    return np.where(index >= n, 2 * n - 1 - index, index)


def _bilinear(level: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    h, w = level.shape[:2]
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    xa, xb = _mirror(x0, w), _mirror(x0 + 1, w)
    ya, yb = _mirror(y0, h), _mirror(y0 + 1, h)
    top = level[ya, xa] * (1 - fx) + level[ya, xb] * fx
    bottom = level[yb, xa] * (1 - fx) + level[yb, xb] * fx
    return top * (1 - fy) + bottom * fy


def _sample_texture(pyramid: tuple[np.ndarray, ...], x, y, lod) -> np.ndarray:
    """Trilinear mip-mapped sample at texel coordinates (x, y) of level 0 and level of detail."""
    lod = np.clip(lod, 0, len(pyramid) - 1)
    l0 = np.floor(lod).astype(np.int64)
    l1 = np.minimum(l0 + 1, len(pyramid) - 1)
    w1 = (lod - l0)[:, None]
    out = np.zeros((len(x), 3))
    for level_index in np.unique(np.concatenate([l0, l1])):
        scale = 0.5**level_index
        for sel, weight in ((l0 == level_index, 1 - w1), (l1 == level_index, w1)):
            if np.any(sel):
                xs = (x[sel] + 0.5) * scale - 0.5
                ys = (y[sel] + 0.5) * scale - 0.5
                out[sel] += weight[sel] * _bilinear(pyramid[level_index], xs, ys)
    return out


def shade(
    scene: Scene, K: np.ndarray, T_wc: np.ndarray, depth: np.ndarray, surface_id: np.ndarray
) -> np.ndarray:
    """Linear RGB radiance [H, W, 3] (about [0, 1]) of a view from its exact depth and surface
    ids ([H, W] each, from `render_depth`)."""
    height, width = depth.shape
    pixels = _pixel_grid(width, height)
    t_all = depth.ravel()
    sid_all = surface_id.ravel()
    out = np.empty((len(pixels), 3))
    for start in range(0, len(pixels), _CHUNK):
        sl = slice(start, start + _CHUNK)
        out[sl] = _shade_rays(scene, K, T_wc, pixels[sl], t_all[sl], sid_all[sl])
    return out.reshape(height, width, 3)


def _shade_rays(scene: Scene, K, T_wc, pixels, t, sid) -> np.ndarray:
    rays = pixel_rays(K, T_wc, pixels)
    centre = np.asarray(T_wc, np.float64)[:3, 3]
    points = centre + t[:, None] * rays
    normal = scene.normal[sid]
    rel = points - scene.origin[sid]
    s = np.einsum("ij,ij->i", rel, scene.axis_u[sid])
    r = np.einsum("ij,ij->i", rel, scene.axis_v[sid])

    albedo = scene.colour[sid].copy()
    ray_len = np.linalg.norm(rays, axis=1)
    cos_view = np.abs(np.einsum("ij,ij->i", normal, rays)) / ray_len
    focal = float(np.sqrt(K[0, 0] * K[1, 1]))
    tex = scene.texture[sid]
    for tex_index in np.unique(tex[tex >= 0]):
        sel = tex == tex_index
        texel = scene.texel[sid[sel]]
        x = s[sel] / texel + scene.offset[sid[sel], 0]
        y = r[sel] / texel + scene.offset[sid[sel], 1]
        # Texels under one pixel: the footprint grows with distance and obliquity.
        footprint = t[sel] * ray_len[sel] / focal / np.sqrt(np.maximum(cos_view[sel], 0.05))
        # A half-level sharper than the footprint: crisper detail at the price of mild aliasing.
        lod = np.log2(np.maximum(footprint / texel, 1e-6)) - 0.5
        sample = _sample_texture(scene.textures[tex_index], x, y, lod)
        tint = scene.colour[sid[sel]] / scene.colour[sid[sel]].max(1, keepdims=True)
        albedo[sel] = sample * (0.6 + 0.4 * tint)

    # Ambient plus Lambertian point lights with a soft distance fall-off: view-independent, so the
    # same surface point has the same colour in every view (before photometric noise).
    irradiance = np.full(len(t), 0.4)
    for light in scene.lights:
        to_light = light - points
        dist = np.linalg.norm(to_light, axis=1)
        lambert = np.maximum(np.einsum("ij,ij->i", normal, to_light) / dist, 0.0)
        irradiance += 0.9 / len(scene.lights) * lambert / (1 + (dist / 3.0) ** 2)
    return albedo * irradiance[:, None]


def render_view(
    scene: Scene,
    K: np.ndarray,
    T_wc: np.ndarray,
    size: tuple[int, int],
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
) -> View:
    """Renders colour, exact depth and surface ids of one camera.

    Args:
      K: [3, 3] intrinsics, pixels. T_wc: [4, 4] camera-to-world pose. size: (width, height).
      noise: Gaussian pixel noise, 8-bit levels (plus a random gain and offset when > 0).
      rng: generator for the noise (required when noise > 0).
    """
    depth, sid = render_depth(scene, K, T_wc, size)
    return View(image=_to_uint8(shade(scene, K, T_wc, depth, sid), noise, rng), depth=depth,
                surface_id=sid)


def _to_uint8(radiance: np.ndarray, noise: float, rng: np.random.Generator | None) -> np.ndarray:
    levels = radiance * 255.0
    if noise > 0:
        if rng is None:
            raise ValueError("rng: a generator is required when noise > 0")
        levels = levels * rng.uniform(0.85, 1.15) + rng.uniform(-8, 8)
        levels = levels + rng.normal(0.0, noise, levels.shape)
    return np.clip(np.rint(levels), 0, 255).astype(np.uint8)



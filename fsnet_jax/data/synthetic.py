"""Procedural indoor scenes rendered by exact ray casting, with known intrinsics, poses and depth.

A scene is a box room (floor, ceiling, four walls) with a few boxes standing on the floor, each
turned about the vertical. Every pixel's ray is intersected analytically with the room and the
boxes (slab tests), so depth is exact up to float64 rounding and to the precision of the format it
is stored in. Surfaces carry photographs that scikit-image ships or procedural noise textures
(mip-mapped, mirror-tiled) under Lambertian point lights; in some scenes the walls are untextured,
because pairs with few correspondences are what FSNet is for.

World frame: metres, z up, the room spans [0, Lx] x [0, Ly] x [0, Lz]. Cameras follow OpenCV
(x right, y down, z forward); `T_wc` is camera-to-world. Pixel centres are at integer coordinates,
and the depth of pixel (u, v) is its z in the camera frame.

Views are mined pair by pair: a new camera is placed at a baseline from an existing one and aimed at
a surface point that camera sees; it is kept when the relative rotation and the visual overlap (as
`fsnet_jax.data.overlap` defines it, on the depth as it will be stored) fall in the asked ranges.
Everything is drawn from `np.random.SeedSequence([seed, scene_index])`, so a scene does not depend
on how many scenes or workers there are.
"""

from __future__ import annotations

import dataclasses
import functools
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from fsnet_jax.data.overlap import overlap_from_depth
from fsnet_jax.geometry.two_view import rotation_error_deg

# Rays per chunk: bounds the float64 temporaries of one render to a few tens of MB.
_CHUNK = 65536
# Photographs bundled inside the scikit-image wheel (no download needed).
_PHOTOS = (
    "astronaut.png", "coffee.png", "chelsea.png", "rocket.jpg", "ihc.png", "hubble_deep_field.jpg",
    "camera.png", "brick.png", "grass.png", "gravel.png", "moon.png", "coins.png", "text.png",
    "color.png", "motorcycle_left.png",
)
# Factor between the rendered image and the cheap renders used to pre-screen candidate views.
_SCREEN_FACTOR = 4
_FACES_PER_BOX = 6


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """Controls of the generator.

    Attributes:
      image_size: (width, height) in pixels.
      overlap_range: accepted visual overlap of a pair, fraction of view-0 pixels seen by view 1.
      baseline_range: distance between the two camera centres of a pair, metres.
      rotation_range: angle of the relative rotation of a pair, degrees.
      num_boxes: inclusive range of the number of boxes in a room.
      untextured_prob: probability that a scene's walls carry no texture.
      noise: standard deviation of per-pixel Gaussian noise in 8-bit levels; when > 0 each view
        also gets a random gain (+-15 %) and offset (+-8 levels). 0 renders noise-free images.
      focal_range: focal length as a fraction of the image width (0.9 ~ 58 deg horizontal FOV).
      focal_jitter: relative per-view focal change (0: one K per scene, as ScanNet has).
      rel_depth_tol: depth-consistency tolerance of the overlap score (LoFTR uses 0.2).
      max_attempts_per_pair: candidate views tried per wanted pair before the scene gives up.
    """

    image_size: tuple[int, int] = (640, 480)
    overlap_range: tuple[float, float] = (0.1, 0.4)
    baseline_range: tuple[float, float] = (0.2, 1.5)
    rotation_range: tuple[float, float] = (5.0, 50.0)
    num_boxes: tuple[int, int] = (2, 5)
    untextured_prob: float = 0.35
    noise: float = 2.0
    focal_range: tuple[float, float] = (0.8, 1.0)
    focal_jitter: float = 0.0
    rel_depth_tol: float = 0.2
    max_attempts_per_pair: int = 60

    def validate(self) -> None:
        """Raises ValueError naming the field that is out of range."""
        w, h = self.image_size
        if w < 16 or h < 16:
            raise ValueError(f"image_size: expected at least 16x16 pixels, got {w}x{h}")
        for name in ("overlap_range", "baseline_range", "rotation_range", "focal_range"):
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi):
                raise ValueError(f"{name}: expected 0 <= min <= max, got ({lo}, {hi})")
        if self.overlap_range[1] > 1:
            raise ValueError(f"overlap_range: expected values in [0, 1], got {self.overlap_range}")
        if self.rotation_range[1] > 180:
            raise ValueError(f"rotation_range: expected degrees <= 180, got {self.rotation_range}")
        if not 1 <= self.num_boxes[0] <= self.num_boxes[1]:
            raise ValueError(f"num_boxes: expected 1 <= min <= max, got {self.num_boxes}")
        if self.noise < 0:
            raise ValueError(f"noise: expected >= 0, got {self.noise}")
        if not 0 <= self.focal_jitter < 0.5:
            raise ValueError(f"focal_jitter: expected in [0, 0.5), got {self.focal_jitter}")


@dataclasses.dataclass(frozen=True)
class Scene:
    """Geometry and materials of one room; surface s is described by row s of each table.

    Surface ids: 0..5 are the room's x=0, x=Lx, y=0, y=Ly, floor and ceiling; box b owns ids
    6 + 6 b + f with f = 2 * axis + (1 for the face at +half-extent) in the box's own frame
    (f = 4 is its bottom, which rests on the floor and is never seen).

    Attributes:
      room: [3] room extents (Lx, Ly, Lz), metres.
      boxes: [B, 6] (centre x, centre y, half size x, half size y, height, yaw radians).
      origin, axis_u, axis_v, normal: [S, 3] per-surface texture frame and normal facing free
        space (world frame).
      texture: [S] index into `textures`, -1 for a flat colour.
      texel: [S] metres per texel. offset: [S, 2] texels. colour: [S, 3] albedo or tint in [0, 1].
      lights: [L, 3] point-light positions, metres.
      textures: mip pyramids, each a tuple of float32 [h, w, 3] levels in [0, 1].
      untextured_walls: whether the walls carry a flat colour.
    """

    room: np.ndarray
    boxes: np.ndarray
    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    normal: np.ndarray
    texture: np.ndarray
    texel: np.ndarray
    offset: np.ndarray
    colour: np.ndarray
    lights: np.ndarray
    textures: tuple[tuple[np.ndarray, ...], ...]
    untextured_walls: bool


@dataclasses.dataclass(frozen=True)
class View:
    """One rendered view: `image` uint8 RGB [H, W, 3], `depth` float64 metres [H, W] (exact),
    `surface_id` int32 [H, W] (-1 where no surface, which cannot happen inside a closed room)."""

    image: np.ndarray
    depth: np.ndarray
    surface_id: np.ndarray


@dataclasses.dataclass(frozen=True)
class SceneResult:
    """What `generate_scene` produced.

    Attributes:
      index: scene index. K: [V, 3, 3] per-view intrinsics. T_wc: [V, 4, 4] camera-to-world poses.
      pairs: list of (i, j, overlap) with overlap the score of view i against view j on the stored
        depth. attempts: candidate views tried. untextured_walls: the scene's wall material.
    """

    index: int
    K: np.ndarray
    T_wc: np.ndarray
    pairs: list[tuple[int, int, float]]
    attempts: int
    untextured_walls: bool


def scene_rng(seed: int, scene_index: int) -> np.random.Generator:
    """The random generator of scene `scene_index` under run seed `seed`."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(scene_index)]))


# ----------------------------------------------------------------------------------------------
# Textures


def _pyramid(image: np.ndarray) -> tuple[np.ndarray, ...]:
    levels = [np.ascontiguousarray(image, dtype=np.float32)]
    while min(levels[-1].shape[:2]) >= 8:
        levels.append(cv2.pyrDown(levels[-1]))
    return tuple(levels)


@functools.cache
def photo_textures() -> tuple[tuple[np.ndarray, ...], ...]:
    """Mip pyramids of the photographs bundled with scikit-image (RGB float32 in [0, 1])."""
    import skimage

    folder = Path(skimage.__file__).parent / "data"
    pyramids = []
    for name in _PHOTOS:
        raw = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)
        if raw is None:
            raise FileNotFoundError(f"{folder / name}: scikit-image sample photograph is missing")
        scale = 512.0 / max(raw.shape[:2])
        if scale < 1:
            raw = cv2.resize(raw, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        pyramids.append(_pyramid(raw[:, :, ::-1].astype(np.float32) / 255.0))
    return tuple(pyramids)


def _noise_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Band-limited multi-scale noise between two random colours (marble / plaster look)."""
    field = np.zeros((size, size), np.float32)
    for sigma, weight in ((1.0, 0.3), (3.0, 0.5), (9.0, 0.8), (27.0, 1.0)):
        layer = cv2.GaussianBlur(
            rng.standard_normal((size, size)).astype(np.float32), (0, 0), sigma,
            borderType=cv2.BORDER_REFLECT,
        )
        field += weight * layer / (layer.std() + 1e-6)
    field = (field - field.min()) / (field.max() - field.min() + 1e-6)
    c0, c1 = rng.uniform(0.1, 0.95, (2, 3)).astype(np.float32)
    return field[..., None] * c0 + (1 - field[..., None]) * c1


# ----------------------------------------------------------------------------------------------
# Scene construction


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _surface_frames(room: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per-surface (origin, u, v, normal) in the world frame; ids as documented on `Scene`."""
    eye = np.eye(3)
    origins, us, vs, normals = [], [], [], []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for side in (0, 1):
            origins.append(np.zeros(3))
            us.append(eye[others[0]])
            vs.append(eye[others[1]])
            # Room faces look inwards.
            normals.append(eye[axis] if side == 0 else -eye[axis])
    for cx, cy, hx, hy, height, yaw in boxes:
        R = _rot_z(yaw)
        half = np.array([hx, hy, height / 2])
        centre = np.array([cx, cy, height / 2])
        for axis in range(3):
            others = [a for a in range(3) if a != axis]
            for side in (0, 1):
                sign = 1.0 if side else -1.0
                corner = -half.copy()
                corner[axis] = sign * half[axis]
                origins.append(centre + R @ corner)
                us.append(R[:, others[0]])
                vs.append(R[:, others[1]])
                normals.append(sign * R[:, axis])  # box faces look outwards
    return tuple(np.array(x, dtype=np.float64) for x in (origins, us, vs, normals))


def make_scene(rng: np.random.Generator, config: SynthConfig = SynthConfig()) -> Scene:
    """Draws one room with boxes and materials from `rng`.

    `generate_scene` makes its scene as the first draw from `scene_rng(seed, scene_index)`, so
    `make_scene(scene_rng(seed, i), config)` rebuilds the geometry of scene i of a run (what the
    ground-truth tests ray-cast against).
    """
    room = np.array([rng.uniform(4.0, 8.0), rng.uniform(4.0, 8.0), rng.uniform(2.5, 3.2)])
    boxes = []
    n_boxes = int(rng.integers(config.num_boxes[0], config.num_boxes[1] + 1))
    for _ in range(n_boxes):
        hx, hy = rng.uniform(0.2, 0.75, 2)
        height = rng.uniform(0.3, 1.8)
        margin = max(hx, hy) * np.sqrt(2) + 0.05
        cx = rng.uniform(margin, room[0] - margin)
        cy = rng.uniform(margin, room[1] - margin)
        boxes.append([cx, cy, hx, hy, height, rng.uniform(0, np.pi)])
    boxes = np.array(boxes, dtype=np.float64).reshape(-1, 6)
    origin, axis_u, axis_v, normal = _surface_frames(room, boxes)
    n_surf = len(origin)

    photos = photo_textures()
    textures = photos + (_pyramid(_noise_texture(rng)), _pyramid(_noise_texture(rng)))
    texture = rng.integers(0, len(textures), n_surf)
    # One photograph covers 0.6 to 2.5 m of surface.
    widths = np.array([textures[i][0].shape[1] for i in texture], dtype=np.float64)
    texel = rng.uniform(0.6, 2.5, n_surf) / widths
    offset = rng.uniform(0, 512, (n_surf, 2))
    colour = rng.uniform(0.35, 1.0, (n_surf, 3))
    untextured = bool(rng.uniform() < config.untextured_prob)
    flat = np.zeros(n_surf, dtype=bool)
    flat[5] = True  # ceilings are plain
    if untextured:
        flat[:4] = True
        colour[:4] = rng.uniform(0.55, 0.95) * rng.uniform(0.9, 1.0, (4, 3))
    for b in range(len(boxes)):
        if rng.uniform() < 0.15:
            flat[6 + _FACES_PER_BOX * b : 6 + _FACES_PER_BOX * (b + 1)] = True
    texture = np.where(flat, -1, texture)
    n_lights = int(rng.integers(1, 3))
    lights = np.stack(
        [
            rng.uniform(0.25, 0.75, n_lights) * room[0],
            rng.uniform(0.25, 0.75, n_lights) * room[1],
            np.full(n_lights, room[2] - 0.5),
        ],
        axis=1,
    )
    return Scene(
        room=room, boxes=boxes, origin=origin, axis_u=axis_u, axis_v=axis_v, normal=normal,
        texture=texture, texel=texel, offset=offset, colour=colour, lights=lights,
        textures=textures, untextured_walls=untextured,
    )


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


# ----------------------------------------------------------------------------------------------
# Cameras


def look_at(position: np.ndarray, target: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """Camera-to-world [4, 4] pose at `position` looking at `target` (world z up), rolled about
    the optical axis by `roll_deg` degrees."""
    position = np.asarray(position, np.float64)
    forward = np.asarray(target, np.float64) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:  # looking straight up or down
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    a = np.deg2rad(roll_deg)
    right, down = np.cos(a) * right + np.sin(a) * down, -np.sin(a) * right + np.cos(a) * down
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, forward], axis=1)
    T[:3, 3] = position
    return T


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees (`two_view.rotation_error_deg` against identity)."""
    return float(rotation_error_deg(R, np.eye(3)))


def _is_free(scene: Scene, p: np.ndarray, margin: float = 0.3) -> bool:
    if np.any(p < margin) or np.any(p > scene.room - margin):
        return False
    for cx, cy, hx, hy, height, yaw in scene.boxes:
        local = _rot_z(yaw).T @ (p - np.array([cx, cy, 0.0]))
        inside = abs(local[0]) < hx + margin and abs(local[1]) < hy + margin
        if inside and local[2] < height + margin:
            return False
    return True


def _screen_intrinsics(K: np.ndarray, factor: int) -> np.ndarray:
    """Intrinsics of the same camera rendered `factor` times smaller (pixel centres kept)."""
    S = np.array([[1 / factor, 0, 0.5 / factor - 0.5], [0, 1 / factor, 0.5 / factor - 0.5],
                  [0, 0, 1]])
    return S @ K


def _good_view(depth: np.ndarray) -> bool:
    # Reject cameras pressed against a surface: FSNet's pairs are taken at walking distance.
    return bool(np.median(depth) > 0.9 and np.mean(depth < 0.4) < 0.05)


def store_depth(depth: np.ndarray, depth_format: str) -> np.ndarray:
    """The depth a layout writes, as float32 metres exactly as `load_depth` will read it back.

    depth_format: 'mm' (uint16 millimetres, ScanNet PNG) or 'float32' (HDF5 / .npy metres).
    """
    if depth_format == "mm":
        mm = np.clip(np.rint(depth * 1000.0), 0, 65535).astype(np.uint16)
        return mm.astype(np.float32) / np.float32(1000.0)
    if depth_format == "float32":
        return depth.astype(np.float32)
    raise ValueError(f"depth_format: expected 'mm' or 'float32', got {depth_format!r}")


def generate_scene(
    scene_index: int,
    pairs_per_scene: int,
    config: SynthConfig = SynthConfig(),
    seed: int = 0,
    depth_format: str = "mm",
    on_view: Callable[[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None] | None = None,
) -> SceneResult:
    """Mines `pairs_per_scene` pairs in one procedural scene and renders their views.

    Args:
      scene_index: index of the scene; with `seed` it fixes everything (see `scene_rng`).
      pairs_per_scene: pairs wanted; fewer come back when `config.max_attempts_per_pair` candidate
        views per pair did not produce them.
      depth_format: how the layout stores depth ('mm' or 'float32'); overlap scores are computed
        on that stored depth so that they equal what a reader recomputes.
      on_view: called as on_view(view_index, K [3,3], T_wc [4,4], image uint8 [H,W,3],
        stored depth float32 [H,W]) as soon as a view is kept, so that views are written and
        dropped one by one instead of held.

    Returns:
      SceneResult with every kept view's K and pose and the pairs with their overlap scores.
    """
    config.validate()
    rng = scene_rng(seed, scene_index)
    scene = make_scene(rng, config)
    width, height = config.image_size
    screen_size = (max(width // _SCREEN_FACTOR, 4), max(height // _SCREEN_FACTOR, 4))
    factor = width / screen_size[0]
    base_focal = rng.uniform(*config.focal_range) * width
    principal = np.array([(width - 1) / 2, (height - 1) / 2]) + rng.uniform(-0.01, 0.01, 2) * width

    def new_K() -> np.ndarray:
        f = base_focal * (1 + rng.uniform(-config.focal_jitter, config.focal_jitter))
        return np.array([[f, 0, principal[0]], [0, f, principal[1]], [0, 0, 1.0]])

    def random_position() -> np.ndarray:
        return np.array([rng.uniform(0, scene.room[0]), rng.uniform(0, scene.room[1]),
                         rng.uniform(1.0, 1.9)])

    Ks: list[np.ndarray] = []
    poses: list[np.ndarray] = []
    screens: list[np.ndarray] = []  # cheap depth of every kept view, for aiming and screening
    # Full-size stored depth of recent views; older ones are re-rendered (bit-identical) when
    # they anchor a pair again, so memory does not grow with the number of views.
    full_cache: OrderedDict[int, np.ndarray] = OrderedDict()

    def cache_put(i: int, depth: np.ndarray) -> None:
        full_cache[i] = depth
        full_cache.move_to_end(i)
        if len(full_cache) > 8:
            full_cache.popitem(last=False)

    def full_depth(i: int) -> np.ndarray:
        if i not in full_cache:
            rendered = render_depth(scene, Ks[i], poses[i], (width, height))[0]
            cache_put(i, store_depth(rendered, depth_format))
        full_cache.move_to_end(i)
        return full_cache[i]

    def keep(K: np.ndarray, T_wc: np.ndarray, screen: np.ndarray, depth=None, sid=None) -> None:
        if depth is None:
            depth, sid = render_depth(scene, K, T_wc, (width, height))
        index = len(poses)
        Ks.append(K)
        poses.append(T_wc)
        screens.append(screen)
        stored = store_depth(depth, depth_format)
        cache_put(index, stored)
        if on_view is not None:
            view_rng = np.random.default_rng(
                np.random.SeedSequence([int(seed), int(scene_index), index, 1])
            )
            image = _to_uint8(shade(scene, K, T_wc, depth, sid), config.noise, view_rng)
            on_view(index, K, T_wc, image, stored)

    attempts = 0
    max_attempts = max(1, pairs_per_scene) * config.max_attempts_per_pair
    # First camera: anywhere free, aimed at a random point on a wall or box.
    while not poses and attempts < max_attempts:
        attempts += 1
        p = random_position()
        if not _is_free(scene, p):
            continue
        target = np.array([rng.uniform(0, scene.room[0]), rng.uniform(0, scene.room[1]),
                           rng.uniform(0.3, 2.0)])
        if np.linalg.norm(target - p) < 1.0:
            continue
        K = new_K()
        T_wc = look_at(p, target, rng.normal(0, 3))
        screen = render_depth(scene, _screen_intrinsics(K, factor), T_wc, screen_size)[0]
        if _good_view(screen):
            keep(K, T_wc, screen)

    pairs: list[tuple[int, int, float]] = []
    lo, hi = config.overlap_range
    while poses and len(pairs) < pairs_per_scene and attempts < max_attempts:
        attempts += 1
        anchor = int(rng.integers(len(poses)))
        direction = rng.normal(size=3) * np.array([1.0, 1.0, 0.3])
        direction /= np.linalg.norm(direction)
        p = poses[anchor][:3, 3] + rng.uniform(*config.baseline_range) * direction
        if not _is_free(scene, p) or not 0.6 < p[2] < 2.2:
            continue
        # Aim at what the anchor sees at a random pixel, so that the pair shares some surface.
        screen0 = screens[anchor]
        v, u = rng.integers(0, screen0.shape[0]), rng.integers(0, screen0.shape[1])
        K0s = _screen_intrinsics(Ks[anchor], factor)
        ray = pixel_rays(K0s, poses[anchor], np.array([[u, v]], np.float64))[0]
        target = poses[anchor][:3, 3] + screen0[v, u] * ray
        # Plain ceilings make poor pairs; indoor cameras mostly look around, not up.
        if np.linalg.norm(target - p) < 0.8 or target[2] > scene.room[2] - 0.4:
            continue
        K = new_K()
        T_wc = look_at(p, target, rng.normal(0, 4))
        T_0to1 = np.linalg.inv(T_wc) @ poses[anchor]
        angle = rotation_angle_deg(T_0to1[:3, :3])
        if not config.rotation_range[0] <= angle <= config.rotation_range[1]:
            continue
        Ks_new = _screen_intrinsics(K, factor)
        screen = render_depth(scene, Ks_new, T_wc, screen_size)[0]
        if not _good_view(screen):
            continue
        rough = overlap_from_depth(screen0, screen, K0s, Ks_new, T_0to1, step=1,
                                   rel_depth_tol=config.rel_depth_tol)
        if not lo - 0.03 <= rough <= hi + 0.03:
            continue
        depth, sid = render_depth(scene, K, T_wc, (width, height))
        score = overlap_from_depth(full_depth(anchor), store_depth(depth, depth_format),
                                   Ks[anchor], K, T_0to1, step=1,
                                   rel_depth_tol=config.rel_depth_tol)
        if not lo <= score <= hi:
            continue
        keep(K, T_wc, screen, depth, sid)
        pairs.append((anchor, len(poses) - 1, float(score)))

    return SceneResult(
        index=int(scene_index),
        K=np.array(Ks).reshape(-1, 3, 3),
        T_wc=np.array(poses).reshape(-1, 4, 4),
        pairs=pairs,
        attempts=attempts,
        untextured_walls=scene.untextured_walls,
    )

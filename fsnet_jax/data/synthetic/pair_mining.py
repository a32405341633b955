"""Cameras and pair mining: views placed at a baseline from an existing one, kept when the relative
rotation and the visual overlap fall in range; `generate_scene` makes one scene's views and pairs
(see `fsnet_jax.data.synthetic`)."""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from fsnet_jax.data.overlap import overlap_from_depth
from fsnet_jax.data.synthetic.rendering import _to_uint8, pixel_rays, render_depth, shade
from fsnet_jax.data.synthetic.scene import (
    Scene,
    SceneResult,
    SynthConfig,
    _rot_z,
    make_scene,
    scene_rng,
)
from fsnet_jax.geometry.two_view import rotation_error_deg

# Factor between the rendered image and the cheap renders used to pre-screen candidate views.
_SCREEN_FACTOR = 4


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


class _SceneViews:
    """The kept views of one scene while its pairs are mined: intrinsics, poses, the cheap
    screening depth of each, and the full-size stored depth of the most recent ones (older
    ones are re-rendered, bit-identical, when they anchor a pair again, so memory does not
    grow with the number of views)."""

    _CACHED_DEPTHS = 8

    def __init__(self, scene: Scene, config: SynthConfig, seed: int, scene_index: int,
                 depth_format: str, on_view: Callable | None):
        self.scene, self.config, self.depth_format, self.on_view = (scene, config, depth_format,
                                                                     on_view)
        self.seed, self.scene_index = int(seed), int(scene_index)
        self.size = tuple(config.image_size)
        self.Ks: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []
        self.screens: list[np.ndarray] = []
        self._full: OrderedDict[int, np.ndarray] = OrderedDict()

    def _cache(self, i: int, depth: np.ndarray) -> None:
        self._full[i] = depth
        self._full.move_to_end(i)
        if len(self._full) > self._CACHED_DEPTHS:
            self._full.popitem(last=False)

    def full_depth(self, i: int) -> np.ndarray:
        """[H, W] float32 stored depth of kept view i, metres."""
        if i not in self._full:
            rendered = render_depth(self.scene, self.Ks[i], self.poses[i], self.size)[0]
            self._cache(i, store_depth(rendered, self.depth_format))
        self._full.move_to_end(i)
        return self._full[i]

    def keep(self, K: np.ndarray, T_wc: np.ndarray, screen: np.ndarray,
             depth: np.ndarray | None = None, surface: np.ndarray | None = None) -> None:
        """Adds a view (full-size depth and surface ids rendered here unless given) and hands
        its shaded image to `on_view`."""
        if depth is None:
            depth, surface = render_depth(self.scene, K, T_wc, self.size)
        index = len(self.poses)
        self.Ks.append(K)
        self.poses.append(T_wc)
        self.screens.append(screen)
        stored = store_depth(depth, self.depth_format)
        self._cache(index, stored)
        if self.on_view is not None:
            view_rng = np.random.default_rng(
                np.random.SeedSequence([self.seed, self.scene_index, index, 1]))
            image = _to_uint8(shade(self.scene, K, T_wc, depth, surface), self.config.noise,
                              view_rng)
            self.on_view(index, K, T_wc, image, stored)


@dataclasses.dataclass(frozen=True)
class _Cameras:
    """How one scene draws its cameras: a base focal length and principal point (pixels),
    jittered per view by `config.focal_jitter`, and the cheap screening renders' size."""

    base_focal: float
    principal: np.ndarray
    jitter: float
    screen_size: tuple[int, int]
    factor: float

    @staticmethod
    def draw(rng: np.random.Generator, config: SynthConfig) -> _Cameras:
        width, height = config.image_size
        screen_size = (max(width // _SCREEN_FACTOR, 4), max(height // _SCREEN_FACTOR, 4))
        base_focal = rng.uniform(*config.focal_range) * width
        principal = (np.array([(width - 1) / 2, (height - 1) / 2])
                     + rng.uniform(-0.01, 0.01, 2) * width)
        return _Cameras(base_focal, principal, config.focal_jitter, screen_size,
                        width / screen_size[0])

    def new_K(self, rng: np.random.Generator) -> np.ndarray:
        """[3, 3] intrinsics of a new view."""
        f = self.base_focal * (1 + rng.uniform(-self.jitter, self.jitter))
        return np.array([[f, 0, self.principal[0]], [0, f, self.principal[1]], [0, 0, 1.0]])

    def screen(self, scene: Scene, K: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
        """Cheap [h, w] depth render of a candidate view, for aiming and screening."""
        return render_depth(scene, _screen_intrinsics(K, self.factor), T_wc, self.screen_size)[0]


def _try_first_view(rng: np.random.Generator, views: _SceneViews, cameras: _Cameras) -> None:
    """One attempt at the first camera: anywhere free, aimed at a random point on a wall or
    box; kept when its view is good."""
    scene = views.scene
    p = np.array([rng.uniform(0, scene.room[0]), rng.uniform(0, scene.room[1]),
                  rng.uniform(1.0, 1.9)])
    if not _is_free(scene, p):
        return
    target = np.array([rng.uniform(0, scene.room[0]), rng.uniform(0, scene.room[1]),
                       rng.uniform(0.3, 2.0)])
    if np.linalg.norm(target - p) < 1.0:
        return
    K = cameras.new_K(rng)
    T_wc = look_at(p, target, rng.normal(0, 3))
    screen = cameras.screen(scene, K, T_wc)
    if _good_view(screen):
        views.keep(K, T_wc, screen)


def _try_pair(rng: np.random.Generator, views: _SceneViews, cameras: _Cameras
              ) -> tuple[int, int, float] | None:
    """One attempt at a pair: a new view at a baseline from a random kept one, aimed at what
    that one sees; kept (and returned as (anchor, new, overlap)) when its relative rotation
    and overlap are in range."""
    scene, config = views.scene, views.config
    anchor = int(rng.integers(len(views.poses)))
    direction = rng.normal(size=3) * np.array([1.0, 1.0, 0.3])
    direction /= np.linalg.norm(direction)
    p = views.poses[anchor][:3, 3] + rng.uniform(*config.baseline_range) * direction
    if not _is_free(scene, p) or not 0.6 < p[2] < 2.2:
        return None
    # Aim at what the anchor sees at a random pixel, so that the pair shares some surface.
    screen0 = views.screens[anchor]
    v, u = rng.integers(0, screen0.shape[0]), rng.integers(0, screen0.shape[1])
    K0s = _screen_intrinsics(views.Ks[anchor], cameras.factor)
    ray = pixel_rays(K0s, views.poses[anchor], np.array([[u, v]], np.float64))[0]
    target = views.poses[anchor][:3, 3] + screen0[v, u] * ray
    # Plain ceilings make poor pairs; indoor cameras mostly look around, not up.
    if np.linalg.norm(target - p) < 0.8 or target[2] > scene.room[2] - 0.4:
        return None
    K = cameras.new_K(rng)
    T_wc = look_at(p, target, rng.normal(0, 4))
    T_0to1 = np.linalg.inv(T_wc) @ views.poses[anchor]
    angle = rotation_angle_deg(T_0to1[:3, :3])
    if not config.rotation_range[0] <= angle <= config.rotation_range[1]:
        return None
    screen = cameras.screen(scene, K, T_wc)
    if not _good_view(screen):
        return None
    lo, hi = config.overlap_range
    rough = overlap_from_depth(screen0, screen, K0s, _screen_intrinsics(K, cameras.factor),
                               T_0to1, step=1, rel_depth_tol=config.rel_depth_tol)
    if not lo - 0.03 <= rough <= hi + 0.03:
        return None
    depth, surface = render_depth(scene, K, T_wc, views.size)
    score = overlap_from_depth(views.full_depth(anchor), store_depth(depth, views.depth_format),
                               views.Ks[anchor], K, T_0to1, step=1,
                               rel_depth_tol=config.rel_depth_tol)
    if not lo <= score <= hi:
        return None
    views.keep(K, T_wc, screen, depth, surface)
    return anchor, len(views.poses) - 1, float(score)


def generate_scene(
    scene_index: int,
    pairs_per_scene: int,
    config: SynthConfig = SynthConfig(),  # noqa: B008 - frozen, so a shared default is safe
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
    cameras = _Cameras.draw(rng, config)
    views = _SceneViews(scene, config, seed, scene_index, depth_format, on_view)
    attempts = 0
    max_attempts = max(1, pairs_per_scene) * config.max_attempts_per_pair
    while not views.poses and attempts < max_attempts:
        attempts += 1
        _try_first_view(rng, views, cameras)
    pairs: list[tuple[int, int, float]] = []
    while views.poses and len(pairs) < pairs_per_scene and attempts < max_attempts:
        attempts += 1
        pair = _try_pair(rng, views, cameras)
        if pair is not None:
            pairs.append(pair)
    return SceneResult(
        index=int(scene_index),
        K=np.array(views.Ks).reshape(-1, 3, 3),
        T_wc=np.array(views.poses).reshape(-1, 4, 4),
        pairs=pairs,
        attempts=attempts,
        untextured_walls=scene.untextured_walls,
    )

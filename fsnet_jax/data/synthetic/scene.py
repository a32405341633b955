"""Synthetic scenes: their configuration, the result types, textures and the procedural
construction of a box room with boxes (see `fsnet_jax.data.synthetic`)."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import cv2
import numpy as np

# Photographs bundled inside the scikit-image wheel (no download needed).
_PHOTOS = (
    "astronaut.png", "coffee.png", "chelsea.png", "rocket.jpg", "ihc.png", "hubble_deep_field.jpg",
    "camera.png", "brick.png", "grass.png", "gravel.png", "moon.png", "coins.png", "text.png",
    "color.png", "motorcycle_left.png",
)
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



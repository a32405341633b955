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

The package is split by job: `scene` (configuration, result types, textures, scene
construction), `rendering` (ray casting, shading, depth and image of a view) and `pair_mining`
(cameras, pair mining, `generate_scene`).
"""

from fsnet_jax.data.synthetic.pair_mining import (
    generate_scene,
    look_at,
    rotation_angle_deg,
    store_depth,
)
from fsnet_jax.data.synthetic.rendering import (
    cast_rays,
    pixel_rays,
    render_depth,
    render_view,
    shade,
)
from fsnet_jax.data.synthetic.scene import (
    Scene,
    SceneResult,
    SynthConfig,
    View,
    make_scene,
    photo_textures,
    scene_rng,
)

__all__ = [
    "Scene", "SceneResult", "SynthConfig", "View", "cast_rays", "generate_scene", "look_at",
    "make_scene", "photo_textures", "pixel_rays", "render_depth", "render_view",
    "rotation_angle_deg", "scene_rng", "shade", "store_depth",
]

"""The synthetic generator: exact ground truth through the written files, controls, determinism."""

import json

import numpy as np
import pytest

from fsnet_jax.data import layouts, readers, synthetic
from fsnet_jax.data.pair import load_depth
from fsnet_jax.geometry.dense_correspondences import dense_correspondences
from fsnet_jax.preprocessing import read_image

SIZE = (160, 120)
CONFIG = synthetic.SynthConfig(image_size=SIZE)
SEED = 11


def _world_points_of(K, T_wc, pixels, depth_values):
    rays = synthetic.pixel_rays(K, T_wc, pixels)
    return T_wc[:3, 3] + depth_values[:, None] * rays


def _check_ground_truth(record, scene, pose0, pose1, tol_m, depth_format):
    """Checks the written files against the scene: each stored depth map is what the written K and
    pose see, and every view-0 pixel with depth, warped into view 1 with the written K and pose,
    lands where view 1 (ray-cast at the landing point) sees the same surface point."""
    depth0 = load_depth(record.depth0_path)
    depth1 = load_depth(record.depth1_path)
    for depth, K, pose in ((depth0, record.K0, pose0), (depth1, record.K1, pose1)):
        rendered = synthetic.render_depth(scene, K, pose, (depth.shape[1], depth.shape[0]))[0]
        stored = synthetic.store_depth(rendered, depth_format)
        assert np.mean(stored == depth) > 0.999, record.name
    kpts0, kpts1 = dense_correspondences(depth0, record.K0, record.K1, record.T_0to1,
                                         depth1=depth1, step=1)
    assert len(kpts0) > 0.05 * depth0.size
    z0 = depth0[kpts0[:, 1].astype(int), kpts0[:, 0].astype(int)]
    X0 = _world_points_of(record.K0, pose0, kpts0, z0)
    rays1 = synthetic.pixel_rays(record.K1, pose1, kpts1)
    t1, sid1 = synthetic.cast_rays(scene, pose1[:3, 3], rays1)
    X1 = pose1[:3, 3] + t1[:, None] * rays1
    err = np.linalg.norm(X1 - X0, axis=1)
    # Surface ids of view 0, from an independent render at the pixel centres.
    _, sid0 = synthetic.cast_rays(scene, pose0[:3, 3], synthetic.pixel_rays(record.K0, pose0,
                                                                            kpts0))
    # The warped depth in camera 1 equals the depth view 1 sees at the landing point.
    X0_in_1 = (record.T_0to1[:3, :3] @ ((X0 - pose0[:3, 3]) @ pose0[:3, :3]).T).T \
        + record.T_0to1[:3, 3]
    depth_err = np.abs(X0_in_1[:, 2] - t1)
    good = err < tol_m
    # Only points within the storage precision of an occluding edge may fail: a tiny fraction.
    assert good.mean() > 0.995, (record.name, np.sort(err)[-10:])
    assert np.median(err) < tol_m / 4
    assert np.mean(depth_err < tol_m) > 0.995
    assert np.mean(sid0 == sid1) > 0.99


@pytest.fixture(scope="module")
def scannet_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth_scannet")
    summary = layouts.write_synthetic(root, "scannet", 2, 3, CONFIG, seed=SEED, workers=2,
                                      progress=False)
    assert summary["pairs"] == 6 and summary["scenes_short"] == []
    return root


def test_scannet_ground_truth_is_exact(scannet_root):
    records = readers.read_scannet(scannet_root)
    assert len(records) == 6
    for record in records:
        scene_dir, stems = record.name.split("/")
        s0, s1 = stems.split("_")
        index = int(scene_dir[5:9])
        scene = synthetic.make_scene(synthetic.scene_rng(SEED, index), CONFIG)
        pose0 = np.loadtxt(scannet_root / scene_dir / "pose" / f"{s0}.txt")
        pose1 = np.loadtxt(scannet_root / scene_dir / "pose" / f"{s1}.txt")
        # Millimetre depth: the back-projected point is off by <= 0.5 mm along its ray.
        _check_ground_truth(record, scene, pose0, pose1, tol_m=3e-3, depth_format="mm")


def test_megadepth_ground_truth_is_exact_with_different_intrinsics(tmp_path):
    config = synthetic.SynthConfig(image_size=SIZE, focal_jitter=0.15, noise=0.0)
    layouts.write_synthetic(tmp_path, "megadepth", 1, 2, config, seed=SEED, progress=False)
    records = readers.read_megadepth(tmp_path, tmp_path / "scene_info")
    info = np.load(tmp_path / "scene_info" / "0000.npz", allow_pickle=True)
    scene = synthetic.make_scene(synthetic.scene_rng(SEED, 0), config)
    assert len(records) == 2
    for record in records:
        i, j = (int(x) for x in record.name.split("/")[1].split("_"))
        assert not np.allclose(record.K0, record.K1)
        pose0, pose1 = np.linalg.inv(info["poses"][i]), np.linalg.inv(info["poses"][j])
        # float32 depth: micrometre agreement.
        _check_ground_truth(record, scene, pose0, pose1, tol_m=1e-4,
                            depth_format="float32")


def test_controls_are_respected(scannet_root):
    for record in readers.read_scannet(scannet_root):
        lo, hi = CONFIG.overlap_range
        assert lo <= record.overlap <= hi
        R, t = record.T_0to1[:3, :3], record.T_0to1[:3, 3]
        assert CONFIG.rotation_range[0] <= synthetic.rotation_angle_deg(R) <= \
            CONFIG.rotation_range[1]
        # |t| is the distance between the camera centres.
        assert CONFIG.baseline_range[0] - 1e-9 <= np.linalg.norm(t) <= \
            CONFIG.baseline_range[1] + 1e-9
        assert read_image(record.image0_path).shape == (SIZE[1], SIZE[0], 3)
    info = json.loads((scannet_root / "synth_config.json").read_text())
    assert info["seed"] == SEED and info["config"]["image_size"] == list(SIZE)


def test_same_seed_same_files_any_worker_count(scannet_root, tmp_path):
    layouts.write_synthetic(tmp_path, "scannet", 2, 3, CONFIG, seed=SEED, workers=1,
                            progress=False)
    produced = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    expected = sorted(p.relative_to(scannet_root) for p in scannet_root.rglob("*") if p.is_file())
    assert produced == expected
    for rel in produced:
        if rel.suffix in (".jpg", ".png", ".txt"):
            assert (tmp_path / rel).read_bytes() == (scannet_root / rel).read_bytes(), rel
        elif rel.suffix == ".npz":
            a, b = np.load(tmp_path / rel), np.load(scannet_root / rel)
            assert sorted(a.files) == sorted(b.files)
            for key in a.files:
                np.testing.assert_array_equal(a[key], b[key])


def test_different_seed_different_scene():
    a = synthetic.make_scene(synthetic.scene_rng(0, 0), CONFIG)
    b = synthetic.make_scene(synthetic.scene_rng(1, 0), CONFIG)
    c = synthetic.make_scene(synthetic.scene_rng(0, 0), CONFIG)
    assert not np.allclose(a.room, b.room)
    np.testing.assert_array_equal(a.boxes, c.boxes)


def test_ray_casting_against_a_hand_built_room():
    # An empty 4 x 6 x 3 m room plus one box, all geometry by hand.
    scene = synthetic.make_scene(np.random.default_rng(0), CONFIG)
    scene = synthetic.Scene(**{**scene.__dict__, "room": np.array([4.0, 6.0, 3.0]),
                               "boxes": np.array([[2.0, 4.0, 0.5, 0.25, 1.0, 0.0]])})
    o = np.array([2.0, 1.0, 0.5])
    dirs = np.array([
        [0.0, 1.0, 0.0],   # towards the box at y = 4 - 0.25 = 3.75 (its y- face, f = 2)
        [1.0, 0.0, 0.0],   # wall x = 4
        [0.0, 0.0, -2.0],  # floor, at t = 0.25 since the direction has length 2
        [0.0, 1.0, 1.0],   # rising past the box to the ceiling: z = 3 at t = 2.5 (y = 3.5)
        [0.0, -1.0, 0.0],  # wall y = 0
        [0.0, 1.0, 0.4],   # over the box top (z = 1.5 at y = 3.5) to the wall y = 6
    ])
    t, sid = synthetic.cast_rays(scene, o, dirs)
    np.testing.assert_allclose(t, [2.75, 2.0, 0.25, 2.5, 1.0, 5.0])
    np.testing.assert_array_equal(sid, [6 + 2, 1, 4, 5, 2, 3])
    # Looking down onto the top face (f = 5) from above the box.
    t, sid = synthetic.cast_rays(scene, np.array([2.0, 4.0, 2.0]), np.array([[0.0, 0.0, -1.0]]))
    assert t[0] == pytest.approx(1.0) and sid[0] == 6 + 5
    # Same box turned by 90 degrees: its x half-size now spans world y, so y- is at 3.5.
    turned = synthetic.Scene(**{**scene.__dict__,
                                "boxes": np.array([[2.0, 4.0, 0.5, 0.25, 1.0, np.pi / 2]])})
    t, sid = synthetic.cast_rays(turned, o, dirs[:1])
    np.testing.assert_allclose(t, [2.5])
    assert sid[0] in (6 + 0, 6 + 1)


def test_render_depth_is_z_depth_and_noise_is_optional():
    rng = synthetic.scene_rng(5, 0)
    scene = synthetic.make_scene(rng, CONFIG)
    K = np.array([[120.0, 0, 79.5], [0, 120.0, 59.5], [0, 0, 1]])
    T = synthetic.look_at(scene.room / 2 + [0, 0, -0.2], scene.room * [1.0, 0.5, 0.4])
    depth, sid = synthetic.render_depth(scene, K, T, SIZE)
    assert depth.shape == (SIZE[1], SIZE[0]) and np.all(np.isfinite(depth)) and sid.min() >= 0
    # The principal ray hits the wall x = Lx straight on: depth = distance along the axis.
    centre = synthetic.cast_rays(scene, T[:3, 3], T[:3, 2][None])[0][0]
    assert depth[60, 80] == pytest.approx(centre, rel=0.05)
    clean = synthetic.render_view(scene, K, T, SIZE)
    noisy = synthetic.render_view(scene, K, T, SIZE, noise=3.0, rng=np.random.default_rng(0))
    assert clean.image.dtype == np.uint8 and clean.image.shape == (SIZE[1], SIZE[0], 3)
    assert np.abs(clean.image.astype(int) - noisy.image).mean() > 1.0
    np.testing.assert_array_equal(clean.depth, noisy.depth)
    with pytest.raises(ValueError, match="rng"):
        synthetic.render_view(scene, K, T, SIZE, noise=1.0)


def test_untextured_walls_are_flat():
    config = synthetic.SynthConfig(image_size=SIZE, untextured_prob=1.0)
    scene = synthetic.make_scene(synthetic.scene_rng(0, 0), config)
    # Walls and ceiling plain; the floor keeps a texture.
    assert scene.untextured_walls and np.all(scene.texture[[0, 1, 2, 3, 5]] == -1)
    assert scene.texture[4] >= 0
    textured = synthetic.make_scene(synthetic.scene_rng(0, 0),
                                    synthetic.SynthConfig(untextured_prob=0.0))
    assert np.all(textured.texture[:5] >= 0)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="overlap_range"):
        synthetic.SynthConfig(overlap_range=(0.5, 0.2)).validate()
    with pytest.raises(ValueError, match="image_size"):
        synthetic.SynthConfig(image_size=(8, 8)).validate()
    with pytest.raises(ValueError, match="focal_jitter"):
        layouts.write_synthetic("/nonexistent", "scannet", 1, 1,
                                synthetic.SynthConfig(focal_jitter=0.1))


def _cli(argv):
    from fsnet_jax.cli import build_parser

    args = build_parser().parse_args(argv)
    return args.func(args)


def test_cli_writes_the_pairs_layout(tmp_path, capsys):
    rc = _cli(["synth", "--out", str(tmp_path), "--layout", "pairs", "--scenes", "1",
               "--pairs-per-scene", "2", "--size", "96", "72", "--seed", "2", "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["pairs"] == 2
    lines = (tmp_path / "pairs_with_gt.txt").read_text().splitlines()
    assert len(lines) == 2 and len(lines[0].split()) == 38
    assert (tmp_path / "images" / lines[0].split()[0]).is_file()
    from fsnet_jax.errors import InputError

    with pytest.raises(InputError, match="--focal-jitter"):
        _cli(["synth", "--out", str(tmp_path), "--layout", "scannet", "--scenes", "1",
              "--pairs-per-scene", "1", "--focal-jitter", "0.1"])
    with pytest.raises(InputError, match="overlap_range"):
        _cli(["synth", "--out", str(tmp_path), "--layout", "pairs", "--scenes", "1",
              "--pairs-per-scene", "1", "--overlap", "0.5", "0.1"])
    with pytest.raises(InputError, match="not empty"):
        _cli(["synth", "--out", str(tmp_path), "--layout", "pairs", "--scenes", "1",
              "--pairs-per-scene", "1"])


def test_scene_that_cannot_meet_the_ranges_is_reported_short(tmp_path):
    # Near-total overlap with at least 5 degrees of rotation and 0.2 m of baseline is not found
    # within a small attempt budget: the scene is reported, not looped on forever.
    config = synthetic.SynthConfig(image_size=(64, 48), overlap_range=(0.995, 1.0),
                                   max_attempts_per_pair=5)
    summary = layouts.write_synthetic(tmp_path, "scannet", 1, 2, config, progress=False)
    assert summary["scenes_short"] == [0] and summary["pairs"] < 2

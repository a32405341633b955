"""Readers: handcrafted tiny files per format (so a generator bug cannot hide a reader bug), the
files the synthetic generator writes in each layout, and the image / depth loaders."""

import numpy as np
import pytest

from fsnet_jax.atomic_io import write_image, write_npz
from fsnet_jax.data import layouts, readers
from fsnet_jax.data.overlap import pair_overlap
from fsnet_jax.data.pair import PairRecord, load_depth, relative_pose
from fsnet_jax.data.synthetic import SynthConfig
from fsnet_jax.errors import InputError
from fsnet_jax.preprocessing import read_image

K_A = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
K_B = np.array([[600.0, 0.0, 300.0], [0.0, 600.0, 200.0], [0.0, 0.0, 1.0]])


def _rot_z(deg):
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def _pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


# ---------------------------------------------------------------------------------------------
# pairs_with_gt.txt


def _pairs_line(name0, name1, rot0, rot1, K0, K1, T):
    nums = np.concatenate([K0.ravel(), K1.ravel(), T.ravel()])
    return " ".join([name0, name1, str(rot0), str(rot1)] + [repr(float(x)) for x in nums])


def test_pairs_file_handcrafted(tmp_path):
    T = _pose(_rot_z(10), [0.1, -0.2, 0.3])
    text = "\n".join([
        "# comment line",
        _pairs_line("sceneA/1.jpg", "sceneA/2.jpg", 0, 1, K_A, K_B, T),
        "",
        _pairs_line("x/a.png", "y/b.png", 2, 3, K_B, K_A, np.eye(4)),
        _pairs_line("sceneA/1.jpg", "sceneA/2.jpg", 0, 0, K_A, K_A, np.eye(4)),
    ])
    (tmp_path / "pairs.txt").write_text(text + "\n")
    recs = readers.read_pairs_file(tmp_path / "pairs.txt", tmp_path / "imgs", tmp_path / "dep")
    assert [r.name for r in recs] == ["sceneA/1_2", "x-a__y-b", "sceneA/1_2~5"]
    r = recs[0]
    np.testing.assert_array_equal(r.K0, K_A)
    np.testing.assert_array_equal(r.K1, K_B)
    np.testing.assert_array_equal(r.T_0to1, T)
    assert (r.rot0, r.rot1) == (0, 1) and (recs[1].rot0, recs[1].rot1) == (2, 3)
    assert r.image0_path == str(tmp_path / "imgs" / "sceneA" / "1.jpg")
    assert r.depth1_path == str(tmp_path / "dep" / "sceneA" / "2.png")
    assert r.overlap is None and r.problem() is None
    assert readers.read_pairs_file(tmp_path / "pairs.txt", tmp_path)[0].depth0_path is None


@pytest.mark.parametrize(
    "line, message",
    [
        ("a.jpg b.jpg 0 0 1 2 3", "expected 38 fields"),
        (_pairs_line("a", "b", 0, 0, K_A, K_A, np.eye(4)).replace(" 1.0 ", " one ", 1),
         "not a number"),
        (_pairs_line("a", "b", 0, 4, K_A, K_A, np.eye(4)), "quarter turns"),
    ],
)
def test_pairs_file_malformed_line_names_file_and_line(tmp_path, line, message):
    good = _pairs_line("a.jpg", "b.jpg", 0, 0, K_A, K_A, np.eye(4))
    path = tmp_path / "pairs.txt"
    path.write_text(good + "\n# c\n" + line + "\n")
    with pytest.raises(InputError, match=rf"pairs.txt:3: .*{message}"):
        readers.read_pairs_file(path, tmp_path)
    with pytest.raises(InputError, match="not found"):
        readers.read_pairs_file(tmp_path / "missing.txt", tmp_path)


# ---------------------------------------------------------------------------------------------
# ScanNet (LoFTR layout)


def _write_scannet_scene(root, scene, poses):
    for stem, P in poses.items():
        (root / scene / "pose").mkdir(parents=True, exist_ok=True)
        np.savetxt(root / scene / "pose" / f"{stem}.txt", P)


def test_scannet_handcrafted(tmp_path):
    # Camera 10 at the origin; camera 20 one metre along world x, turned 30 deg about z.
    P10 = np.eye(4)
    P20 = _pose(_rot_z(30), [1.0, 0.0, 0.0])  # camera-to-world
    P30 = np.full((4, 4), -np.inf)  # ScanNet marks lost tracking with -inf poses
    _write_scannet_scene(tmp_path, "scene0005_01", {10: P10, 20: P20, 30: P30})
    (tmp_path / "scene0005_01" / "pose" / "40.txt").write_text("1 2 3\n")
    write_npz(tmp_path / "intrinsics.npz", scene0005_01=K_A.ravel(), scene0006_00=K_B)
    write_npz(tmp_path / "index" / "scene0005_01.npz",
              name=np.array([[5, 1, 10, 20], [5, 1, 20, 30], [5, 1, 10, 40], [5, 1, 10, 99]]),
              score=np.array([0.3, 0.5, 0.2, 0.1]))
    write_npz(tmp_path / "index" / "scene0007_00.npz", name=np.array([[7, 0, 1, 2]]))
    recs = readers.read_scannet(tmp_path)
    names = [r.name for r in recs]
    assert names == ["scene0005_01/10_20", "scene0005_01/20_30", "scene0005_01/10_40",
                     "scene0005_01/10_99", "scene0007_00/1_2"]
    r = recs[0]
    np.testing.assert_array_equal(r.K0, K_A)
    np.testing.assert_array_equal(r.K1, K_A)
    assert r.overlap == 0.3 and r.problem() is None
    # A world point seen by both: camera-0 coordinates -> camera-1 coordinates by hand.
    X_w = np.array([2.0, 1.0, 5.0])
    X_1 = _rot_z(30).T @ (X_w - np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(r.T_0to1[:3, :3] @ X_w + r.T_0to1[:3, 3], X_1, atol=1e-12)
    assert r.image0_path == str(tmp_path / "scene0005_01" / "color" / "10.jpg")
    assert r.depth1_path == str(tmp_path / "scene0005_01" / "depth" / "20.png")
    assert recs[1].problem() == "pose not finite"
    assert "40.txt" in recs[2].problem() and "4x4" in recs[2].problem()
    assert "99.txt" in recs[3].problem()
    assert "no entry" in recs[4].problem() and recs[4].overlap is None
    # Filters.
    kept = readers.read_scannet(tmp_path, tmp_path / "index" / "scene0005_01.npz",
                                overlap_range=(0.25, 0.6))
    assert [r.name for r in kept] == ["scene0005_01/10_20", "scene0005_01/20_30"]
    few = readers.read_scannet(tmp_path, tmp_path / "index" / "scene0005_01.npz",
                               max_pairs_per_scene=2)
    assert [r.name for r in few] == ["scene0005_01/10_20", "scene0005_01/10_99"]


def test_scannet_malformed_index(tmp_path):
    write_npz(tmp_path / "intrinsics.npz", scene0000_00=K_A)
    write_npz(tmp_path / "index" / "bad.npz", name=np.array([[0, 0, 1]]))
    with pytest.raises(InputError, match=r"bad.npz: 'name' must be \[N, 4\]"):
        readers.read_scannet(tmp_path)
    with pytest.raises(InputError, match="intrinsics .npz not found"):
        readers.read_scannet(tmp_path, intrinsics_path=tmp_path / "nope.npz")
    (tmp_path / "index" / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz: not a readable"):
        readers.read_scannet(tmp_path)


# ---------------------------------------------------------------------------------------------
# MegaDepth (LoFTR scene info)


def _object_array(items):
    arr = np.empty(len(items), dtype=object)
    for k, item in enumerate(items):
        arr[k] = item
    return arr


def test_megadepth_handcrafted(tmp_path):
    # World-to-camera poses: camera 0 at the origin, camera 2 one metre along world x.
    W0 = np.eye(4)
    W2 = _pose(_rot_z(-20), _rot_z(-20) @ np.array([-1.0, 0.0, 0.0]))
    write_npz(
        tmp_path / "info" / "0015.npz",
        image_paths=_object_array(["Undistorted_SfM/0015/images/a.jpg", None,
                                   "Undistorted_SfM/0015/images/c.jpg"]),
        depth_paths=_object_array(["depths/a.h5", None, "depths/c.h5"]),
        intrinsics=_object_array([K_A, None, K_B]),
        poses=_object_array([W0, None, W2]),
        pair_infos=_object_array([((0, 2), 0.35, np.zeros((3, 4))), ((2, 1), 0.5, None),
                                  ((2, 0), 0.05, None)]),
    )
    recs = readers.read_megadepth(tmp_path, tmp_path / "info")
    assert [r.name for r in recs] == ["0015/0_2", "0015/2_1", "0015/2_0"]
    r = recs[0]
    np.testing.assert_array_equal(r.K0, K_A)
    np.testing.assert_array_equal(r.K1, K_B)
    X_w = np.array([0.5, 2.0, 4.0])
    X_2 = W2[:3, :3] @ X_w + W2[:3, 3]
    np.testing.assert_allclose(r.T_0to1[:3, :3] @ X_w + r.T_0to1[:3, 3], X_2, atol=1e-12)
    assert r.overlap == 0.35 and r.problem() is None
    assert r.image1_path == str(tmp_path / "Undistorted_SfM/0015/images/c.jpg")
    assert r.depth0_path == str(tmp_path / "depths/a.h5")
    assert recs[1].problem() is not None and recs[1].depth1_path is None
    np.testing.assert_allclose(recs[2].T_0to1, np.linalg.inv(r.T_0to1), atol=1e-12)
    kept = readers.read_megadepth(tmp_path, tmp_path / "info" / "0015.npz",
                                  overlap_range=(0.1, 0.4))
    assert [r.name for r in kept] == ["0015/0_2"]


def test_megadepth_malformed(tmp_path):
    write_npz(tmp_path / "a.npz", image_paths=_object_array(["x.jpg"]))
    with pytest.raises(InputError, match="a.npz: MegaDepth scene info lacks"):
        readers.read_megadepth(tmp_path, tmp_path / "a.npz")
    write_npz(tmp_path / "b.npz", image_paths=_object_array(["x.jpg", "y.jpg"]),
              intrinsics=np.stack([K_A, K_A]), poses=np.stack([np.eye(4)] * 2),
              pair_infos=_object_array([((0, 5), 0.3, None)]))
    with pytest.raises(InputError, match=r"b.npz: pair_infos\[0\] indexes views \(0, 5\)"):
        readers.read_megadepth(tmp_path, tmp_path / "b.npz")
    with pytest.raises(InputError, match="missing: MegaDepth scene-info file or folder not found"):
        readers.read_megadepth(tmp_path, tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty: no MegaDepth scene-info .npz"):
        readers.read_megadepth(tmp_path, tmp_path / "empty")


# ---------------------------------------------------------------------------------------------
# Loaders


def test_load_depth_formats_and_errors(tmp_path):
    import h5py

    mm = np.array([[0, 1000], [2500, 65535]], np.uint16)
    write_image(tmp_path / "d.png", mm)
    np.testing.assert_allclose(load_depth(tmp_path / "d.png"), mm / 1000.0, rtol=1e-7)
    with h5py.File(tmp_path / "d.h5", "w") as f:
        f.create_dataset("depth", data=np.array([[1.5, np.nan], [-1.0, 3.0]], np.float32))
    np.testing.assert_array_equal(load_depth(tmp_path / "d.h5"), [[1.5, 0.0], [0.0, 3.0]])
    np.save(tmp_path / "d.npy", np.full((2, 3), 2.0))
    assert load_depth(tmp_path / "d.npy").dtype == np.float32
    write_image(tmp_path / "d8.png", np.zeros((2, 2), np.uint8))
    with pytest.raises(InputError, match="d8.png: expected a single-channel uint16"):
        load_depth(tmp_path / "d8.png")
    with pytest.raises(InputError, match="missing.png: depth file not found"):
        load_depth(tmp_path / "missing.png")
    with h5py.File(tmp_path / "nod.h5", "w") as f:
        f.create_dataset("other", data=np.zeros((2, 2)))
    with pytest.raises(InputError, match="no 'depth' dataset"):
        load_depth(tmp_path / "nod.h5")


def test_relative_pose_conventions():
    A = _pose(_rot_z(10), [1.0, 2.0, 0.5])
    B = _pose(_rot_z(-25), [0.0, -1.0, 0.2])
    np.testing.assert_allclose(relative_pose(A, B, "cam_to_world"), np.linalg.inv(B) @ A)
    np.testing.assert_allclose(relative_pose(np.linalg.inv(A), np.linalg.inv(B), "world_to_cam"),
                               np.linalg.inv(B) @ A, atol=1e-12)
    assert np.isnan(relative_pose(np.full((4, 4), np.nan), B, "cam_to_world")).all()
    with pytest.raises(ValueError, match="convention"):
        relative_pose(A, B, "other")


# ---------------------------------------------------------------------------------------------
# Files the generator wrote, one scene set per layout (same seed, so the same cameras)

CONFIG = SynthConfig(image_size=(96, 72), noise=0.0)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("layouts")
    for layout in layouts.LAYOUTS:
        layouts.write_synthetic(root / layout, layout, 2, 2, CONFIG, seed=3, progress=False)
    return root


def test_generated_layouts_read_back_consistently(generated):
    scannet = readers.read_scannet(generated / "scannet")
    mega = readers.read_megadepth(generated / "megadepth", generated / "megadepth" / "scene_info")
    pairs = readers.read_pairs_file(generated / "pairs" / "pairs_with_gt.txt",
                                    generated / "pairs" / "images", generated / "pairs" / "depth")
    assert len(scannet) == len(mega) == len(pairs) == 4
    for a, b, c in zip(scannet, mega, pairs, strict=True):
        assert a.name.split("/")[1] == b.name.split("/")[1] == c.name.split("/")[1]
        for r in (b, c):
            np.testing.assert_allclose(r.K0, a.K0, rtol=1e-10)
            np.testing.assert_allclose(r.K1, a.K1, rtol=1e-10)
            np.testing.assert_allclose(r.T_0to1, a.T_0to1, atol=1e-9)
        for r in (a, b, c):
            assert r.problem() is None
            assert read_image(r.image0_path).shape == (72, 96, 3)
            assert load_depth(r.depth1_path).shape == (72, 96)
        # The index scores are the overlap recomputed from the stored depth, exactly.
        assert pair_overlap(a, step=1) == pytest.approx(a.overlap, abs=1e-12)
        assert pair_overlap(b, step=1) == pytest.approx(b.overlap, abs=1e-12)
        assert CONFIG.overlap_range[0] <= a.overlap <= CONFIG.overlap_range[1]


def test_generated_scannet_files_match_the_format(generated):
    root = generated / "scannet"
    intrinsics = dict(np.load(root / "intrinsics.npz"))
    assert sorted(intrinsics) == ["scene0000_00", "scene0001_00"]
    index = np.load(root / "index" / "scene0001_00.npz")
    assert index["name"].shape == (2, 4) and np.all(index["name"][:, :2] == [1, 0])
    stem = index["name"][0, 2]
    pose = np.loadtxt(root / "scene0001_00" / "pose" / f"{stem}.txt")
    assert pose.shape == (4, 4) and np.allclose(pose[3], [0, 0, 0, 1])
    import cv2

    raw = cv2.imread(str(root / "scene0001_00" / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (72, 96) and raw.min() > 300  # millimetres
    K4 = np.loadtxt(root / "scene0001_00" / "intrinsic" / "intrinsic_color.txt")
    np.testing.assert_allclose(K4[:3, :3], intrinsics["scene0001_00"], rtol=1e-10)


def test_generated_megadepth_scene_info_is_loftr_shaped(generated):
    info = np.load(generated / "megadepth" / "scene_info" / "0000.npz", allow_pickle=True)
    (i, j), score, central = info["pair_infos"][0]
    assert 0 <= i < len(info["image_paths"]) and 0 <= j < len(info["image_paths"])
    assert 0.1 <= score <= 0.4 and central.shape[1] == 4
    assert info["poses"].shape[1:] == (4, 4) and info["intrinsics"].shape[1:] == (3, 3)
    assert str(info["depth_paths"][0]).endswith(".h5")


def test_record_problem_order():
    r = PairRecord("n", "a", "b", np.eye(3), np.full((3, 3), np.nan), np.eye(4))
    assert r.problem() == "intrinsics not finite"
    r = PairRecord("n", "a", "b", np.eye(3), np.eye(3), np.eye(4), skip_reason="reader says no")
    assert r.problem() == "reader says no"

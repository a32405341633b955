"""Hypothesis pools: generation, ground truth, reproducibility, file format and bad input."""

import json

import numpy as np
import pytest
from geometry_synthetic import make_scene, model_distance

from fsnet_jax.errors import InputError
from fsnet_jax.hypotheses import (
    FORMAT_VERSION,
    POOL_INDEX_NAME,
    add_to_pool_index,
    generate_pool,
    load_pool,
    pool_index_entry,
    read_pool_index,
    save_pool,
    write_pool_index,
)


def _constraint(F, x0, x1):
    x0h, x1h = np.c_[x0, np.ones(len(x0))], np.c_[x1, np.ones(len(x1))]
    return np.einsum("mi,ij,mj->m", x1h, F, x0h)


@pytest.mark.parametrize("kind, s", [("fundamental", 7), ("essential", 5)])
def test_pool_keys_shapes_and_samples(kind, s):
    sc = make_scene(0, n=60, noise_px=0.5, outlier_ratio=0.2)
    pool = generate_pool(sc.kpts0, sc.kpts1, kind=kind, num=50, seed=3, K0=sc.K0, K1=sc.K1,
                         T_0to1=sc.T)
    assert pool["kind"] == kind and pool["empty_reason"] == "" and pool["gt_index"] == -1
    assert pool["keypoints0"].shape == (60, 2) and pool["keypoints1"].shape == (60, 2)
    assert pool["fundamentals"].shape == (50, 3, 3) and pool["essentials"].shape == (50, 3, 3)
    assert pool["sample_indices"].shape == (50, s) and pool["sample_indices"].dtype == np.int32
    assert pool["err_R"].shape == (50,) and pool["err_t"].shape == (50,)
    assert np.all((pool["err_R"] >= 0) & (pool["err_R"] <= 180))
    assert np.all((pool["err_t"] >= 0) & (pool["err_t"] <= 90))
    np.testing.assert_allclose(np.linalg.norm(pool["fundamentals"].reshape(50, -1), axis=1), 1.0)
    # Each hypothesis fits its own minimal sample (samples are noisy, solutions exact).
    for F, idx in zip(pool["fundamentals"], pool["sample_indices"], strict=True):
        assert len(set(idx)) == s
        r = _constraint(F, sc.kpts0[idx], sc.kpts1[idx])
        assert np.abs(r).max() < 1e-6
    # F and E describe the same model through the intrinsics.
    for F, E in zip(pool["fundamentals"][:5], pool["essentials"][:5], strict=True):
        assert model_distance(sc.K1.T @ F @ sc.K0, E) < 1e-8


def test_pool_is_reproducible_and_seeded():
    sc = make_scene(1, n=40, noise_px=0.5)
    a = generate_pool(sc.kpts0, sc.kpts1, num=30, seed=7)
    b = generate_pool(sc.kpts0, sc.kpts1, num=30, seed=7)
    c = generate_pool(sc.kpts0, sc.kpts1, num=30, seed=8)
    np.testing.assert_array_equal(a["fundamentals"], b["fundamentals"])
    np.testing.assert_array_equal(a["sample_indices"], b["sample_indices"])
    assert not np.array_equal(a["sample_indices"], c["sample_indices"])
    assert "essentials" not in a and "err_R" not in a  # no intrinsics, no pose errors


def test_ground_truth_model_can_be_added():
    sc = make_scene(2, n=40, noise_px=1.0)
    pool = generate_pool(sc.kpts0, sc.kpts1, num=20, seed=0, K0=sc.K0, K1=sc.K1, T_0to1=sc.T,
                         add_ground_truth=True)
    gt = pool["gt_index"]
    assert len(pool["fundamentals"]) == 20 and gt == 19
    assert np.all(pool["sample_indices"][gt] == -1)
    assert model_distance(pool["fundamentals"][gt], sc.F) < 1e-10
    assert pool["err_R"][gt] < 1e-6 and pool["err_t"][gt] < 1e-6
    with pytest.raises(InputError, match="add_ground_truth"):
        generate_pool(sc.kpts0, sc.kpts1, num=5, add_ground_truth=True)
    with pytest.raises(InputError, match="essential"):
        generate_pool(sc.kpts0, sc.kpts1, kind="essential", num=5)


@pytest.mark.parametrize("kind", ["fundamental", "essential"])
def test_inlier_sampled_hypotheses(kind):
    sc = make_scene(3, n=80, noise_px=0.5, outlier_ratio=0.6)
    plain = generate_pool(sc.kpts0, sc.kpts1, kind=kind, num=200, seed=5, K0=sc.K0, K1=sc.K1,
                          T_0to1=sc.T, add_ground_truth=True)
    mixed = generate_pool(sc.kpts0, sc.kpts1, kind=kind, num=200, seed=5, K0=sc.K0, K1=sc.K1,
                          T_0to1=sc.T, add_ground_truth=True, inlier_fraction=0.5)
    assert mixed["num_inlier_sampled"] == 100
    assert len(mixed["fundamentals"]) == 200 and mixed["gt_index"] == 199
    assert "num_inlier_sampled" not in plain  # 0 leaves the pool exactly as before
    # The uniform part is the plain pool's first draws, from the same stream.
    np.testing.assert_array_equal(mixed["sample_indices"][:100], plain["sample_indices"][:100])
    # The inlier part (rows 100..198; 199 is the ground truth) samples true inliers only. Each
    # sample gives up to 3 (7-point) or 10 (5-point) roots, one of them near the truth: about
    # a tenth are within 10 degrees, where the uniform part (60 % outliers) has almost none.
    inl = mixed["sample_indices"][100:199]
    assert sc.inlier[inl].all() and not sc.inlier[mixed["sample_indices"][:100]].all()
    good = np.maximum(mixed["err_R"], mixed["err_t"]) < 10
    assert good[100:199].mean() >= 0.05 and good[:100].mean() <= 0.02
    with pytest.raises(InputError, match="inlier_fraction"):
        generate_pool(sc.kpts0, sc.kpts1, num=5, inlier_fraction=0.5)
    with pytest.raises(InputError, match="inlier_fraction"):
        generate_pool(sc.kpts0, sc.kpts1, kind=kind, num=5, K0=sc.K0, K1=sc.K1, T_0to1=sc.T,
                      inlier_fraction=1.5)


def test_too_few_correspondences_and_bad_points_never_raise():
    sc = make_scene(3, n=30)
    few = generate_pool(sc.kpts0[:6], sc.kpts1[:6], num=10)
    assert few["fundamentals"].shape == (0, 3, 3) and few["sample_indices"].shape == (0, 7)
    assert few["empty_reason"] == "too_few_correspondences"
    none = generate_pool(np.zeros((0, 2)), np.zeros((0, 2)), kind="essential", num=10,
                         K0=sc.K0, K1=sc.K1, T_0to1=sc.T)
    assert none["essentials"].shape == (0, 3, 3) and none["err_R"].shape == (0,)
    # NaN rows are never sampled; the valid rows still make hypotheses.
    k0 = sc.kpts0.copy()
    k0[::2] = np.nan
    pool = generate_pool(k0, sc.kpts1, num=10, seed=0)
    assert len(pool["fundamentals"]) == 10
    assert np.all(pool["sample_indices"] % 2 == 1)
    # All points the same (or collinear): every sample is degenerate; an empty, flagged pool.
    same = generate_pool(np.ones((20, 2)), np.ones((20, 2)) * 2, num=5)
    assert same["fundamentals"].shape == (0, 3, 3) and same["empty_reason"] == "degenerate"
    line = np.c_[np.arange(20.0), 2 * np.arange(20.0)]
    assert generate_pool(line, line + 1, num=5)["empty_reason"] == "degenerate"
    # Duplicated correspondences only make some samples degenerate.
    dup0, dup1 = np.repeat(sc.kpts0[:10], 2, axis=0), np.repeat(sc.kpts1[:10], 2, axis=0)
    assert len(generate_pool(dup0, dup1, num=10)["fundamentals"]) == 10


def test_re1_against_dense_ground_truth():
    depth0 = np.full((48, 64), 6.0)
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    sc = make_scene(4, n=40, noise_px=0.3, K0=K, K1=K)
    pool = generate_pool(sc.kpts0, sc.kpts1, num=15, seed=0, K0=K, K1=K, T_0to1=sc.T,
                         depth0=depth0, add_ground_truth=True, dense_step=4)
    re1 = pool["re1"]
    assert re1.shape == (15,) and np.all(np.isfinite(re1) | np.isinf(re1))
    assert re1[pool["gt_index"]] < 1e-3
    assert np.all(np.delete(re1, pool["gt_index"]) > re1[pool["gt_index"]])


def test_save_load_round_trip_and_index(tmp_path):
    sc = make_scene(5, n=30, noise_px=0.5)
    pool = generate_pool(sc.kpts0, sc.kpts1, kind="essential", num=12, seed=1, K0=sc.K0,
                         K1=sc.K1, T_0to1=sc.T, scores=np.linspace(0, 1, 30))
    pool["image0"], pool["image1"] = "a.png", "b.png"
    path = tmp_path / "pair0.npz"
    save_pool(path, pool)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pair0.npz"]  # no temporary left
    back = load_pool(path)
    assert back["kind"] == "essential" and back["image0"] == "a.png" and back["seed"] == 1
    for key in ("keypoints0", "fundamentals", "essentials", "sample_indices", "err_R", "scores"):
        np.testing.assert_array_equal(back[key], pool[key])
    with np.load(path, allow_pickle=False) as raw:  # readable without pickle
        assert str(raw["kind"]) == "essential"
    write_pool_index(tmp_path, [pool_index_entry(pool, "pair0.npz")])
    add_to_pool_index(tmp_path, {**pool_index_entry(pool, "pair1.npz"), "empty_reason": "x"})
    add_to_pool_index(tmp_path, pool_index_entry(pool, "pair0.npz"))  # replaces, no duplicate
    entries = read_pool_index(tmp_path)
    assert sorted(e["file"] for e in entries) == ["pair0.npz", "pair1.npz"]
    index = json.loads((tmp_path / POOL_INDEX_NAME).read_text())
    assert index["format_version"] == FORMAT_VERSION == 2
    assert entries[0]["num_hypotheses"] == 12 and entries[0]["num_correspondences"] == 30


def test_load_pool_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="missing.npz"):
        load_pool(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        load_pool(junk)
    partial = tmp_path / "partial.npz"
    np.savez(partial, keypoints0=np.zeros((3, 2)))
    with pytest.raises(InputError, match="partial.npz.*missing"):
        load_pool(partial)
    bad = tmp_path / "bad.npz"
    np.savez(bad, kind="fundamental", keypoints0=np.zeros((3, 2)), keypoints1=np.zeros((3, 2)),
             fundamentals=np.zeros((2, 3, 3)), sample_indices=np.zeros((2, 5), np.int32))
    with pytest.raises(InputError, match="bad.npz.*sample_indices"):
        load_pool(bad)
    obj = tmp_path / "obj.npz"
    np.savez(obj, kind=np.array([{"a": 1}], dtype=object))
    with pytest.raises(InputError, match="obj.npz"):
        load_pool(obj)


def test_truncated_pool_is_an_input_error(tmp_path):
    good = tmp_path / "good.npz"
    np.savez(good, kind="fundamental", keypoints0=np.zeros((3, 2)), keypoints1=np.zeros((3, 2)),
             fundamentals=np.zeros((0, 3, 3)), sample_indices=np.zeros((0, 7), np.int32))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(InputError, match="cut.npz"):
        load_pool(cut)


def test_the_lazy_reader_reads_only_the_asked_keys(tmp_path):
    from fsnet_jax.hypotheses import read_pool_arrays

    s = make_scene(0, n=40)
    pool = generate_pool(s.kpts0, s.kpts1, num=10, seed=0, K0=s.K0, K1=s.K1, T_0to1=s.T)
    save_pool(tmp_path / "p.npz", pool)
    got = read_pool_arrays(tmp_path / "p.npz", ("kind", "fundamentals", "re1", "gt_index"))
    assert set(got) == {"kind", "fundamentals", "re1", "gt_index"}
    assert got["kind"] == "fundamental" and isinstance(got["kind"], str)
    assert got["gt_index"] == -1 and isinstance(got["gt_index"], int)
    assert got["re1"] is None  # no depth, no RE1
    np.testing.assert_array_equal(got["fundamentals"], pool["fundamentals"])


def test_pools_of_format_version_1_load_as_they_are(tmp_path):
    # Version 1 (per-sample OpenCV / NumPy solvers) has the keys of version 2.
    s = make_scene(3, n=40)
    pool = generate_pool(s.kpts0, s.kpts1, kind="fundamental", num=10, seed=0, K0=s.K0,
                         K1=s.K1, T_0to1=s.T)
    save_pool(tmp_path / "v1.npz", dict(pool, format_version=1))
    back = load_pool(tmp_path / "v1.npz")
    assert back["format_version"] == 1
    np.testing.assert_array_equal(back["err_R"], pool["err_R"])
    save_pool(tmp_path / "v9.npz", dict(pool, format_version=FORMAT_VERSION + 1))
    with pytest.raises(InputError, match="newer than supported"):
        load_pool(tmp_path / "v9.npz")

"""Pool building: pools with ground truth from every layout, skip-and-count of bad pairs,
resumability, determinism across worker counts, and the CLI."""

import dataclasses
import json
import shutil

import numpy as np
import pytest

from fsnet_jax.atomic_io import write_npz
from fsnet_jax.cli import build_parser
from fsnet_jax.data import layouts, readers
from fsnet_jax.data.build_pools import (
    BuildConfig,
    build_pools,
    correspondence_histogram,
    depth_matches,
    pair_seed,
    pool_path,
)
from fsnet_jax.data.pair import load_depth
from fsnet_jax.data.synthetic import SynthConfig
from fsnet_jax.errors import InputError
from fsnet_jax.geometry.dense_correspondences import dense_correspondences
from fsnet_jax.geometry.residuals import sampson
from fsnet_jax.geometry.two_view import essential_from_pose, fundamental_from_essential
from fsnet_jax.hypotheses import FORMAT_VERSION, load_pool, read_pool_index, save_pool

CONFIG = SynthConfig(image_size=(96, 72), noise=0.0)
NUM = 40


def _write_gt_matches(records, folder, n=60, seed=0):
    """External matches: exact dense ground truth, in a matcher's `.npz` format."""
    rng = np.random.default_rng(seed)
    for r in records:
        k0, k1 = dense_correspondences(load_depth(r.depth0_path), r.K0, r.K1, r.T_0to1,
                                       depth1=load_depth(r.depth1_path), step=2)
        pick = rng.choice(len(k0), size=min(n, len(k0)), replace=False)
        write_npz(folder / f"{r.name}.npz", keypoints0=k0[pick],
                  keypoints1=k1[pick],
                  scores=rng.uniform(0.5, 1.0, len(pick)))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("bp_pairs")
    layouts.write_synthetic(root, "pairs", 2, 2, CONFIG, seed=4, progress=False)
    records = readers.read_pairs_file(root / "pairs_with_gt.txt", root / "images", root / "depth")
    (root / "matches").mkdir()
    _write_gt_matches(records, root / "matches")
    return root, records


def test_pools_carry_ground_truth_errors_and_re1(dataset, tmp_path):
    root, records = dataset
    config = BuildConfig(kinds=("fundamental", "essential"), num=NUM, add_ground_truth=True,
                         matches_dir=str(root / "matches"), dense_step=4)
    summary = build_pools(records, tmp_path, config, progress=False)
    assert summary["done"] == 4 and summary["skipped"] == 0 and summary["already_done"] == 0
    assert summary["correspondences"]["0-100"] == 4 and summary["correspondences"]["100-inf"] == 0
    assert json.loads((tmp_path / "build_summary.json").read_text())["done"] == 4
    for kind in config.kinds:
        index = read_pool_index(tmp_path / kind)
        assert [e["file"] for e in index] == [f"{r.name}.npz" for r in records]
        for r in records:
            pool = load_pool(pool_path(tmp_path, kind, r.name))
            assert pool["kind"] == kind and len(pool["fundamentals"]) == NUM
            np.testing.assert_array_equal(pool["T_0to1"], r.T_0to1)
            assert pool["image0"] == r.image0_path
            np.testing.assert_array_equal(pool["image_shape0"], [72, 96])
            gt = pool["gt_index"]
            # The ground-truth model has (near) zero pose error and the smallest RE1.
            assert pool["err_R"][gt] < 1e-3 and pool["err_t"][gt] < 1e-3
            assert np.isfinite(pool["re1"]).all() and pool["re1"][gt] < 0.05
            assert pool["re1"][gt] <= pool["re1"].min() + 1e-9
            # The matches are exact, so a non-degenerate minimal sample has the true model among
            # its roots (samples all on one wall are degenerate for F): several hypotheses are
            # exact, in pose error and in RE1 alike.
            exact = np.maximum(pool["err_R"], pool["err_t"]) < 0.01
            exact[gt] = False
            assert exact.sum() >= 3
            assert np.all(pool["re1"][exact] < 0.05)
            assert pool["seed"] == pair_seed(0, r.name)


def test_bad_pairs_are_skipped_and_counted(dataset, tmp_path):
    root, _ = dataset
    data = tmp_path / "data"
    shutil.copytree(root, data)
    lines = (data / "pairs_with_gt.txt").read_text().splitlines()
    fields = lines[2].split()
    fields[-5] = "nan"  # a NaN in T_0to1
    lines[2] = " ".join(fields)
    (data / "pairs_with_gt.txt").write_text("\n".join(lines) + "\n")
    records = readers.read_pairs_file(data / "pairs_with_gt.txt", data / "images", data / "depth")
    (data / "images" / records[0].name.split("/")[0] / "corrupt.jpg").write_bytes(b"junk")
    records[0] = type(records[0])(**{**records[0].__dict__, "image1_path": str(
        data / "images" / records[0].name.split("/")[0] / "corrupt.jpg")})
    shutil.move(records[1].depth1_path, tmp_path / "moved.png")
    config = BuildConfig(num=NUM, matches_dir=str(data / "matches"))
    summary = build_pools(records, tmp_path / "out", config, progress=False)
    assert summary["done"] == 1 and summary["skipped"] == 3
    assert summary["skip_reasons"] == {"corrupt image": 1, "missing depth": 1,
                                       "pose not finite": 1}
    skipped = json.loads((tmp_path / "out" / "skipped.json").read_text())
    assert "corrupt.jpg" in skipped[records[0].name]["detail"]
    assert skipped[records[1].name]["reason"] == "missing depth"
    assert [e["file"] for e in read_pool_index(tmp_path / "out" / "fundamental")] == \
        [f"{records[3].name}.npz"]
    # A missing matches file is a skip too, not the end of the job.
    (data / "matches" / f"{records[3].name}.npz").unlink()
    summary = build_pools(records[3:], tmp_path / "out2", config, progress=False)
    assert summary["skip_reasons"] == {"missing matches": 1}


def test_resume_skips_done_pairs_and_workers_do_not_change_pools(dataset, tmp_path):
    root, records = dataset
    config = BuildConfig(num=NUM, matches_dir=str(root / "matches"))
    first = build_pools(records, tmp_path / "a", config, workers=2, progress=False)
    assert first["done"] == 4
    again = build_pools(records, tmp_path / "a", config, progress=False)
    assert again["done"] == 0 and again["already_done"] == 4
    assert len(read_pool_index(tmp_path / "a" / "fundamental")) == 4
    assert again["correspondences"] == first["correspondences"]
    # Remove one pool (as if the run had been killed before it): only that pair is rebuilt,
    # and it comes out identical, as do pools from a serial run.
    victim = pool_path(tmp_path / "a", "fundamental", records[2].name)
    kept = pool_path(tmp_path / "a", "fundamental", records[0].name)
    kept_mtime = kept.stat().st_mtime_ns
    reference = victim.read_bytes()
    victim.unlink()
    resumed = build_pools(records, tmp_path / "a", config, progress=False)
    assert resumed["done"] == 1 and resumed["already_done"] == 3
    assert kept.stat().st_mtime_ns == kept_mtime
    a = np.load(victim)
    b = np.load(_bytes_file(tmp_path, reference))
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key])
    serial = build_pools(records, tmp_path / "b", config, progress=False)
    assert serial["done"] == 4
    for r in records:
        pa = load_pool(pool_path(tmp_path / "a", "fundamental", r.name))
        pb = load_pool(pool_path(tmp_path / "b", "fundamental", r.name))
        np.testing.assert_array_equal(pa["fundamentals"], pb["fundamentals"])
        np.testing.assert_array_equal(pa["err_R"], pb["err_R"])
    # A pool of an older format (another solver's rows) is rebuilt by a resumed build; the
    # others are kept.
    old = dict(load_pool(kept), format_version=1)
    save_pool(kept, old)
    resumed = build_pools(records, tmp_path / "a", config, progress=False)
    assert resumed["done"] == 1 and resumed["already_done"] == 3
    assert load_pool(kept)["format_version"] == FORMAT_VERSION


def _bytes_file(tmp_path, data):
    path = tmp_path / "reference.npz"
    path.write_bytes(data)
    return path


def test_sift_pools_from_the_scannet_layout(tmp_path):
    # Larger, textured images so that SIFT finds matches; pools from every layout use one code path.
    config = SynthConfig(image_size=(320, 240), untextured_prob=0.0, noise=1.0)
    layouts.write_synthetic(tmp_path / "scannet", "scannet", 1, 2, config, seed=7, progress=False)
    records = readers.read_scannet(tmp_path / "scannet")
    summary = build_pools(records, tmp_path / "pools", BuildConfig(num=NUM), progress=False)
    assert summary["done"] == 2 and summary["total"] == 2
    counts = [e["num_correspondences"] for e in read_pool_index(tmp_path / "pools" / "fundamental")]
    assert max(counts) >= 7
    for r in records:
        pool = load_pool(pool_path(tmp_path / "pools", "fundamental", r.name))
        assert "re1" in pool and "err_t" in pool
        if len(pool["fundamentals"]):
            assert pool["empty_reason"] == ""


def test_histogram_splits_at_100():
    h = correspondence_histogram([0, 5, 99, 100, 101, 2500])
    assert h["0-100"] == 4 and h["100-inf"] == 2
    assert h["bins"]["0-9"] == 2 and h["bins"]["100-199"] == 2 and h["bins"]["2000-inf"] == 1
    assert sum(h["bins"].values()) == 6


def _cli(argv):
    args = build_parser().parse_args(argv)
    return args.func(args)


def test_cli_build_pools(dataset, tmp_path, capsys):
    root, records = dataset
    rc = _cli(["build-pools", "--dataset", "pairs", "--root", str(root), "--out",
               str(tmp_path), "--kind", "both", "--num", "20", "--matches", str(root / "matches"),
               "--limit", "2", "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["done"] == 2 and summary["kinds"] == ["fundamental", "essential"]
    pool = load_pool(pool_path(tmp_path, "essential", records[0].name))
    assert len(pool["fundamentals"]) == 20 and "re1" in pool  # depth found under ROOT/depth

    with pytest.raises(InputError, match="needs --root"):
        _cli(["build-pools", "--dataset", "scannet", "--out", str(tmp_path)])
    with pytest.raises(InputError, match="--matches .*not a folder"):
        _cli(["build-pools", "--dataset", "pairs", "--root", str(root), "--out", str(tmp_path),
              "--matches", str(tmp_path / "nowhere")])


@pytest.mark.parametrize("dataset_name,flags", [
    ("pairs", ["--overlap", "0.1", "0.9"]), ("pairs", ["--max-pairs-per-scene", "2"]),
    ("pairs", ["--index", "index"]), ("pairs", ["--intrinsics", "intrinsics.npz"]),
    ("scannet", ["--images", "images"]), ("scannet", ["--depth", "depth"]),
    ("scannet", ["--depth-suffix", ".npy"]), ("megadepth", ["--images", "images"]),
    ("megadepth", ["--depth", "depth"]), ("megadepth", ["--depth-suffix", ".npy"]),
    ("megadepth", ["--intrinsics", "intrinsics.npz"])])
def test_flags_of_another_dataset_are_refused(dataset_name, flags, tmp_path):
    # The dataset's reader never reads them: they used to be ignored.
    with pytest.raises(InputError, match=f"^{flags[0]}: not used with --dataset {dataset_name}"):
        _cli(["build-pools", "--dataset", dataset_name, "--root", str(tmp_path), "--out",
              str(tmp_path / "out"), *flags])


def test_hypotheses_and_build_pools_make_the_same_pool_for_a_pair_and_seed(dataset, tmp_path):
    """One image-to-SIFT path and one seed rule: `fsnet-jax hypotheses` on a pair gives the pool
    `build-pools` gives it."""
    root, records = dataset
    r = records[0]
    assert _cli(["build-pools", "--dataset", "pairs", "--root", str(root), "--out",
                 str(tmp_path / "bp"), "--num", "30", "--seed", "5", "--limit", "1",
                 "--no-progress"]) == 0
    built = load_pool(pool_path(tmp_path / "bp", "fundamental", r.name))
    files = {}
    for key, m in (("K0", r.K0), ("K1", r.K1), ("T-0to1", r.T_0to1)):
        files[key] = tmp_path / f"{key}.txt"
        np.savetxt(files[key], m, fmt="%.17g")
    args = build_parser().parse_args([
        "hypotheses", "--image0", r.image0_path, "--image1", r.image1_path,
        "--K0", str(files["K0"]), "--K1", str(files["K1"]), "--T-0to1", str(files["T-0to1"]),
        "--depth0", r.depth0_path, "--depth1", r.depth1_path,
        "--num", "30", "--seed", "5", "--name", r.name, "--out", str(tmp_path / "h.npz")])
    assert args.func(args) == 0
    single = load_pool(tmp_path / "h.npz")
    assert len(built["keypoints0"]) > 0
    for key in ("keypoints0", "keypoints1", "fundamentals", "err_R", "err_t", "image_shape0"):
        np.testing.assert_array_equal(single[key], built[key], err_msg=key)
    # RE1 over the dense ground truth: the two depth readers agree to float32 rounding.
    np.testing.assert_allclose(single["re1"], built["re1"], rtol=1e-5)


def _few_matches(dataset, folder, counts=(0, 2)):
    """External matches: the fixture's, but only counts[i] of them for the first pairs."""
    root, records = dataset
    shutil.copytree(root / "matches", folder)
    for r, n in zip(records, counts, strict=False):
        with np.load(folder / f"{r.name}.npz") as m:
            write_npz(folder / f"{r.name}.npz", **{k: m[k][:n] for k in m.files})
    return str(folder)


def test_depth_matches_are_noisy_ground_truth_with_uniform_outliers(dataset):
    _, records = dataset
    r = records[0]
    d0, d1 = load_depth(r.depth0_path), load_depth(r.depth1_path)
    args = (d0, r.K0, r.K1, r.T_0to1, d1, (72, 96), (72, 96))
    k0, k1 = depth_matches(*args, seed=3, num=30, noise_px=1.0, outlier_share=0.3, step=4)
    assert k0.shape == k1.shape == (30, 2)
    assert np.all((k0 >= 0) & (k0 <= [95, 71])) and np.all((k1 >= 0) & (k1 <= [95, 71]))
    F = fundamental_from_essential(essential_from_pose(r.T_0to1[:3, :3], r.T_0to1[:3, 3]),
                                   r.K0, r.K1)
    dist = np.asarray(sampson(F[None], k0, k1))[0]
    # 21 inliers within a few pixels of their true lines (1 px noise in each image); the 9
    # uniform outliers are mostly far off.
    assert 21 <= np.count_nonzero(dist < 6.0) <= 24
    again = depth_matches(*args, seed=3, num=30, noise_px=1.0, outlier_share=0.3, step=4)
    np.testing.assert_array_equal(again[0], k0)
    np.testing.assert_array_equal(again[1], k1)
    other = depth_matches(*args, seed=4, num=30, noise_px=1.0, outlier_share=0.3, step=4)
    assert not np.array_equal(other[0], k0)
    # Without noise and outliers, the matches are dense ground-truth points themselves.
    exact0, exact1 = depth_matches(*args, seed=3, num=10, noise_px=0.0, outlier_share=0.0,
                                   step=4)
    dense0, dense1 = dense_correspondences(d0, r.K0, r.K1, r.T_0to1, depth1=d1, step=4)
    rows = [np.flatnonzero(np.all(dense0 == p, axis=1))[0] for p in exact0]
    np.testing.assert_allclose(exact1, np.clip(dense1[rows], 0, [95, 71]))
    # No co-visible depth: no matches, and no outliers to make up for them.
    empty = depth_matches(np.zeros_like(d0), *args[1:], seed=3)
    assert empty[0].shape == (0, 2)


def test_pairs_with_too_few_matches_get_pools_from_depth_matches(dataset, tmp_path):
    """The option's pools: hypotheses and finite labels for pairs with 0 and 2 matches, built
    like any training pool; without it, today's (ground truth alone) pools."""
    _, records = dataset
    matches = _few_matches(dataset, tmp_path / "matches")
    base = BuildConfig(num=NUM, add_ground_truth=True, matches_dir=matches, dense_step=4,
                       inlier_fraction=0.25)
    off = build_pools(records, tmp_path / "off", base, progress=False)
    assert off["depth_matched"] == 0
    index = read_pool_index(tmp_path / "off" / "fundamental")
    assert [e["num_hypotheses"] for e in index[:2]] == [1, 1]
    assert {e["matches_source"] for e in index} == {"external"}

    config = dataclasses.replace(base, depth_matches_below=10)
    on = build_pools(records, tmp_path / "on", config, workers=2, progress=False)
    assert on["done"] == 4 and on["depth_matched"] == 2
    index = read_pool_index(tmp_path / "on" / "fundamental")
    assert [e["matches_source"] for e in index] == ["depth", "depth", "external", "external"]
    assert [e["num_correspondences"] for e in index] == [30, 30, 60, 60]
    for r in records[:2]:
        pool = load_pool(pool_path(tmp_path / "on", "fundamental", r.name))
        assert pool["matches_source"] == "depth" and "scores" not in pool
        assert len(pool["fundamentals"]) == NUM and pool["num_inlier_sampled"] == 10
        assert np.isfinite(pool["err_R"]).all() and np.isfinite(pool["err_t"]).all()
        assert np.isfinite(pool["re1"]).all()
        assert pool["err_R"][pool["gt_index"]] < 1e-3
    for r in records[2:]:  # pairs with enough matches: the same pools as without the option
        a = np.load(pool_path(tmp_path / "on", "fundamental", r.name))
        b = np.load(pool_path(tmp_path / "off", "fundamental", r.name))
        for key in b.files:
            np.testing.assert_array_equal(a[key], b[key])
    # The pair's own seed: a serial build makes the same pools as two workers.
    serial = build_pools(records[:2], tmp_path / "serial", config, progress=False)
    assert serial["depth_matched"] == 2
    for r in records[:2]:
        a = np.load(pool_path(tmp_path / "on", "fundamental", r.name))
        b = np.load(pool_path(tmp_path / "serial", "fundamental", r.name))
        for key in b.files:
            np.testing.assert_array_equal(a[key], b[key])
    # A resumed build counts the depth-matched pairs it finds.
    assert build_pools(records, tmp_path / "on", config, progress=False)["depth_matched"] == 2


def test_a_pair_without_depth_keeps_its_few_matches(dataset, tmp_path):
    _, records = dataset
    no_depth = [dataclasses.replace(r, depth0_path=None, depth1_path=None) for r in records[:1]]
    config = BuildConfig(num=NUM, add_ground_truth=True, depth_matches_below=10,
                         matches_dir=_few_matches(dataset, tmp_path / "matches"))
    summary = build_pools(no_depth, tmp_path / "out", config, progress=False)
    assert summary["done"] == 1 and summary["depth_matched"] == 0
    (entry,) = read_pool_index(tmp_path / "out" / "fundamental")
    assert entry["matches_source"] == "external" and entry["num_correspondences"] == 0
    assert entry["num_hypotheses"] == 1


def test_cli_depth_matches_below(dataset, tmp_path, capsys):
    root, records = dataset
    matches = _few_matches(dataset, tmp_path / "matches")
    assert _cli(["build-pools", "--dataset", "pairs", "--root", str(root), "--out",
                 str(tmp_path / "out"), "--num", "20", "--add-gt", "--matches", matches,
                 "--depth-matches-below", "5", "--depth-matches-num", "16",
                 "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["depth_matched"] == 2
    index = read_pool_index(tmp_path / "out" / "fundamental")
    assert [e["num_correspondences"] for e in index[:2]] == [16, 16]
    no_depth = tmp_path / "no_depth"
    shutil.copytree(root, no_depth, ignore=shutil.ignore_patterns("depth"))

    with pytest.raises(InputError, match="--depth-matches-below 5: .*no depth maps"):
        _cli(["build-pools", "--dataset", "pairs", "--root", str(no_depth), "--out",
              str(tmp_path / "out2"), "--matches", matches, "--depth-matches-below", "5"])
    with pytest.raises(InputError, match="--depth-matches-outliers"):
        _cli(["build-pools", "--dataset", "pairs", "--root", str(root), "--out",
              str(tmp_path / "out3"), "--depth-matches-outliers", "1.0"])


@pytest.mark.parametrize("field, value, expected", [
    ("depth_matches_outlier_share", 1.0, r"a share in \[0, 1\)"),
    ("depth_matches_noise_px", float("nan"), r"expected >= 0 pixels"),
    ("depth_matches_num", -1, r"expected counts >= 0"),
])
def test_build_config_refuses_bad_depth_matches_settings(field, value, expected):
    with pytest.raises(InputError, match=f"{field}.*{expected}"):
        BuildConfig(**{field: value})

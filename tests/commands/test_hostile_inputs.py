"""Every command against hostile input: unwritable outputs (checked before the work), inputs that
contradict each other, and values whose error must name their real cause. The exit codes are
those of `fsnet_jax.errors`: 0 success, 1 no answer, 2 bad input or environment.

Commands run in this process (`fsnet_jax.cli.main`) on tiny inputs; most cases end before any
real work, which is what they test.
"""

from __future__ import annotations

import json
import os
import stat
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from fsnet_jax.atomic_io import check_output_dir, check_output_file, write_json, write_npz
from fsnet_jax.cli import main
from fsnet_jax.data.synthetic_matches import synthetic_pair
from fsnet_jax.errors import EXIT_BAD_INPUT, EXIT_NO_ANSWER, EXIT_OK, InputError

REPO = Path(__file__).resolve().parents[2]
W, H = 640, 480
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Two images, matches with their intrinsics and pose, and a small pool built from them."""
    d = tmp_path_factory.mktemp("hostile")
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(d / name), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    cv2.imwrite(str(d / "tiny.png"), np.zeros((1, 1, 3), np.uint8))
    pair = synthetic_pair(np.random.default_rng(1), 60, 0.2, width=W, height=H)
    np.savez(d / "m.npz", keypoints0=pair["kpts0"], keypoints1=pair["kpts1"])
    np.savetxt(d / "K.txt", pair["K0"])
    (d / "file.txt").write_text("a file, not a folder\n")
    (d / "folder").mkdir()
    assert main(["hypotheses", "--image0", d / "a.png", "--image1", d / "b.png", "--matches",
                 d / "m.npz", "--num", "5", "--out", d / "pool.npz"]) == EXIT_OK
    return d


def run(capsys, *args) -> tuple[int, str]:
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


# ----------------------------------------------------------------------------------------------
# Outputs: checked before the work, errors naming the user's path.

def _bad_outputs(d: Path) -> dict[str, tuple[Path, str]]:
    return {"under_a_file": (d / "file.txt" / "o.json", "is a file, not a folder"),
            "onto_a_folder": (d / "folder", "is a folder"),
            "proc": (Path("/proc/o.json"), "/proc/o.json")}


@pytest.mark.parametrize("case", ["under_a_file", "onto_a_folder", "proc"])
@pytest.mark.parametrize("command", ["estimate", "score", "select", "hypotheses", "evaluate"])
def test_file_outputs_are_checked_before_the_work(files, capsys, command, case):
    if case == "proc" and not Path("/proc/self").is_dir():
        pytest.skip("no /proc here")
    out, expect = _bad_outputs(files)[case]
    # Missing inputs: an output check that ran after reading them would report those instead.
    missing = files / "missing.png"
    args = {
        "estimate": ["estimate", "--image0", missing, "--image1", missing, "--out", out],
        "score": ["score", "--weights", files / "none.pth", "--image0", missing, "--image1",
                  missing, "--fundamentals", files / "none.npy", "--out", out],
        "select": ["select", "--pool", files / "none.npz", "--method", "ransac", "--out", out],
        "hypotheses": ["hypotheses", "--image0", missing, "--image1", missing, "--out", out],
        "evaluate": ["evaluate", "--pools", files / "nothing", "--out", out, "--cache",
                     files / "cache"],
    }[command]
    code, err = run(capsys, *args)
    assert code == EXIT_BAD_INPUT
    assert str(out) in err and expect in err and "missing" not in err and "none" not in err
    assert ".tmp" not in err  # never the hidden temporary file


@pytest.mark.parametrize("command", ["build-pools", "synth", "train", "sweep", "convert"])
def test_folder_outputs_are_checked_before_the_work(files, capsys, command):
    out = files / "file.txt"
    args = {
        "build-pools": ["build-pools", "--dataset", "pairs", "--root", files / "nothing",
                        "--out", out],
        "synth": ["synth", "--out", out, "--layout", "pairs", "--scenes", "1",
                  "--pairs-per-scene", "1"],
        "train": ["train", "--config", REPO / "configs" / "synthetic_cpu.py", "--workdir", out],
        "sweep": ["sweep", "--config", REPO / "configs" / "synthetic_cpu.py", "--workdir", out,
                  "--sweep", "loss=l1"],
        "convert": ["convert", files / "none.pth", out],
    }[command]
    code, err = run(capsys, *args)
    assert code == EXIT_BAD_INPUT, err
    assert str(out) in err and "is a file" in err and "none.pth" not in err


def test_validate_needs_a_training_run(files, capsys):
    code, err = run(capsys, "validate", "--workdir", files / "folder")
    assert code == EXIT_BAD_INPUT and "not a training run (no config.json)" in err


@pytest.mark.skipif(IS_ROOT, reason="root writes into read-only folders")
def test_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        with pytest.raises(InputError, match=f"--out {ro / 'x' / 'o.json'}: cannot write in"):
            check_output_file(ro / "x" / "o.json", "--out")
        with pytest.raises(InputError, match="cannot write in"):
            check_output_dir(ro, "--out")
    finally:
        ro.chmod(stat.S_IRWXU)


def test_output_checks_create_nothing(tmp_path):
    check_output_file(tmp_path / "a" / "b" / "o.json", "--out")
    check_output_dir(tmp_path / "c" / "d", "--out")
    assert list(tmp_path.iterdir()) == []


def test_atomic_writes_name_the_users_path():
    if not Path("/proc/self").is_dir():
        pytest.skip("no /proc here")
    with pytest.raises(InputError, match=r"^/proc/o.json: cannot be written"):
        write_json("/proc/o.json", {})


# ----------------------------------------------------------------------------------------------
# Files honour the umask.

@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077])
def test_written_files_and_folders_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        write_json(tmp_path / "new" / "r.json", {"a": 1})
        write_npz(tmp_path / "p.npz", x=np.zeros(2))
    finally:
        os.umask(old)
    for path, mode in ((tmp_path / "new" / "r.json", 0o666), (tmp_path / "p.npz", 0o666),
                       (tmp_path / "new", 0o777)):
        assert stat.S_IMODE(path.stat().st_mode) == mode & ~umask, path


def test_converted_checkpoint_folders_follow_the_umask(tmp_path):
    from fsnet_testing import random_variables, tiny_config

    from fsnet_jax.checkpoint.io import save_checkpoint

    config = tiny_config()
    variables = random_variables(config)
    old = os.umask(0o022)
    try:
        out = save_checkpoint(tmp_path / "ckpt", config, variables)
    finally:
        os.umask(old)
    for path in [out, *out.rglob("*")]:
        want = 0o755 if path.is_dir() else 0o644
        assert stat.S_IMODE(path.stat().st_mode) == want, path


# ----------------------------------------------------------------------------------------------
# Inputs checked against each other.

def test_pool_scored_on_images_of_another_size(files, capsys):
    args = ["score", "--weights", files / "none.pth", "--image0", files / "tiny.png",
            "--image1", files / "b.png", "--fundamentals", files / "pool.npz"]
    code, err = run(capsys, *args)
    assert code == EXIT_BAD_INPUT
    assert f"built on a {W}x{H} image0, but --image0 is 1x1" in err
    assert "--allow-size-mismatch" in err
    code, err = run(capsys, *args, "--allow-size-mismatch")
    # Past the size check (a warning now), the next problem is the missing weights.
    assert code == EXIT_BAD_INPUT and "warning: " in err and "none.pth" in err


def test_matches_outside_the_images_warn_or_fail_with_strict(files, tmp_path, capsys):
    k0, k1 = np.load(files / "m.npz")["keypoints0"], np.load(files / "m.npz")["keypoints1"]
    k0 = k0.copy()
    k0[:3] = [[1e6, 5.0], [-40.0, 10.0], [20.0, -1e6]]
    np.savez(tmp_path / "far.npz", keypoints0=k0, keypoints1=k1)
    base = ["hypotheses", "--image0", files / "a.png", "--image1", files / "b.png", "--matches",
            tmp_path / "far.npz", "--num", "3", "--out", tmp_path / "p.npz"]
    code, err = run(capsys, *base)
    assert code == EXIT_OK and f"3 of {len(k0)} matches lie outside the images" in err
    code, err = run(capsys, *base, "--strict")
    assert code == EXIT_BAD_INPUT and "3 of" in err and "outside the images" in err


@pytest.mark.parametrize("command", ["hypotheses", "estimate", "build-pools"])
def test_nan_rows_are_dropped_and_counted_the_same_way(files, tmp_path, capsys, command):
    m = np.load(files / "m.npz")
    k0 = m["keypoints0"].copy()
    k0[[2, 7], 1] = np.nan
    if command == "build-pools":
        # A pairs dataset of one pair whose external matches have the NaN rows.
        from fsnet_jax.data.build_pools import BuildConfig, build_pair
        from fsnet_jax.data.pair import PairRecord

        (tmp_path / "matches").mkdir()
        np.savez(tmp_path / "matches" / "p.npz", keypoints0=k0, keypoints1=m["keypoints1"])
        K = np.loadtxt(files / "K.txt")
        record = PairRecord(name="p", image0_path=str(files / "a.png"),
                            image1_path=str(files / "b.png"), K0=K, K1=K, T_0to1=np.eye(4))
        with pytest.warns(UserWarning, match=f"dropped 2 of {len(k0)} matches"):
            res = build_pair(record, str(tmp_path / "bp"),
                             BuildConfig(num=3, matches_dir=str(tmp_path / "matches")))
        assert res["status"] == "done" and res["num_correspondences"] == len(k0) - 2
        return
    np.savez(tmp_path / "nan.npz", keypoints0=k0, keypoints1=m["keypoints1"])
    common = ["--image0", files / "a.png", "--image1", files / "b.png", "--matches",
              tmp_path / "nan.npz", "--out", tmp_path / ("o.npz" if command == "hypotheses"
                                                         else "o.json")]
    extra = ["--num", "3"] if command == "hypotheses" else ["--K0", files / "K.txt", "--K1",
                                                            files / "K.txt"]
    code, err = run(capsys, command, *common, *extra)
    assert code in (EXIT_OK, EXIT_NO_ANSWER), err
    assert f"dropped 2 of {len(k0)} matches with non-finite coordinates" in err
    if command == "hypotheses":
        from fsnet_jax.hypotheses import load_pool

        assert len(load_pool(tmp_path / "o.npz")["keypoints0"]) == len(k0) - 2
    else:
        assert json.loads((tmp_path / "o.json").read_text())["num_matches"] == len(k0) - 2


def test_unusable_arguments_are_refused(files, capsys):
    code, err = run(capsys, "hypotheses", "--image0", files / "a.png", "--image1",
                    files / "b.png", "--T-0to1", files / "K.txt", "--out", files / "x.npz")
    assert code == EXIT_BAD_INPUT and "--T-0to1 needs --K0 and --K1" in err
    code, err = run(capsys, "score", "--weights", files / "none.pth", "--image0",
                    files / "a.png", "--image1", files / "b.png", "--fundamentals",
                    files / "pool.npz", "--K0", files / "K.txt")
    assert code == EXIT_BAD_INPUT and "--K0 / --K1 serve --essentials only" in err


@pytest.mark.parametrize("version", [0, -1, 1.5, 99])
def test_pool_format_versions_are_integers_in_the_supported_range(files, tmp_path, capsys,
                                                                  version):
    pool = dict(np.load(files / "pool.npz"))
    pool["format_version"] = np.asarray(version)
    np.savez(tmp_path / "v.npz", **pool)
    code, err = run(capsys, "select", "--pool", tmp_path / "v.npz", "--method", "ransac")
    assert code == EXIT_BAD_INPUT and "format_version" in err and str(version) in err


# ----------------------------------------------------------------------------------------------
# Each message names its real cause.

def _estimate(files, tmp_path, capsys, *extra, K: np.ndarray | str | None = None):
    args = ["estimate", "--image0", files / "a.png", "--image1", files / "b.png",
            "--matches", files / "m.npz", "--out", tmp_path / "e.json", *extra]
    if K is not None:
        if isinstance(K, str):
            (tmp_path / "K.txt").write_text(K)
        else:
            np.savetxt(tmp_path / "K.txt", K)
        args += ["--K0", tmp_path / "K.txt", "--K1", files / "K.txt"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no NumPy overflow warning leaks
        return run(capsys, *args)


K_GOOD = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


@pytest.mark.parametrize("case,expect", [
    ("negative_threshold", "--threshold: expected a positive number of pixels, got -1.0"),
    ("zero_focal", "focal lengths must be positive, got fx=0"),
    ("negative_focal", "focal lengths must be positive, got fx=-500"),
    ("huge_K", "expected focal lengths and principal point within 1e+07 px"),
    ("focal_1e12", "intrinsics entries up to 1e+12 px"),
    ("nan_in_K", "holds nan at row 0, column 2"),
    ("text_K", "expected a 3x3 intrinsics of numbers"),
    ("eight_values", "expected a 3x3 intrinsics, got 8 values"),
])
def test_estimate_messages_name_the_cause(files, tmp_path, capsys, case, expect):
    K = K_GOOD.copy()
    extra: list = []
    if case == "negative_threshold":
        extra, K = ["--threshold", "-1"], None
    elif case == "zero_focal":
        K[0, 0] = 0
    elif case == "negative_focal":
        K[0, 0] = -500
    elif case == "huge_K":
        K = K * 1e300
        K[2] = [0, 0, 1]
    elif case == "focal_1e12":
        K[0, 0] = K[1, 1] = 1e12
    elif case == "nan_in_K":
        K[0, 2] = np.nan
    elif case == "text_K":
        K = "fx fy cx\n"
    elif case == "eight_values":
        K = "1 2 3 4 5 6 7 8\n"
    code, err = _estimate(files, tmp_path, capsys, *extra, K=K)
    assert code == EXIT_BAD_INPUT and expect in err, err
    if case != "negative_threshold":
        assert "--K0" in err and "m.npz" not in err  # the intrinsics, not the matches
    else:
        assert "m.npz" not in err
    assert not (tmp_path / "e.json").exists()


def test_text_file_named_npz(files, tmp_path, capsys):
    (tmp_path / "m.npz").write_text("0 0 1 1\n")
    code, err = run(capsys, "estimate", "--image0", files / "a.png", "--image1", files / "b.png",
                    "--matches", tmp_path / "m.npz", "--out", tmp_path / "e.json")
    assert code == EXIT_BAD_INPUT
    assert "not an .npz archive (the file is text)" in err and "allow_pickle" not in err
    code, err = run(capsys, "select", "--pool", tmp_path / "m.npz", "--method", "ransac")
    assert code == EXIT_BAD_INPUT and "not an .npz archive" in err


@pytest.mark.parametrize("command", ["estimate", "hypotheses"])
def test_folder_given_as_an_image(files, tmp_path, capsys, command):
    code, err = run(capsys, command, "--image0", files / "folder", "--image1", files / "b.png",
                    "--out", tmp_path / ("o.json" if command == "estimate" else "o.npz"))
    assert code == EXIT_BAD_INPUT and "is a folder; expected an image file" in err
    assert "does not exist" not in err


def test_a_pool_of_num_zero(files, tmp_path, capsys):
    code, err = run(capsys, "hypotheses", "--image0", files / "a.png", "--image1",
                    files / "b.png", "--matches", files / "m.npz", "--num", "0", "--out",
                    tmp_path / "p.npz")
    assert code == EXIT_BAD_INPUT and "--num: expected at least 1 hypothesis, got 0" in err
    from fsnet_jax.hypotheses import generate_pool

    m = np.load(files / "m.npz")
    pool = generate_pool(m["keypoints0"], m["keypoints1"], num=0)
    assert pool["empty_reason"] == "none_requested"


# ----------------------------------------------------------------------------------------------
# No answer: exit 1.

def test_select_on_an_empty_pool_exits_1(files, tmp_path, capsys):
    m = np.load(files / "m.npz")
    np.savez(tmp_path / "few.npz", keypoints0=m["keypoints0"][:4],
             keypoints1=m["keypoints1"][:4])
    assert main(["hypotheses", "--image0", files / "a.png", "--image1", files / "b.png",
                 "--matches", tmp_path / "few.npz", "--out", tmp_path / "empty.npz"]) == 0
    capsys.readouterr()
    code = main(["select", "--pool", str(tmp_path / "empty.npz"), "--method", "magsac",
                 "--out", str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert code == EXIT_NO_ANSWER
    assert "nothing to select" in err and "too_few_correspondences" in err
    record = json.loads((tmp_path / "s.json").read_text())
    assert record["failure_reason"] == "empty pool (too_few_correspondences)"


def test_estimate_that_finds_no_model_exits_1(
        files, tmp_path, capsys):
    m = np.load(files / "m.npz")
    np.savez(tmp_path / "few.npz", keypoints0=m["keypoints0"][:5],
             keypoints1=m["keypoints1"][:5])
    code, err = run(capsys, "estimate", "--image0", files / "a.png", "--image1",
                    files / "b.png", "--matches", tmp_path / "few.npz", "--out",
                    tmp_path / "e.json")
    assert code == EXIT_NO_ANSWER and "estimation failed" in err
    record = json.loads((tmp_path / "e.json").read_text())
    assert record["success"] is False and "total" in record["timings"]
    # The estimator's first call in this process (whichever test made it) compiles apart.
    assert ("compile" in record["timings"]) == ("first call's numba compilation" in err)

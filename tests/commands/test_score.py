"""`fsnet-jax score` and `fsnet-jax convert` end to end with the official-format fixture."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from fsnet_testing import official_fixture, random_fundamentals, random_images

from fsnet_jax.cli import main

W, H = 160, 120
K = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    a, b = random_images(W, seed=3, height=H)
    cv2.imwrite(str(d / "a.png"), cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(d / "b.jpg"), cv2.cvtColor(b, cv2.COLOR_RGB2BGR))
    fs = random_fundamentals(5, seed=4, size=float(W)).astype(np.float64)
    fs[3] = np.nan
    np.save(d / "F.npy", fs)
    np.savetxt(d / "K.txt", K)
    return d


@pytest.fixture(scope="module")
def weights():
    return str(official_fixture() / "fsnet_random_weights.pth")


def run_cli(*args: str) -> int:
    return main([str(a) for a in args])


def test_score_writes_predictions_and_plot(pair_files, weights, capsys):
    d = pair_files
    rc = run_cli("score", "--weights", weights, "--image0", d / "a.png", "--image1",
                 d / "b.jpg", "--fundamentals", d / "F.npy", "--out", d / "r.json", "--plot",
                 d / "lines.png", "--no-progress")
    out, err = capsys.readouterr()
    assert rc == 0
    assert "best hypothesis" in out and "not finite" in err
    res = json.loads((d / "r.json").read_text())
    pred = np.array([[np.nan if v is None else v for v in row] for row in res["predictions"]])
    assert pred.shape == (5, 2) and np.isnan(pred[3]).all()
    assert np.isfinite(np.delete(pred, 3, 0)).all()
    assert res["best"]["index"] == int(np.nanargmin(pred.max(axis=1)))
    plot = cv2.imread(str(d / "lines.png"))
    assert plot.shape[1] == 2 * W + 20 and plot.shape[0] == H
    assert not list(d.glob(".*tmp"))  # nothing half-written left behind


def test_score_essentials_equals_fundamentals(pair_files, weights, tmp_path):
    d = pair_files
    fs = np.load(d / "F.npy")[[0, 1, 2, 4]]
    es = K.T @ fs @ K
    np.save(tmp_path / "E.npy", es)
    np.save(tmp_path / "F.npy", fs)
    common = ["score", "--weights", weights, "--image0", d / "a.png", "--image1", d / "b.jpg",
              "--no-progress"]
    assert run_cli(*common, "--essentials", tmp_path / "E.npy", "--K0", d / "K.txt", "--K1",
                   d / "K.txt", "--out", tmp_path / "e.json") == 0
    assert run_cli(*common, "--fundamentals", tmp_path / "F.npy", "--out",
                   tmp_path / "f.json") == 0
    e = json.loads((tmp_path / "e.json").read_text())["predictions"]
    f = json.loads((tmp_path / "f.json").read_text())["predictions"]
    np.testing.assert_allclose(e, f, atol=1e-4)


def test_score_reads_a_pool(pair_files, weights, tmp_path):
    from fsnet_jax.hypotheses import generate_pool, save_pool

    rng = np.random.default_rng(5)
    pts = rng.uniform([-1, -1, 4], [1, 1, 8], (60, 3))
    R = cv2.Rodrigues(np.array([0.02, 0.1, 0.0]))[0]
    t = np.array([0.5, 0.0, 0.1])
    x0 = pts @ K.T
    x1 = (pts @ R.T + t) @ K.T
    pool = generate_pool(x0[:, :2] / x0[:, 2:], x1[:, :2] / x1[:, 2:], kind="fundamental",
                         num=12, seed=0)
    save_pool(tmp_path / "pool.npz", pool)
    d = pair_files
    assert run_cli("score", "--weights", weights, "--image0", d / "a.png", "--image1",
                   d / "b.jpg", "--fundamentals", tmp_path / "pool.npz", "--out",
                   tmp_path / "r.json", "--no-progress") == 0
    assert json.loads((tmp_path / "r.json").read_text())["num_hypotheses"] == 12


@pytest.mark.parametrize("given", ["--K0", "--K1"])
def test_one_intrinsics_without_the_other_is_refused(pair_files, weights, tmp_path, capsys,
                                                     given):
    # With an essential pool that holds its own K0 and K1, one flag alone used to be ignored.
    from fsnet_jax.hypotheses import generate_pool, save_pool

    rng = np.random.default_rng(5)
    x0 = rng.uniform([0, 0], [W, H], (40, 2))
    pool = generate_pool(x0, x0 + rng.normal(0, 1, x0.shape), kind="essential", num=4, seed=0,
                         K0=K, K1=K)
    save_pool(tmp_path / "pool.npz", pool)
    d = pair_files
    assert run_cli("score", "--weights", weights, "--image0", d / "a.png", "--image1",
                   d / "b.jpg", "--essentials", tmp_path / "pool.npz", given, d / "K.txt",
                   "--no-progress") == 2
    assert "--K0 and --K1: give both intrinsics or neither" in capsys.readouterr().err


def test_convert_then_score_with_the_directory(pair_files, weights, tmp_path):
    d = pair_files
    out = tmp_path / "converted"
    # The installed console script, as a user runs it.
    exe = [sys.executable, "-m", "fsnet_jax.cli"]
    subprocess.run([*exe, "convert", weights, str(out)], check=True, capture_output=True)
    assert (out / "config.json").is_file() and (out / "variables").is_dir()
    again = subprocess.run([*exe, "convert", weights, str(out)], capture_output=True, text=True)
    assert again.returncode == 2 and "already exists" in again.stderr
    fs = np.load(d / "F.npy")[:3]
    np.save(tmp_path / "F.npy", fs)
    common = ["score", "--image0", d / "a.png", "--image1", d / "b.jpg", "--fundamentals",
              tmp_path / "F.npy", "--no-progress"]
    assert run_cli(*common, "--weights", out, "--out", tmp_path / "dir.json") == 0
    assert run_cli(*common, "--weights", weights, "--out", tmp_path / "pth.json") == 0
    assert (json.loads((tmp_path / "dir.json").read_text())["predictions"]
            == json.loads((tmp_path / "pth.json").read_text())["predictions"])


@pytest.mark.parametrize("case", ["missing_image", "corrupt_image", "bad_shape", "bad_weights",
                                  "essentials_without_K", "bad_plot_name"])
def test_bad_input_is_a_clear_error(pair_files, weights, tmp_path, capsys, case):
    d = pair_files
    args = {"--weights": weights, "--image0": d / "a.png", "--image1": d / "b.jpg",
            "--fundamentals": d / "F.npy"}
    expect = ""
    if case == "missing_image":
        args["--image0"], expect = tmp_path / "nope.png", "nope.png"
    elif case == "corrupt_image":
        (tmp_path / "bad.png").write_bytes(b"not a png")
        args["--image1"], expect = tmp_path / "bad.png", "could not be decoded"
    elif case == "bad_shape":
        np.save(tmp_path / "F.npy", np.zeros((4, 3)))
        args["--fundamentals"], expect = tmp_path / "F.npy", "[N, 3, 3]"
    elif case == "bad_weights":
        (tmp_path / "w.pth").write_bytes(b"garbage")
        args["--weights"], expect = tmp_path / "w.pth", "w.pth"
    elif case == "essentials_without_K":
        del args["--fundamentals"]
        args["--essentials"], expect = d / "F.npy", "--K0"
    elif case == "bad_plot_name":
        args["--plot"], expect = tmp_path / "lines.gif", ".jpg or .png"
    flat = [str(x) for kv in args.items() for x in kv]
    assert run_cli("score", *flat, "--no-progress") == 2
    err = capsys.readouterr().err
    assert "error:" in err and expect in err

"""`fsnet-jax estimate` end to end: matches file and SIFT, JSON and plot, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np

from fsnet_jax.cli import main
from fsnet_jax.data.synthetic_matches import synthetic_pair
from fsnet_jax.geometry.two_view import rotation_error_deg, translation_error_deg


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fsnet_jax.cli", "estimate", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def _cli_in_process(*args, cwd, monkeypatch) -> int:
    # The command's own entry point in this process: a subprocess would import the stack and
    # load (or, in a fresh checkout, compile) the estimator's numba functions again.
    monkeypatch.chdir(cwd)
    return main(["estimate", *map(str, args)])


def _texture(seed: int, size=(480, 640)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (size[0] // 8, size[1] // 8, 3)).astype(np.uint8)
    return cv2.resize(small, size[::-1], interpolation=cv2.INTER_CUBIC)


def test_estimate_with_matches_writes_pose_and_plot(tmp_path, monkeypatch):
    pair = synthetic_pair(np.random.default_rng(1), 150, 0.4)
    np.savez(tmp_path / "m.npz", keypoints0=pair["kpts0"], keypoints1=pair["kpts1"],
             scores=np.random.default_rng(0).uniform(size=150))
    for name, K in (("Ka.txt", pair["K0"]), ("Kb.txt", pair["K1"])):
        np.savetxt(tmp_path / name, K)
    for name, seed in (("a.png", 0), ("b.png", 1)):
        cv2.imwrite(str(tmp_path / name), _texture(seed))
    code = _cli_in_process("--image0", "a.png", "--image1", "b.png", "--matches", "m.npz",
                           "--K0", "Ka.txt", "--K1", "Kb.txt", "--seed", 3, "--out", "r.json",
                           "--plot", "p.jpg", cwd=tmp_path, monkeypatch=monkeypatch)
    assert code == 0
    out = json.loads((tmp_path / "r.json").read_text())
    assert out["success"] and out["kind"] == "E" and out["seed"] == 3
    err = max(rotation_error_deg(np.array(out["R"]), pair["R"]),
              translation_error_deg(np.array(out["t"]), pair["t"]))
    assert err < 3.0
    assert len(out["inlier_mask"]) == 150 and out["num_matches"] == 150
    plot = cv2.imread(str(tmp_path / "p.jpg"))
    assert plot is not None and plot.shape[1] > 2 * 640


def test_estimate_with_sift_fundamental(tmp_path, monkeypatch):
    img = _texture(5)
    H = np.array([[1.0, 0.02, 12.0], [-0.01, 1.0, 5.0], [0.0, 0.0, 1.0]])
    cv2.imwrite(str(tmp_path / "a.png"), img)
    cv2.imwrite(str(tmp_path / "b.png"), cv2.warpPerspective(img, H, img.shape[1::-1]))
    code = _cli_in_process("--image0", "a.png", "--image1", "b.png", "--out", "r.json",
                           cwd=tmp_path, monkeypatch=monkeypatch)
    # A homography makes F degenerate, but the command still writes a complete record.
    out = json.loads((tmp_path / "r.json").read_text())
    assert code in (0, 1) and out["kind"] == "F" and out["matches"] == "SIFT"
    assert out["num_matches"] > 20


def test_estimate_errors_name_the_argument(tmp_path):
    run = _cli("--image0", "a.png", "--image1", "b.png", "--out", "r.json",
               "--method", "fsnet", cwd=tmp_path)
    assert run.returncode == 2 and "--weights" in run.stderr
    np.savez(tmp_path / "m.npz", keypoints0=np.full((10, 2), np.nan),
             keypoints1=np.zeros((10, 2)))
    cv2.imwrite(str(tmp_path / "a.png"), _texture(0))
    run = _cli("--image0", "a.png", "--image1", "a.png", "--matches", "m.npz", "--out",
               "r.json", cwd=tmp_path)
    # NaN rows are dropped and counted (as hypotheses and build-pools do); none is left, so
    # the estimate finds no model: exit 1, the JSON says why.
    assert run.returncode == 1 and "m.npz: dropped 10 of 10 matches" in run.stderr
    assert "fewer than 7 correspondences (0)" in json.loads(
        (tmp_path / "r.json").read_text())["failure_reason"]


def test_estimate_magsac_does_not_read_the_weights(tmp_path, monkeypatch, capsys):
    # MAGSAC++ alone never uses FSNet: --weights is not read (a missing file is no error), and
    # the record says no weights were used.
    pair = synthetic_pair(np.random.default_rng(3), 60, 0.2, calibrated=False)
    np.savez(tmp_path / "m.npz", keypoints0=pair["kpts0"], keypoints1=pair["kpts1"])
    for name, seed in (("a.png", 0), ("b.png", 1)):
        cv2.imwrite(str(tmp_path / name), _texture(seed, (48, 64)))
    code = _cli_in_process("--image0", "a.png", "--image1", "b.png", "--matches", "m.npz",
                           "--weights", "missing.pth", "--out", "r.json", cwd=tmp_path,
                           monkeypatch=monkeypatch)
    assert code == 0
    assert "--weights missing.pth is not used by --method magsac" in capsys.readouterr().err
    out = json.loads((tmp_path / "r.json").read_text())
    assert out["success"] and out["kind"] == "F" and out["weights"] is None

"""The `hypotheses` command (and `select` reading the pools it writes)."""

import json

import cv2
import numpy as np
import pytest
from geometry_synthetic import make_scene

from fsnet_jax.cli import build_parser
from fsnet_jax.errors import InputError
from fsnet_jax.hypotheses import load_pool, read_pool_index


def _run(argv):
    args = build_parser().parse_args([str(a) for a in argv])
    return args.func(args)


def _write_pair(tmp_path):
    s = make_scene(3, n=120, noise_px=0.5, outlier_ratio=0.2)
    img = (np.random.default_rng(0).uniform(0, 255, (480, 640))).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    cv2.imwrite(str(tmp_path / "b.png"), img)
    np.savetxt(tmp_path / "KA.txt", s.K0)
    np.savetxt(tmp_path / "KB.txt", s.K1)
    np.savetxt(tmp_path / "T.txt", s.T)
    np.savez(tmp_path / "m.npz", keypoints0=s.kpts0, keypoints1=s.kpts1)
    return s


def test_hypotheses_then_select_commands(tmp_path, capsys):
    _write_pair(tmp_path)
    pool_path = tmp_path / "pools" / "pair.npz"
    common = ["--image0", tmp_path / "a.png", "--image1", tmp_path / "b.png",
              "--K0", tmp_path / "KA.txt", "--K1", tmp_path / "KB.txt",
              "--T-0to1", tmp_path / "T.txt", "--matches", tmp_path / "m.npz"]
    assert _run(["hypotheses", *common, "--num", 40, "--seed", 2, "--out", pool_path,
                 "--index"]) == 0
    assert "40 fundamental hypotheses from 120 correspondences" in capsys.readouterr().out
    pool = load_pool(pool_path)
    assert pool["fundamentals"].shape == (40, 3, 3) and pool["err_R"].shape == (40,)
    assert pool["image0"].endswith("a.png") and tuple(pool["image_shape0"]) == (480, 640)
    assert read_pool_index(pool_path.parent)[0]["file"] == "pair.npz"

    e_path = tmp_path / "e.npz"
    assert _run(["hypotheses", *common, "--kind", "essential", "--num", 30, "--add-gt",
                 "--out", e_path]) == 0
    capsys.readouterr()
    e_pool = load_pool(e_path)
    assert e_pool["kind"] == "essential" and e_pool["gt_index"] == 29

    for method in ("ransac", "magsac"):
        out = tmp_path / f"sel_{method}.json"
        assert _run(["select", "--pool", pool_path, "--method", method, "--out", out]) == 0
        printed = json.loads(capsys.readouterr().out)
        written = json.loads(out.read_text())
        assert printed == written
        assert set(written) >= {"index", "R", "t", "err_R", "err_t"}
        assert np.asarray(written["R"]).shape == (3, 3) and len(written["t"]) == 3
        assert written["refined"] in (True, False)
    assert _run(["select", "--pool", e_path, "--method", "magsac", "--no-refine"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["refined"] is False and printed["err_R"] < 10


def test_hypotheses_with_sift_and_empty_pools(tmp_path, capsys):
    rng = np.random.default_rng(1)
    tex = cv2.resize(rng.uniform(0, 255, (60, 80)).astype(np.float32), (320, 240))
    cv2.imwrite(str(tmp_path / "a.png"), tex.astype(np.uint8))
    shifted = np.roll(tex, 7, axis=1).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "b.png"), shifted)
    out = tmp_path / "sift.npz"
    assert _run(["hypotheses", "--image0", tmp_path / "a.png", "--image1", tmp_path / "b.png",
                 "--num", 20, "--max-keypoints", 300, "--out", out]) == 0
    assert "(SIFT)" in capsys.readouterr().out
    pool = load_pool(out)
    assert len(pool["keypoints0"]) > 7 and "K0" not in pool
    # Blank images: no correspondences, an empty pool written and reported, no exception.
    blank = np.zeros((64, 64), np.uint8)
    cv2.imwrite(str(tmp_path / "blank.png"), blank)
    empty_out = tmp_path / "empty.npz"
    assert _run(["hypotheses", "--image0", tmp_path / "blank.png", "--image1",
                 tmp_path / "blank.png", "--out", empty_out]) == 0
    assert "empty: too_few_correspondences" in capsys.readouterr().out
    assert _run(["select", "--pool", empty_out, "--method", "ransac"]) == 1  # no answer
    assert json.loads(capsys.readouterr().out)["index"] == -1


def test_commands_reject_bad_input_with_named_files(tmp_path):
    _write_pair(tmp_path)
    base = ["hypotheses", "--image0", tmp_path / "a.png", "--image1", tmp_path / "b.png",
            "--out", tmp_path / "o.npz"]
    (tmp_path / "K_bad.txt").write_text("1 2 3\n4 5 6\n")
    with pytest.raises(InputError, match="K_bad.txt"):
        _run([*base, "--K0", tmp_path / "K_bad.txt", "--K1", tmp_path / "KB.txt"])
    with pytest.raises(InputError, match="--K0 and --K1"):
        _run([*base, "--K0", tmp_path / "KA.txt"])
    with pytest.raises(InputError, match="essential"):
        _run([*base, "--kind", "essential"])
    with pytest.raises(InputError, match="nothere.png"):
        _run(["hypotheses", "--image0", tmp_path / "nothere.png", "--image1",
              tmp_path / "b.png", "--out", tmp_path / "o.npz"])
    with pytest.raises(InputError, match="nopool.npz"):
        _run(["select", "--pool", tmp_path / "nopool.npz", "--method", "ransac"])
    assert not (tmp_path / "o.npz").exists()


def test_hypotheses_reads_depth_for_re1(tmp_path, capsys):
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    s = make_scene(4, n=40, noise_px=0.3, K0=K, K1=K)
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((48, 64), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((48, 64), np.uint8))
    np.savetxt(tmp_path / "K.txt", K)
    np.savetxt(tmp_path / "T.txt", s.T.reshape(1, 16))  # 16 values on one line are accepted
    np.savez(tmp_path / "m.npz", keypoints0=s.kpts0, keypoints1=s.kpts1)
    cv2.imwrite(str(tmp_path / "d0.png"), np.full((48, 64), 6000, np.uint16))  # millimetres
    np.save(tmp_path / "d1.npy", np.full((48, 64), 6.0))
    base = ["hypotheses", "--image0", tmp_path / "a.png", "--image1", tmp_path / "b.png",
            "--K0", tmp_path / "K.txt", "--K1", tmp_path / "K.txt", "--T-0to1", tmp_path / "T.txt",
            "--matches", tmp_path / "m.npz", "--num", 10, "--add-gt", "--name", "pair"]
    assert _run([*base, "--depth0", tmp_path / "d0.png", "--out", tmp_path / "p.npz"]) == 0
    pool = load_pool(tmp_path / "p.npz")
    assert pool["re1"].shape == (10,) and pool["re1"][pool["gt_index"]] < 1e-3
    assert _run([*base, "--depth0", tmp_path / "d0.png", "--depth1", tmp_path / "d1.npy",
                 "--out", tmp_path / "q.npz"]) == 0
    np.testing.assert_allclose(load_pool(tmp_path / "q.npz")["re1"], pool["re1"], rtol=1e-5)
    (tmp_path / "bad.npy").write_text("x")
    with pytest.raises(InputError, match="bad.npy"):
        _run([*base, "--depth0", tmp_path / "bad.npy", "--out", tmp_path / "r.npz"])


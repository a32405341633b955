"""`evaluate.py` end to end: a tiny synthetic pairs file with the official fixture checkpoint gives
every method, split and output format; bad pairs are reported and skipped; the embedded default
runs without weights."""

import json
import shutil

import numpy as np
import pytest
from fsnet_testing import official_fixture

from fsnet_jax.atomic_io import write_npz
from fsnet_jax.data import layouts, readers
from fsnet_jax.data.pair import load_depth
from fsnet_jax.data.synthetic import SynthConfig
from fsnet_jax.evaluation.cli import find_training_export, main
from fsnet_jax.geometry.dense_correspondences import dense_correspondences

METHODS = ("ransac", "magsac", "fsnet", "fsnet_corresp_filter", "fsnet_candidate_filter")
SPLITS = ("0-100", "100-inf", "all")
KEYS = {"mAA_R", "mAA_t", "mAA_max", "AUC@5", "AUC@10", "AUC@20", "median_R", "median_t", "pairs"}


def _matches(record, n, rng, noise_px=0.1, outliers=0.1):
    """A matcher's output: dense ground truth with pixel noise and a share of random outliers."""
    k0, k1 = dense_correspondences(load_depth(record.depth0_path), record.K0, record.K1,
                                   record.T_0to1, depth1=load_depth(record.depth1_path), step=2)
    pick = rng.choice(len(k0), size=min(n, len(k0)), replace=False)
    k0, k1 = k0[pick], k1[pick] + rng.normal(0, noise_px, (len(pick), 2))
    bad = rng.random(len(pick)) < outliers
    k1[bad] = rng.uniform([0, 0], [160, 120], (int(bad.sum()), 2))
    return k0, k1


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """4 good pairs (one with > 100 matches), one whose image is missing, one whose matches file
    is corrupt."""
    root = tmp_path_factory.mktemp("eval_pairs")
    layouts.write_synthetic(root, "pairs", 2, 2, SynthConfig(image_size=(160, 120)), seed=3,
                            progress=False)
    pairs = root / "pairs_with_gt.txt"
    lines = pairs.read_text().splitlines()
    fields = lines[0].split()
    missing = " ".join([fields[0], fields[0].rsplit("/", 1)[0] + "/99.jpg"] + fields[2:])
    swapped = " ".join([fields[1], fields[0]] + fields[2:])
    pairs.write_text("\n".join(lines + [missing, swapped]) + "\n")
    records = readers.read_pairs_file(pairs, root / "images", root / "depth")
    rng = np.random.default_rng(0)
    for i, r in enumerate(records[:4]):
        k0, k1 = _matches(r, 150 if i == 0 else 60, rng)
        write_npz(root / "matches" / f"{r.name}.npz", keypoints0=k0, keypoints1=k1,
                  scores=rng.uniform(0.5, 1.0, len(k0)))
    corrupt = root / "matches" / f"{records[5].name}.npz"
    corrupt.write_bytes(b"this is not an npz file")
    return root, records


def test_end_to_end_with_the_fixture_checkpoint(dataset, tmp_path, capsys):
    root, records = dataset
    weights = official_fixture() / "fsnet_random_weights.pth"
    out = tmp_path / "out" / "results.json"
    rc = main(["--pairs-file", str(root / "pairs_with_gt.txt"), "--images", str(root / "images"),
               "--matches", str(root / "matches"), "--num", "20", "--weights", str(weights),
               "--cache", str(tmp_path / "cache"), "--out", str(out), "--analysis", "all",
               "--workers", "1", "--seed", "7", "--no-progress"])
    printed = capsys.readouterr().out
    assert rc == 0
    result = json.loads(out.read_text())
    assert set(result["methods"]) == set(METHODS)
    for m in METHODS:
        assert set(result["methods"][m]) == set(SPLITS)
        for split in SPLITS:
            assert set(result["methods"][m][split]) == KEYS
        assert result["methods"][m]["all"]["pairs"] == 4
        assert result["methods"][m]["100-inf"]["pairs"] == 1
        assert 0.0 <= result["methods"][m]["all"]["mAA_max"] <= 1.0
    # The missing image and the corrupt matches file are reported and skipped.
    assert result["pairs_evaluated"] == 4
    assert result["skipped"][records[4].name]["reason"] == "missing image"
    assert result["skipped"][records[5].name]["reason"] == "corrupt matches"
    assert records[4].name in printed and "corrupt matches" in printed
    # Per-pair selections and errors, run metadata, timings.
    pair = result["pairs"][0]
    assert set(pair["methods"]) == set(METHODS) and pair["num_hypotheses"] == 20
    assert pair["methods"]["magsac"]["err_R"] is not None
    assert len(pair["methods"]["fsnet"]["R"]) == 3
    meta = result["metadata"]
    assert meta["seed"] == 7 and "commit" in meta["git"] and meta["candidate_k"] == 10
    assert meta["model_config"]["image_size"] == 256
    timing = result["timing"]
    assert timing["fsnet_hypotheses_scored"] == 80 and timing["fsnet_per_hypothesis_ms"] > 0
    assert set(timing["methods"]) == set(METHODS)
    # Markdown and LaTeX tables beside the JSON, and the terminal table.
    md = (tmp_path / "out" / "results.md").read_text()
    tex = (tmp_path / "out" / "results.tex").read_text()
    for label in ("RANSAC", "MAGSAC++", "FSNet (F)", "w/ Corresp. filter", "w/ Candidate filter"):
        assert label in md and label in printed
        assert label.replace("++", "{+}{+}") in tex
    for split in ("0-100", "100-Inf", "All"):
        assert split in md and split in tex
    assert "\\toprule" in tex and "\\bottomrule" in tex
    # Every analysis has its summary and plot; dense criteria come from the pairs' depth.
    for name in ("failure", "oracle", "correspondences", "candidate_sweep", "top5"):
        plot = result["analyses"][name]["plot"]
        assert plot and (tmp_path / "out" / f"results_{name}.png").stat().st_size > 1000
    assert set(result["analyses"]["oracle"]) >= {"gt_pose", "sed", "re1", "epipolar", "magsac"}
    assert result["analyses"]["candidate_sweep"]["k"][-1] == 20
    assert result["analyses"]["top5"]["pairs"] == 4
    gt = result["analyses"]["oracle"]["gt_pose"]["mAA_max"]
    assert all(gt >= result["methods"][m]["all"]["mAA_max"] - 0.1 for m in METHODS)

    # The same pools again through --pools, correspondence methods only: the same numbers.
    pools = result["metadata"]["source"]["pools"]
    out2 = tmp_path / "again.json"
    assert main(["--pools", pools, "--methods", "ransac", "magsac", "--out", str(out2),
                 "--train-workdir", str(tmp_path / "none"), "--no-progress"]) == 0
    again = json.loads(out2.read_text())
    assert again["methods"] == {m: result["methods"][m] for m in ("ransac", "magsac")}


def test_default_benchmark_runs_without_weights(tmp_path, capsys):
    out = tmp_path / "default.json"
    rc = main(["--cache", str(tmp_path / "cache"), "--synthetic-scenes", "1",
               "--synthetic-pairs-per-scene", "2", "--num", "16", "--out", str(out),
               "--train-workdir", str(tmp_path / "no_run"), "--analysis", "failure",
               "--analysis", "top5", "--workers", "1", "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 0
    result = json.loads(out.read_text())
    assert list(result["methods"]) == ["ransac", "magsac"]
    assert result["metadata"]["source"]["source"] == "synthetic_benchmark"
    assert result["pairs_evaluated"] + len(result["skipped"]) == 2
    assert "failure" in result["analyses"] and "top5" not in result["analyses"]
    assert "need FSNet weights" in captured.err
    assert "MAGSAC++" in captured.out
    # Cached: a second run generates nothing and gives the same table.
    shutil.move(out, tmp_path / "first.json")
    assert main(["--cache", str(tmp_path / "cache"), "--synthetic-scenes", "1",
                 "--synthetic-pairs-per-scene", "2", "--num", "16", "--out", str(out),
                 "--train-workdir", str(tmp_path / "no_run"), "--no-progress"]) == 0
    second = json.loads(out.read_text())
    assert second["methods"] == result["methods"]
    assert second["metadata"]["source"]["build_summary"]["already_done"] == 2


def test_bad_arguments_exit_2_with_a_message(tmp_path, capsys):
    assert main(["--pairs", "x.txt", "--train-workdir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--pairs is deprecated; use --pairs-file" in err and "x.txt" in err
    assert main(["--dataset", "scannet", "--train-workdir", str(tmp_path)]) == 2
    assert "--dataset scannet needs --root" in capsys.readouterr().err
    assert main(["--methods", "fsnet", "--train-workdir", str(tmp_path / "none")]) == 2
    assert "--weights" in capsys.readouterr().err
    assert main(["--pools", str(tmp_path), "--train-workdir", str(tmp_path)]) == 2
    assert "pools.json" in capsys.readouterr().err


@pytest.mark.parametrize("flags", [["--root"], ["--matches"], ["--index"], ["--images"],
                                   ["--depth"], ["--intrinsics"], ["--overlap", "0.1", "0.9"],
                                   ["--max-pairs-per-scene", "2"], ["--depth-suffix", ".npy"]])
def test_dataset_flags_without_a_dataset_are_refused(flags, tmp_path, capsys):
    # They used to be ignored: the embedded synthetic benchmark ran instead.
    value = flags[1:] or [str(tmp_path)]
    assert main([flags[0], *value, "--cache", str(tmp_path / "cache"), "--synthetic-scenes", "1",
                 "--synthetic-pairs-per-scene", "1", "--num", "8", "--methods", "ransac",
                 "--train-workdir", str(tmp_path / "none"), "--no-progress"]) == 2
    assert f"{flags[0]}: needs --dataset (or --pairs-file)" in capsys.readouterr().err
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("flags", [["--num", "8"], ["--matches"], ["--root"], ["--index"],
                                   ["--overlap", "0.1", "0.9"], ["--max-pairs-per-scene", "2"],
                                   ["--seed", "1"], ["--workers", "1"]])
def test_pools_refuse_the_flags_that_build_pools(flags, tmp_path, capsys):
    value = flags[1:] or [str(tmp_path)]
    assert main(["--pools", str(tmp_path), flags[0], *value,
                 "--train-workdir", str(tmp_path / "none")]) == 2
    assert f"{flags[0]}: not used with --pools" in capsys.readouterr().err
    # Their defaults are not refused: --pools alone gets as far as reading the (absent) pools.
    assert main(["--pools", str(tmp_path), "--train-workdir", str(tmp_path / "none")]) == 2
    assert "pools.json" in capsys.readouterr().err


def test_training_export_is_found_in_the_workdir(tmp_path):
    assert find_training_export(tmp_path / "absent") is None
    assert find_training_export(tmp_path) is None
    for name in ("model_last", "model_best"):
        (tmp_path / name / "variables").mkdir(parents=True)
        (tmp_path / name / "config.json").write_text("{}")
        assert find_training_export(tmp_path) == tmp_path / name  # the best wins


@pytest.mark.parametrize("layout,kind", [("scannet", "essential"), ("megadepth", "fundamental")])
def test_loftr_layouts(layout, kind, tmp_path):
    root = tmp_path / layout
    layouts.write_synthetic(root, layout, 1, 2, SynthConfig(image_size=(160, 120)), seed=5,
                            progress=False)
    index = root / ("index" if layout == "scannet" else "scene_info")
    out = tmp_path / "r.json"
    assert main(["--dataset", layout, "--root", str(root), "--index", str(index), "--kind", kind,
                 "--num", "16", "--cache", str(tmp_path / "cache"), "--out", str(out),
                 "--train-workdir", str(tmp_path / "none"), "--workers", "1",
                 "--no-progress"]) == 0
    result = json.loads(out.read_text())
    assert result["pairs_evaluated"] == 2 and result["metadata"]["kind"] == kind
    assert result["metadata"]["candidate_k"] == (20 if kind == "essential" else 10)
    assert all(p["kind"] == kind for p in result["pairs"])
    assert result["methods"]["magsac"]["all"]["pairs"] == 2

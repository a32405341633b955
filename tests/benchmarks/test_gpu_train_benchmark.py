"""benchmarks/gpu_train.py: it refuses the CPU backend and bad arguments before any work, and
summarises a finished run's files (the first logged window, compilation, left out)."""

from __future__ import annotations

import json

import jax
import pytest
from fsnet_testing import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("gpu_train")


def test_summarise_a_finished_run(bench, tmp_path):
    rows = [{"step": 25, "loss": 3.0, "steps_per_s": 0.1, "pairs_per_s": 3.2,
             "input_wait_share": 0.9},
            {"step": 50, "loss": 2.0, "steps_per_s": 4.0, "pairs_per_s": 128.0,
             "input_wait_share": 0.2},
            {"step": 50, "val_maa": 0.01},
            {"step": 75, "loss": 1.5, "steps_per_s": 6.0, "pairs_per_s": 192.0,
             "input_wait_share": 0.1},
            {"step": 100, "loss": 1.0, "steps_per_s": 5.0, "pairs_per_s": 160.0,
             "input_wait_share": 0.3},
            {"step": 100, "val_maa": 0.03}]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "train_summary.json").write_text(json.dumps(
        {"step": 100, "train_pairs": 320, "val_pairs": 40, "devices": 1,
         "peak_device_memory_mib": 20480.0}))
    split = {"fsnet": {"mAA_max": 0.02}, "magsac": {"mAA_max": 0.2}, "oracle": {"mAA_max": 0.4}}
    (tmp_path / "report.json").write_text(json.dumps({"splits": {"0-25": split, "all": split}}))
    s = bench.summarise(tmp_path)
    assert s["steps_per_s_median"] == 5.0 and s["pairs_per_s_median"] == 160.0
    assert s["input_wait_share_median"] == pytest.approx(0.2)
    assert s["peak_device_memory_mib"] == 20480.0
    assert s["validations"] == [{"step": 50, "val_maa": 0.01}, {"step": 100, "val_maa": 0.03}]
    assert s["test_maa"]["all"] == {"fsnet": 0.02, "magsac": 0.2}


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="checks the CPU refusal")
def test_refuses_the_cpu_backend_before_any_work(bench, tmp_path, capsys):
    code = bench.main(["--workdir", str(tmp_path / "w"), "--out", str(tmp_path / "r.json")])
    assert code == 2
    assert "no accelerator" in capsys.readouterr().err
    assert not (tmp_path / "w").exists() and not (tmp_path / "r.json").exists()


def test_refuses_bad_arguments(bench, tmp_path, capsys):
    assert bench.main(["--workdir", str(tmp_path / "w"), "--out", str(tmp_path)]) == 2
    assert f"--out {tmp_path}: is a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--workdir", str(tmp_path / "w"), "--out", str(tmp_path / "r.json"),
                    "--steps", "0"])
    assert "--steps must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--workdir", "w", "--out", "r.json", "--bogus"])

"""benchmarks/selection_signal.py: the RE1 oracle picks by RE1, splits count pairs by their
correspondences, and the command writes its JSON on a real pool folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fsnet_testing import load_benchmark

from fsnet_jax.hypotheses import save_pool, write_pool_index
from fsnet_jax.hypotheses.storage import pool_index_entry
from fsnet_jax.metrics import mean_average_accuracy


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("selection_signal")


def test_summarise_by_split(bench):
    rows = [{"correspondences": 10, "oracle": 1.0, "re1_oracle": 30.0, "rho_re1_err": 0.5},
            {"correspondences": 50, "oracle": 2.0, "re1_oracle": 2.0, "rho_re1_err": 0.7}]
    s = bench.summarise(rows)
    assert s["0-25"]["pairs"] == 1 and s["26-100"]["pairs"] == 1 and s["all"]["pairs"] == 2
    assert s["0-25"]["re1_oracle"] == 0.0 and s["26-100"]["re1_oracle"] == pytest.approx(0.8)
    assert s["all"]["oracle"] == pytest.approx(mean_average_accuracy(np.array([1.0, 2.0])))
    assert s["all"]["rho_re1_err"] == pytest.approx(0.6)
    assert "fsnet" not in s["all"]


def _write_pool(folder: Path, name: str, re1, err, matches: int) -> dict:
    h = len(re1)
    pool = {"format_version": 2, "kind": "fundamental",
            "keypoints0": np.zeros((matches, 2)), "keypoints1": np.zeros((matches, 2)),
            "fundamentals": np.tile(np.eye(3), (h, 1, 1)), "sample_indices": np.zeros((h, 7),
                                                                                    np.int32),
            "num_requested": h, "seed": 0, "gt_index": -1, "empty_reason": "",
            "scores": np.zeros(matches), "err_R": np.asarray(err, np.float64),
            "err_t": np.asarray(err, np.float64), "re1": np.asarray(re1, np.float64),
            "image0": "a.png", "image1": "b.png",
            "image_shape0": np.array([8, 8]), "image_shape1": np.array([8, 8])}
    save_pool(folder / name, pool)
    return pool_index_entry(pool, name)


def test_command_picks_the_lowest_re1(bench, tmp_path):
    folder = tmp_path / "pools"
    folder.mkdir()
    entries = [_write_pool(folder, "p0.npz", [5.0, 0.5, 9.0], [40.0, 3.0, 1.0], 12),
               _write_pool(folder, "p1.npz", [1.0, 2.0], [0.5, 20.0], 80),
               _write_pool(folder, "p2.npz", [1.0], [0.5], 80)]  # one hypothesis: skipped
    write_pool_index(folder, entries)
    out = tmp_path / "signal.json"
    assert bench.main(["--pools", str(folder), "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["skipped"] == 1
    # p0: RE1 picks the 3-degree hypothesis though the oracle has a 1-degree one.
    assert result["splits"]["0-25"]["re1_oracle"] == pytest.approx(0.7)
    assert result["splits"]["0-25"]["oracle"] == pytest.approx(0.9)
    assert result["splits"]["26-100"]["re1_oracle"] == pytest.approx(1.0)

"""benchmarks/estimator_fsnet.py: its few-correspondence regimes are the same subsets in every run
(the per-pair records of BENCHMARKS.md's "FSNet in the estimator's loop" rest on it)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from fsnet_testing import load_benchmark

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(BENCHMARKS))  # the script imports its sibling estimator_peers
    try:
        yield load_benchmark("estimator_fsnet")
    finally:
        sys.path.remove(str(BENCHMARKS))


def test_regime_subsets_are_fixed_by_seed_pair_and_size(bench):
    a = bench.subsample(80, 25, 0, "scene0003/1_2")
    assert a.shape == (25,) and len(np.unique(a)) == 25 and np.all(np.diff(a) > 0)
    assert a.min() >= 0 and a.max() < 80
    # The same subset again (a fresh generator from the same seed, pair and size) ...
    np.testing.assert_array_equal(a, bench.subsample(80, 25, 0, "scene0003/1_2"))
    # ... and another for another pair of the same name in another scene, or another seed.
    assert not np.array_equal(a, bench.subsample(80, 25, 0, "scene0004/1_2"))
    assert not np.array_equal(a, bench.subsample(80, 25, 1, "scene0003/1_2"))
    # Pinned values: a change of the seeding scheme changes the published records' inputs.
    np.testing.assert_array_equal(a[:5], PINNED_FIRST_FIVE)


def test_regime_membership(bench):
    assert bench.subsample(24, 25, 0, "p") is None  # fewer matches than the regime: left out
    np.testing.assert_array_equal(bench.subsample(25, 25, 0, "p"), np.arange(25))
    np.testing.assert_array_equal(bench.subsample(7, "all", 0, "p"), np.arange(7))


@pytest.mark.parametrize("flags", [["--out", "again.json"], ["--pools", "pools"],
                                   ["--weights", "model_last"], ["--max-pairs", "3"],
                                   ["--seed", "1"]])
def test_report_from_refuses_the_flags_it_ignores(bench, flags, tmp_path, capsys):
    # They used to be ignored: the report is rebuilt from the earlier file's records alone.
    earlier = tmp_path / "earlier.json"
    earlier.write_text(json.dumps({"skipped": {}, "records": []}))
    with pytest.raises(SystemExit) as stop:
        bench.main(["--report-from", str(earlier), *flags])
    assert stop.value.code == 2
    assert f"{flags[0]}: not used with --report-from" in capsys.readouterr().err
    assert bench.main(["--report-from", str(earlier)]) == 0  # alone, as before


PINNED_FIRST_FIVE = [2, 4, 6, 9, 12]

"""benchmarks/score_speed.py --compare: how one measurement's repeats become its ratios
(BENCHMARKS.md's issue-13 tables read them)."""

from __future__ import annotations

import pytest
from fsnet_testing import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("score_speed")


def test_speedup_row_pairs_repeats_back_to_back(bench):
    # Repeat 2 ran at a slow moment for both sides. The bests come from different repeats (1 and
    # 3); each paired ratio from one repeat (2.0 / 1.5, 8.0 / 8.0, 3.0 / 1.0), whose median a
    # pairing of the sorted timings (2.0) would miss.
    row = bench.speedup_row([2.0, 8.0, 3.0], [1.5, 8.0, 1.0], per=4)
    assert row["baseline_ms"] == 500.0 and row["current_ms"] == 250.0  # per item
    assert row["speedup"] == 2.0
    assert row["speedup_paired_median"] == 1.333
    assert row["speedup_paired_range"] == [1.0, 3.0]
    assert row["baseline_s"] == [2.0, 8.0, 3.0] and row["current_s"] == [1.5, 8.0, 1.0]


def test_speedup_row_needs_as_many_repeats_on_both_sides(bench):
    with pytest.raises(ValueError):
        bench.speedup_row([1.0, 2.0], [1.0])

"""Result tables (`evaluation.tables`): every method and split in every format, empty splits."""

from evaluation_testing import (
    GroundTruthFSNet,
    pool_records,
)

from fsnet_jax.evaluation import tables


def test_tables_hold_every_method_and_split_in_every_format(pools):
    methods = ["ransac", "magsac", "fsnet", "fsnet_corresp_filter", "fsnet_candidate_filter"]
    records = pool_records(pools[:4], methods, fsnet=GroundTruthFSNet())
    records[0]["num_correspondences"] = 150  # one pair in the 100-inf split
    summary = tables.summarise(records, methods)
    for m in methods:
        assert set(summary[m]) == {"0-100", "100-inf", "all"}
        assert summary[m]["100-inf"]["pairs"] == 1 and summary[m]["all"]["pairs"] == 4
        assert set(summary[m]["all"]) == {"mAA_R", "mAA_t", "mAA_max", "AUC@5", "AUC@10",
                                          "AUC@20", "median_R", "median_t", "pairs"}
    assert summary["fsnet"]["all"]["mAA_max"] >= summary["ransac"]["all"]["mAA_max"]
    text = tables.format_terminal(summary, methods, "fundamental")
    md = tables.format_markdown(summary, methods, "fundamental")
    tex = tables.format_latex(summary, methods, "essential")
    for name in ("RANSAC", "MAGSAC++", "w/ Corresp. filter", "w/ Candidate filter"):
        assert name in text and name in md
    assert "FSNet (F)" in md and "FSNet (E)" in tex and "MAGSAC{+}{+}" in tex
    assert md.count("\n") == 2 + len(methods)
    for token in ("\\toprule", "\\midrule", "\\bottomrule", "100-Inf", "(1 pairs)"):
        assert token in tex
    assert tex.count("\\\\") == 3 + 1 + len(methods)  # 3 header rows, the kind, methods
    assert "AUC@5/10/20" in text and "AUC@5 / 10 / 20" in md and "@5 / 10 / 20" in tex


def test_an_empty_split_shows_a_dash_and_null_not_zero(pools):
    methods = ["ransac", "magsac"]
    records = pool_records(pools[:2], methods)
    # Every pair in the 100-inf split leaves 0-100 empty.
    for r in records:
        r["num_correspondences"] = 150
    summary = tables.summarise(records, methods)
    low = summary["ransac"]["0-100"]
    assert low["pairs"] == 0
    assert all(low[k] is None for k in tables.MAA_KEYS + tables.AUC_KEYS + tables.MEDIAN_KEYS)
    assert summary["ransac"]["all"]["mAA_max"] is not None
    md = tables.format_markdown(summary, methods, "fundamental")
    row = next(line for line in md.splitlines() if line.startswith("| RANSAC"))
    assert row.split(" | ")[1] == "- / - / -" and "0.00 / 0.00 / 0.00" not in row
    text = tables.format_terminal(summary, methods, "fundamental")
    assert "- / - / -" in text

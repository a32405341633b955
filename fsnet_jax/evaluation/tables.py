"""Metrics per split and the results table: terminal (the paper's layout), Markdown, LaTeX, JSON.

The numbers come from `fsnet_jax.metrics.pose_metrics` over the evaluated pairs that have ground
truth: for each method and split (`0-100`, `100-inf`, `all` correspondences), `mAA_R`, `mAA_t`,
`mAA_max` (mAA@10 deg, in [0, 1]), `AUC@5`, `AUC@10`, `AUC@20` (LoFTR's AUC of max(e_R, e_t), in
[0, 1]), `median_R`, `median_t` (degrees) and `pairs`. An empty split's values are null in JSON
and "-" in the tables.
"""

from __future__ import annotations

import math
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.metrics import AUC_THRESHOLDS_DEG, auc_key, pose_metrics

SPLITS = ("0-100", "100-inf", "all")
SPLIT_TITLES = {"0-100": "0-100", "100-inf": "100-Inf", "all": "All"}
MAA_KEYS = ("mAA_R", "mAA_t", "mAA_max")
AUC_KEYS = ("AUC@5", "AUC@10", "AUC@20")
MEDIAN_KEYS = ("median_R", "median_t")
COMBINED_METHODS = ("fsnet_corresp_filter", "fsnet_candidate_filter")


def display_name(method: str, kind: str = "fundamental") -> str:
    """The row label the paper uses for a method."""
    return {
        "ransac": "RANSAC",
        "magsac": "MAGSAC++",
        "fsnet": f"FSNet ({'E' if kind == 'essential' else 'F'})",
        "fsnet_corresp_filter": "w/ Corresp. filter",
        "fsnet_candidate_filter": "w/ Candidate filter",
        "random": "Random",
        "oracle": "Oracle (best in pool)",
    }.get(method, method)


def method_errors(records: Sequence[dict[str, Any]], method: str) -> tuple[np.ndarray, ...]:
    """(err_R [P], err_t [P], num_correspondences [P]) of one method over the pairs with GT."""
    rows = [(r["methods"][method]["err_R"], r["methods"][method]["err_t"],
             r["num_correspondences"]) for r in records
            if method in r["methods"] and r["methods"][method]["err_R"] is not None]
    if not rows:
        return np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
    eR, et, m = zip(*rows, strict=True)
    return np.array(eR, float), np.array(et, float), np.array(m, np.int64)


def metrics_from_errors(err_R: Any, err_t: Any, num_correspondences: Any,
                        max_threshold: int = 10) -> dict[str, dict[str, Any]]:
    """{split: {mAA_R, mAA_t, mAA_max, AUC@5, AUC@10, AUC@20, median_R, median_t, pairs}}
    (every value but pairs None for an empty split)."""
    raw = pose_metrics(err_R, err_t, num_correspondences, max_threshold)
    out = {}
    for split in SPLITS:
        m = raw[split]
        values = {"mAA_R": m["maa_R"], "mAA_t": m["maa_t"], "mAA_max": m["maa"],
                  **{key: m[auc_key(thr)] for key, thr in zip(AUC_KEYS, AUC_THRESHOLDS_DEG,
                                                              strict=True)},
                  "median_R": m["median_R"], "median_t": m["median_t"]}
        out[split] = {k: None if math.isnan(v) else v for k, v in values.items()}
        out[split]["pairs"] = m["num_pairs"]
    return out


def summarise(records: Sequence[dict[str, Any]], methods: Sequence[str],
              max_threshold: int = 10) -> dict[str, dict[str, dict[str, Any]]]:
    """`methods.<name>.<split>` of the results JSON."""
    return {m: metrics_from_errors(*method_errors(records, m), max_threshold=max_threshold)
            for m in methods}


def _best(summary, methods, split, key, lower: bool):
    values = [summary[m][split][key] for m in methods if summary[m][split][key] is not None]
    if len(values) < 2 or len({round(v, 2) for v in values}) == 1:
        return None  # nothing to highlight when every method ties
    return min(values) if lower else max(values)


def _cells(summary, methods, method, split, mark):
    """(mAA cell, AUC cell, median cell) strings; `mark(text)` highlights a column's best."""
    s = summary[method][split]

    def fmt(key, digits, lower):
        v = s[key]
        if v is None:
            return "-"
        text = f"{v:.{digits}f}"
        best = _best(summary, methods, split, key, lower)
        return mark(text) if best is not None and round(best, digits) == round(v, digits) else text

    maa = " / ".join(fmt(k, 2, False) for k in MAA_KEYS)
    auc = " / ".join(fmt(k, 2, False) for k in AUC_KEYS)
    med = " / ".join(fmt(k, 2, True) for k in MEDIAN_KEYS)
    return maa, auc, med


def _pair_counts(summary, methods):
    first = summary[methods[0]] if methods else None
    return {s: (first[s]["pairs"] if first else 0) for s in SPLITS}


TERMINAL_LEGEND = "mAA@10 (e_R/e_t/max), AUC of max(e_R, e_t): higher better; medians (deg): lower"


def format_terminal(summary: dict, methods: Sequence[str], kind: str) -> str:
    """The paper's table as plain text: one block per correspondence split (the paper sets the
    splits side by side, 180 columns; stacked they fit 80), then a one-line legend."""
    counts = _pair_counts(summary, methods)
    label_w = max([len(display_name(m, kind)) for m in methods] + [len(kind.capitalize()), 8])
    col_w = (18, 18, 13)
    head = (kind.capitalize().ljust(label_w) + f" | {'mAA@10 R/t/max'.center(col_w[0])}  "
            f"{'AUC@5/10/20'.center(col_w[1])}  {'median eR/et'.center(col_w[2])}")
    rule = "-" * len(head)
    lines = [head]
    for s in SPLITS:
        lines += [rule, f"{SPLIT_TITLES[s]} correspondences ({counts[s]} pairs)"]
        for m in methods:
            maa, auc, med = _cells(summary, methods, m, s, lambda t: t)
            lines.append(f"{display_name(m, kind).ljust(label_w)} | {maa.center(col_w[0])}  "
                         f"{auc.center(col_w[1])}  {med.center(col_w[2])}")
    lines += [rule, TERMINAL_LEGEND]
    return "\n".join(lines)


def format_markdown(summary: dict, methods: Sequence[str], kind: str) -> str:
    """The table as Markdown (best value per column in bold)."""
    counts = _pair_counts(summary, methods)
    header = ["Method"]
    for s in SPLITS:
        header += [f"{SPLIT_TITLES[s]} ({counts[s]}) mAA@10 R / t / max",
                   f"{SPLIT_TITLES[s]} AUC@5 / 10 / 20",
                   f"{SPLIT_TITLES[s]} median e_R / e_t (deg)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines.append("| " + " | ".join([f"*{kind.capitalize()}*"] + [""] * (len(header) - 1)) + " |")
    for m in methods:
        row = [display_name(m, kind)]
        for s in SPLITS:
            row += list(_cells(summary, methods, m, s, lambda t: f"**{t}**"))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def format_latex(summary: dict, methods: Sequence[str], kind: str) -> str:
    """The table as a LaTeX booktabs `tabular` (needs `\\usepackage{booktabs}`)."""
    counts = _pair_counts(summary, methods)
    lines = [
        "\\begin{tabular}{l ccc ccc ccc}",
        "\\toprule",
        " & " + " & ".join(f"\\multicolumn{{3}}{{c}}{{\\textbf{{{SPLIT_TITLES[s]}}} "
                           f"({counts[s]} pairs)}}" for s in SPLITS) + " \\\\",
        "\\cmidrule(lr){2-4} \\cmidrule(lr){5-7} \\cmidrule(lr){8-10}",
        " & " + " & ".join("mAA@10$^\\circ$ $\\uparrow$ & AUC $\\uparrow$ & "
                           "Median ($^\\circ$) $\\downarrow$" for _ in SPLITS) + " \\\\",
        " & " + " & ".join("R / t / max(R, t) & @5 / 10 / 20$^\\circ$ & $e_R$ / $e_t$"
                           for _ in SPLITS) + " \\\\",
        "\\midrule",
        f"\\multicolumn{{10}}{{l}}{{\\textit{{{kind.capitalize()}}}}} \\\\",
    ]
    combined = False
    for m in methods:
        if m in COMBINED_METHODS and not combined:
            # The paper sets the combinations apart from the single scoring functions.
            lines.append("\\cmidrule(lr){1-10}")
            combined = True
        row = [display_name(m, kind).replace("++", "{+}{+}")]
        for s in SPLITS:
            row += list(_cells(summary, methods, m, s, lambda t: f"\\textbf{{{t}}}"))
        lines.append(" & ".join(row) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    return "\n".join(lines)


def git_commit(repo: str | Path | None = None) -> dict[str, Any]:
    """{'commit': HEAD hash or None, 'dirty': whether tracked files differ} (read-only git)."""
    repo = Path(repo) if repo else Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=repo, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip() != ""
        return {"commit": commit, "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}

"""The top-5 analysis (appendix table): whether MAGSAC++'s top hypotheses are unimodal or
multimodal, and which of FSNet (among them) and MAGSAC++ (its top 1) picks better."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fsnet_jax.evaluation.analyses.common import AnalysisConfig, pool_max_errors, save_plot
from fsnet_jax.evaluation.methods import PairContext, top_k
from fsnet_jax.geometry.two_view import (
    essential_from_fundamental,
    pose_from_essential_and_matches,
    rotation_error_deg,
    translation_error_deg,
)

UNIMODAL = ("fsnet_better", "magsac_better", "same")
MULTIMODAL = ("fsnet_only_good", "magsac_only_good", "both_good", "both_bad")


def hypothesis_poses(pool: dict[str, Any], indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R [k, 3, 3], t [k, 3]) of pool hypotheses, decomposed with the cheirality test on the
    pair's correspondences (as the pool's errors were)."""
    K0, K1 = np.asarray(pool["K0"], float), np.asarray(pool["K1"], float)
    E = essential_from_fundamental(np.asarray(pool["fundamentals"], float)[indices], K0, K1)
    return pose_from_essential_and_matches(E, pool["keypoints0"], pool["keypoints1"], K0, K1)


def pairwise_pose_distances(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """max(rotation angle, translation angle) between every two poses, degrees, [k*(k-1)/2]."""

    i, j = np.triu_indices(len(R), k=1)
    return np.maximum(np.asarray(rotation_error_deg(R[i], R[j])),
                      np.asarray(translation_error_deg(t[i], t[j])))


def top5_hook(config: AnalysisConfig) -> Callable:
    """Per pair: {'mode': 'unimodal' | 'multimodal', 'category', 'spread_deg', 'fsnet_index',
    'magsac_index', 'fsnet_error', 'magsac_error'} (hypothesis errors, before refinement)."""

    def hook(ctx: PairContext, selections: dict, ref) -> dict | None:
        errors = pool_max_errors(ctx.pool)
        if ctx.fsnet is None or errors is None or ctx.num_hypotheses < 2:
            return None
        top = top_k(ctx.magsac_scores(), min(config.top, ctx.num_hypotheses))
        R, t = hypothesis_poses(ctx.pool, top)
        d = pairwise_pose_distances(R, t)
        spread = float(d.max() - d.min())
        fsnet_scores = ctx.fsnet_scores(top)[top]
        fsnet_index = int(top[int(np.argmax(np.where(np.isfinite(fsnet_scores), fsnet_scores,
                                                       -np.inf)))])
        magsac_index = int(top[0])
        ef, em = float(errors[fsnet_index]), float(errors[magsac_index])
        if spread <= config.mode_spread_deg:
            mode = "unimodal"
            category = ("same" if fsnet_index == magsac_index or ef == em
                        else "fsnet_better" if ef < em else "magsac_better")
        else:
            mode = "multimodal"
            good_f, good_m = ef < config.good_deg, em < config.good_deg
            category = ("both_good" if good_f and good_m else "fsnet_only_good" if good_f
                        else "magsac_only_good" if good_m else "both_bad")
        return {"mode": mode, "category": category, "spread_deg": spread,
                "fsnet_index": fsnet_index, "magsac_index": magsac_index,
                "fsnet_error": ef, "magsac_error": em}

    return hook


def summarise_top5(records: Sequence[dict]) -> dict[str, Any]:
    """{'pairs', 'unimodal': {'percent', category: percent within unimodal}, 'multimodal': ...}."""
    rows = [r["analyses"]["top5"] for r in records if "top5" in r.get("analyses", {})]
    n = len(rows)
    out: dict[str, Any] = {"pairs": n}
    for mode, cats in (("unimodal", UNIMODAL), ("multimodal", MULTIMODAL)):
        in_mode = [row["category"] for row in rows if row["mode"] == mode]
        k = len(in_mode)
        out[mode] = {"pairs": k, "percent": 100.0 * k / n if n else 0.0}
        for c in cats:
            out[mode][c] = 100.0 * in_mode.count(c) / k if k else 0.0
    return out


def plot_top5(summary: dict, path: str | Path) -> None:
    """Two bar groups: who picks better among unimodal and multimodal top-5 sets."""

    def draw(fig, ax):
        labels, values, colours = [], [], []
        for mode, cats, colour in (("unimodal", UNIMODAL, "C0"), ("multimodal", MULTIMODAL,
                                                                    "C1")):
            for c in cats:
                labels.append(f"{mode[:3]}: {c.replace('_', ' ')}")
                values.append(summary[mode][c])
                colours.append(colour)
        ax.bar(range(len(values)), values, color=colours)
        ax.set_xticks(range(len(values)), labels, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel("% of pairs in the mode")
        ax.set_ylim(0, 100)
        ax.set_title(f"MAGSAC++ top 5: unimodal {summary['unimodal']['percent']:.1f}%, "
                     f"multimodal {summary['multimodal']['percent']:.1f}%")

    save_plot(draw, path, (8, 4.5))


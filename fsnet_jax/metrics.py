"""Relative-pose metrics shared by training validation and evaluation.

The Image Matching Challenge / SuperGlue conventions (see `evaluation-protocol.md`): accuracy at
tau is the fraction of pairs whose error is below tau; mAA@10 is the mean of the accuracies at
tau = 1, 2, ..., 10 degrees; medians over pairs; splits by the pair's number of correspondences
(0-100, more than 100, all). A failed pair (no hypothesis, a NaN error) counts as an error of
180 degrees so that it lowers every accuracy instead of silently disappearing. Beside mAA@10,
the LoFTR / SuperGlue AUC@5/10/20 of max(e_R, e_t): the area under the recall-error curve up to
each threshold, divided by it (e_t already folds the sign of t, min(a, 180 - a)).

An empty split has no metrics: its mAA, AUC and medians are NaN (null in JSON, "-" in tables),
never 0.0, which would read as "every pair failed".
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

FAILURE_ERROR_DEG = 180.0
# The paper's split: pairs with at most this many correspondences form "0-100" (and get FSNet in
# the correspondence filter); more form "100-inf".
LOW_CORRESPONDENCE_MAX = 100
AUC_THRESHOLDS_DEG = (5.0, 10.0, 20.0)
# The metrics `split_metric` and `paired_difference` compute from per-pair max(e_R, e_t).
SPLIT_METRICS = ("maa@10", "auc@10")


def _clean(errors_deg: Any) -> np.ndarray:
    e = np.asarray(errors_deg, dtype=np.float64).reshape(-1)
    return np.where(np.isfinite(e), e, FAILURE_ERROR_DEG)


def accuracies(errors_deg: Any, thresholds_deg: Sequence[float]) -> np.ndarray:
    """Fraction of pairs whose error is strictly below each threshold.

    Args:
      errors_deg: [P] per-pair errors, degrees (NaN/inf = failure = 180 deg).
      thresholds_deg: [T] thresholds, degrees.

    Returns:
      [T] accuracies in [0, 1]; zeros when P = 0.
    """
    e = _clean(errors_deg)
    t = np.asarray(thresholds_deg, dtype=np.float64).reshape(-1)
    if e.size == 0:
        return np.zeros(t.shape)
    return (e[None, :] < t[:, None]).mean(axis=1)


def mean_average_accuracy(errors_deg: Any, max_threshold: int = 10) -> float:
    """mAA@max_threshold: the mean of the accuracies at 1, 2, ..., max_threshold degrees.

    Args:
      errors_deg: [P] per-pair errors, degrees (NaN/inf count as 180 deg).
      max_threshold: the largest integer threshold, degrees.

    Returns:
      mAA in [0, 1] (0.0 for an empty input).
    """
    if max_threshold < 1:
        raise ValueError(f"max_threshold must be >= 1, got {max_threshold}")
    return float(accuracies(errors_deg, np.arange(1, max_threshold + 1)).mean())


def median_error(errors_deg: Any) -> float:
    """Median of per-pair errors in degrees (failures as 180 deg); NaN for an empty input."""
    e = _clean(errors_deg)
    return float(np.median(e)) if e.size else float("nan")


def pose_auc(errors_deg: Any, thresholds_deg: Sequence[float] = AUC_THRESHOLDS_DEG) -> np.ndarray:
    """AUC of the recall-error curve up to each threshold, divided by it (LoFTR / SuperGlue).

    The curve starts at (0, 0) and rises by 1/P at each sorted per-pair error; the area is taken
    with the trapezoidal rule, the curve held flat from the last error below tau to tau.

    Args:
      errors_deg: [P] per-pair errors, degrees (NaN/inf = failure = 180 deg).
      thresholds_deg: [T] thresholds, degrees (> 0).

    Returns:
      [T] AUCs in [0, 1]; NaN when P = 0.
    """
    t = np.asarray(thresholds_deg, dtype=np.float64).reshape(-1)
    if np.any(t <= 0):
        raise ValueError(f"thresholds_deg must be positive, got {t.tolist()}")
    e = np.sort(_clean(errors_deg))
    if e.size == 0:
        return np.full(t.shape, np.nan)
    errors = np.concatenate([[0.0], e])
    recall = np.linspace(0.0, 1.0, errors.size)
    out = []
    for thr in t:
        last = int(np.searchsorted(errors, thr))
        x = np.concatenate([errors[:last], [thr]])
        y = np.concatenate([recall[:last], [recall[last - 1]]])
        out.append(float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2.0)) / thr)
    return np.asarray(out)


def is_low_correspondence(num_correspondences: Any) -> Any:
    """Whether pairs belong to the paper's "0-100" split: at most `LOW_CORRESPONDENCE_MAX`
    correspondences ([P] bool for an array, a bool for a number)."""
    return np.asarray(num_correspondences) <= LOW_CORRESPONDENCE_MAX


def split_masks(num_correspondences: Any) -> dict[str, np.ndarray]:
    """Boolean masks of the paper's splits by correspondence count.

    Args:
      num_correspondences: [P] correspondences per pair (integers).

    Returns:
      {"0-100": M <= 100, "100-inf": M > 100, "all": everything}, each [P] bool.
    """
    low = is_low_correspondence(np.asarray(num_correspondences).reshape(-1))
    return {"0-100": low, "100-inf": ~low, "all": np.ones(low.shape, dtype=bool)}


def correspondence_splits(num_correspondences: Any, edges: Sequence[int] = (25, 100)
                          ) -> dict[str, np.ndarray]:
    """Boolean masks of pairs by correspondence count, split at `edges` (inclusive upper ends).

    Args:
      num_correspondences: [P] correspondences per pair.
      edges: increasing split ends; (25, 100) gives "0-25" (M <= 25), "26-100", "100-inf"
        (M > 100, named as the paper's split), plus "all".
    Returns:
      {name: [P] bool}, in order, "all" last.
    """
    m = np.asarray(num_correspondences).reshape(-1)
    out, lo = {}, 0
    for hi in edges:
        out[f"{lo}-{hi}"] = (m >= lo) & (m <= hi)
        lo = hi + 1
    out[f"{edges[-1]}-inf"] = m > edges[-1]
    out["all"] = np.ones(m.shape, dtype=bool)
    return out


def _split_maa(errors_deg: np.ndarray, max_threshold: int) -> float:
    return mean_average_accuracy(errors_deg, max_threshold) if errors_deg.size else float("nan")


def pose_metrics(
    err_R_deg: Any,
    err_t_deg: Any,
    num_correspondences: Any | None = None,
    max_threshold: int = 10,
) -> dict[str, dict[str, float]]:
    """mAA@max_threshold for e_R, e_t and max(e_R, e_t), medians and pair counts, per split.

    Args:
      err_R_deg, err_t_deg: [P] errors of the selected hypothesis of each pair, degrees.
      num_correspondences: [P] correspondences per pair; None reports only the "all" split.
      max_threshold: mAA threshold, degrees.

    Returns:
      {split: {"num_pairs", "maa_R", "maa_t", "maa", "auc@5", "auc@10", "auc@20", "median_R",
      "median_t", "median"}} with splits "0-100", "100-inf", "all" (mAA and AUC of
      max(e_R, e_t) in [0, 1], medians in degrees); every value but num_pairs is NaN for an
      empty split.
    """
    eR, et = _clean(err_R_deg), _clean(err_t_deg)
    if eR.shape != et.shape:
        raise ValueError(f"err_R_deg {eR.shape} and err_t_deg {et.shape} differ in shape")
    e = np.maximum(eR, et)
    if num_correspondences is None:
        masks = {"all": np.ones(e.shape, dtype=bool)}
    else:
        masks = split_masks(num_correspondences)
        if masks["all"].shape != e.shape:
            raise ValueError(
                f"num_correspondences has {masks['all'].shape[0]} entries, errors have {e.shape[0]}"
            )
    out = {}
    for name, mask in masks.items():
        n = int(mask.sum())
        out[name] = {
            "num_pairs": n,
            "maa_R": _split_maa(eR[mask], max_threshold),
            "maa_t": _split_maa(et[mask], max_threshold),
            "maa": _split_maa(e[mask], max_threshold),
            **{auc_key(thr): float(v) for thr, v in zip(AUC_THRESHOLDS_DEG, pose_auc(e[mask]),
                                                        strict=True)},
            "median_R": median_error(eR[mask]),
            "median_t": median_error(et[mask]),
            "median": median_error(e[mask]),
        }
    return out


def auc_key(threshold_deg: float) -> str:
    """The key of AUC@threshold in `pose_metrics`' dicts: "auc@5", "auc@10", "auc@20"."""
    return f"auc@{threshold_deg:g}"


# Statistics of per-pair errors: a metric of one split, paired bootstrap differences, rank
# correlation (the sweep's report).

def split_metric(metric: str, max_err: np.ndarray) -> float:
    """mAA@10 or AUC@10 (LoFTR) of [P] per-pair max(e_R, e_t), degrees; NaN when P = 0."""
    if max_err.size == 0:
        return float("nan")
    if metric == "maa@10":
        return mean_average_accuracy(max_err, 10)
    if metric == "auc@10":
        return float(pose_auc(max_err, (10.0,))[0])
    raise ValueError(f"metric: expected one of {SPLIT_METRICS}, got {metric!r}")


def _metric_rows(metric: str, max_err: np.ndarray) -> np.ndarray:
    """The metric of every row of [R, P] errors (vectorised mAA; AUC row by row)."""
    if metric == "maa@10":
        thr = np.arange(1, 11)
        return (max_err[..., None] < thr).mean(axis=(-1, -2))
    return np.array([split_metric(metric, row) for row in max_err])


def paired_difference(cell_err: np.ndarray, base_err: np.ndarray, metric: str,
                      resamples: int = 2000, seed: int = 0) -> dict[str, float]:
    """Cell minus baseline, seeds paired by index, with a paired bootstrap over seeds and pairs.

    The difference is mean over seeds s of metric(cell[s]) - metric(base[s]). Each bootstrap
    resample draws S seeds and P pairs with replacement, jointly for both sides (the same seeds
    and the same pairs for cell and baseline), and recomputes that difference.

    Args:
      cell_err, base_err: [S, P] per-pair max(e_R, e_t) (degrees) of each seed's run, the same
        pairs in the same order.
      metric: 'maa@10' or 'auc@10'.
      resamples: bootstrap resamples.
      seed: the resampling RNG seed.

    Returns:
      {"diff", "lo", "hi" (95 % percentile interval), "p_le_0" (share of resamples without a
       gain), "num_pairs", "num_seeds"}; NaNs when P = 0.
    """
    a, b = np.asarray(cell_err, np.float64), np.asarray(base_err, np.float64)
    if a.shape != b.shape or a.ndim != 2:
        raise ValueError(f"cell_err {a.shape} and base_err {b.shape}: expected equal [S, P]")
    s, p = a.shape
    if p == 0:
        nan = float("nan")
        return {"diff": nan, "lo": nan, "hi": nan, "p_le_0": nan, "num_pairs": 0,
                "num_seeds": s}
    diff = float(np.mean([split_metric(metric, a[i]) - split_metric(metric, b[i])
                          for i in range(s)]))
    rng = np.random.default_rng(seed)
    boot = np.empty(int(resamples))
    for r in range(int(resamples)):
        si = rng.integers(0, s, s)
        pi = rng.integers(0, p, p)
        boot[r] = np.mean(_metric_rows(metric, a[si][:, pi]) - _metric_rows(metric, b[si][:, pi]))
    return {"diff": diff, "lo": float(np.percentile(boot, 2.5)),
            "hi": float(np.percentile(boot, 97.5)), "p_le_0": float(np.mean(boot <= 0)),
            "num_pairs": p, "num_seeds": s}


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two [N] arrays (average ranks for ties); NaN if N < 2 or
    either is constant."""
    from scipy.stats import rankdata

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.size < 2:
        return float("nan")
    ra, rb = rankdata(a), rankdata(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")

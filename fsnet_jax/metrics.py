"""Relative-pose metrics shared by training validation and evaluation.

The Image Matching Challenge / SuperGlue conventions (see `evaluation-protocol.md`): accuracy at
tau is the fraction of pairs whose error is below tau; mAA@10 is the mean of the accuracies at
tau = 1, 2, ..., 10 degrees; medians over pairs; splits by the pair's number of correspondences
(0-100, more than 100, all). A failed pair (no hypothesis, a NaN error) counts as an error of
180 degrees so that it lowers every accuracy instead of silently disappearing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

FAILURE_ERROR_DEG = 180.0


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


def pose_auc(errors_deg: Any, thresholds_deg: Sequence[float] = (5.0, 10.0, 20.0)) -> np.ndarray:
    """AUC of the accuracy (recall) vs error curve up to each threshold, over the threshold
    (the LoFTR / SuperGlue convention, applied to max(e_R, e_t)).

    The curve starts at (0, 0) and rises by 1/P at each sorted per-pair error; the area uses
    the trapezoidal rule, with the curve held flat from the last error below tau up to tau.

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
    x_all = np.concatenate([[0.0], e])
    y_all = np.arange(x_all.size) / e.size
    out = np.empty(t.shape)
    for i, thr in enumerate(t):
        n = int(np.searchsorted(x_all, thr))  # points strictly below thr (x_all[0] = 0 < thr)
        x = np.concatenate([x_all[:n], [thr]])
        y = np.concatenate([y_all[:n], [y_all[n - 1]]])
        out[i] = np.trapezoid(y, x) / thr
    return out


def median_error(errors_deg: Any) -> float:
    """Median of per-pair errors in degrees (failures as 180 deg); NaN for an empty input."""
    e = _clean(errors_deg)
    return float(np.median(e)) if e.size else float("nan")


def split_masks(num_correspondences: Any) -> dict[str, np.ndarray]:
    """Boolean masks of the paper's splits by correspondence count.

    Args:
      num_correspondences: [P] correspondences per pair (integers).

    Returns:
      {"0-100": M <= 100, "100-inf": M > 100, "all": everything}, each [P] bool.
    """
    m = np.asarray(num_correspondences).reshape(-1)
    return {"0-100": m <= 100, "100-inf": m > 100, "all": np.ones(m.shape, dtype=bool)}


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
      {split: {"num_pairs", "maa_R", "maa_t", "maa", "median_R", "median_t", "median"}} with
      splits "0-100", "100-inf", "all" (mAA in [0, 1], medians in degrees).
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
        out[name] = {
            "num_pairs": int(mask.sum()),
            "maa_R": mean_average_accuracy(eR[mask], max_threshold),
            "maa_t": mean_average_accuracy(et[mask], max_threshold),
            "maa": mean_average_accuracy(e[mask], max_threshold),
            "median_R": median_error(eR[mask]),
            "median_t": median_error(et[mask]),
            "median": median_error(e[mask]),
        }
    return out

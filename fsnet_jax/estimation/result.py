"""The estimator's result: `TwoViewEstimate`, always returned (a failure says why)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from fsnet_jax.atomic_io import json_dumps


@dataclasses.dataclass
class TwoViewEstimate:
    """The result of `estimate_relative_pose` / `estimate_fundamental` (always returned).

    Field names follow poselib's info dict where one exists. Matrices are NumPy float64;
    `E`, `R`, `t` are None for `estimate_fundamental` and on failure. `model_score` is
    measured at the internal scale, which after noise adaptation is the shrunk one (not at
    threshold_px, which the inliers always use).
    """

    success: bool
    failure_reason: str | None
    kind: str  # "E" (calibrated) or "F"
    method: str
    E: np.ndarray | None  # [3, 3] essential matrix, x1n^T E x0n = 0, unit Frobenius norm
    F: np.ndarray | None  # [3, 3] fundamental matrix in pixels, x1^T F x0 = 0, unit norm
    R: np.ndarray | None  # [3, 3] rotation, x1 = R x0 + t
    t: np.ndarray | None  # [3] unit translation
    inlier_mask: np.ndarray  # [M] bool, Sampson distance < threshold_px
    num_inliers: int
    inlier_ratio: float
    iterations: int  # minimal samples drawn
    # MAGSAC++ quality of the final model (higher is better), tau_max = tau_factor * the
    # internal threshold: threshold_px, or the shrunk one where noise adaptation ran a second
    # estimate (scores of adapted and unadapted estimates do not compare).
    model_score: float
    refinements: int  # local optimisations run in the loop
    threshold_px: float
    seed: int
    timings: dict[str, float]  # seconds per stage and "total"
    fsnet_error_t: float | None = None  # FSNet's predicted errors (degrees) of the chosen model
    fsnet_error_R: float | None = None
    fsnet_used: bool = False
    # log10 of the model's number of false alarms at threshold_px (lower is better: the expected
    # number of models as well supported by random matches; `estimation.significance`); None
    # where no model was found. Significant: below log10(max_nfa), 0 by default.
    log10_nfa: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict: arrays as nested lists, the inlier mask as a list of bools;
        non-finite floats (a scorer's NaN prediction) stay as they are (`to_json` nulls them)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            out[f.name] = v
        return out

    def to_json(self, indent: int | None = 2) -> str:
        """The result as strict JSON text (`to_dict`; NaN / inf as null, the package's policy,
        `atomic_io.json_safe`)."""
        return json_dumps(self.to_dict(), indent=indent)


def failure(kind: str, method: str, m: int, reason: str, iterations: int, threshold_px: float,
            seed: int, timings: dict[str, float], refinements: int = 0) -> TwoViewEstimate:
    """A TwoViewEstimate with success=False, no model and an empty inlier mask of m."""
    return TwoViewEstimate(
        success=False, failure_reason=reason, kind=kind, method=method, E=None, F=None, R=None,
        t=None, inlier_mask=np.zeros(m, bool), num_inliers=0, inlier_ratio=0.0,
        iterations=iterations, model_score=0.0, refinements=refinements,
        threshold_px=float(threshold_px), seed=int(seed), timings=timings)

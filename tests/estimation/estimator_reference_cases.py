"""A fixed set of estimator inputs and the outputs the estimator gave for them, to pin its results
across refactors (tests/estimation/test_estimator_reference.py).

    PYTHONPATH=. python tests/estimation/estimator_reference_cases.py  # rewrites the .npz

Rewrite the reference only for a change meant to alter results, and say so in the commit.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).parent / "estimator_reference.npz"
FIELDS = ("success", "E", "F", "R", "t", "inlier_mask", "num_inliers", "iterations",
          "model_score", "refinements")


class NearestToF:
    """A deterministic FSNet stand-in: predicted errors grow with the distance to one F."""

    def __init__(self, F):
        self.F = F / np.linalg.norm(F)

    def score_images(self, image0, image1, fundamentals):
        F = np.asarray(fundamentals, np.float64)
        F = F / np.linalg.norm(F.reshape(len(F), 9), axis=1)[:, None, None]
        d = np.minimum(np.abs(F - self.F).sum(axis=(1, 2)), np.abs(F + self.F).sum(axis=(1, 2)))
        return np.stack([100.0 * d, 50.0 * d], axis=1)


# Its 10 inliers of 80 are not significant: the case pins the loop with the test off (max_nfa,
# which came after the reference was recorded, is inf).
NO_SIGNIFICANCE_TEST = {"max_nfa": float("inf")}


def cases():
    """[(name, kind, args, kwargs)]: the inputs of `estimate_relative_pose` ("E") or
    `estimate_fundamental` ("F"), keyword spellings of the estimator before its options
    structs."""
    from fsnet_jax.data.synthetic_matches import synthetic_pair

    def pair(seed, num, outliers, **kw):
        return synthetic_pair(np.random.default_rng(seed), num, outliers, **kw)

    images = dict(image0=np.zeros((48, 64, 3), np.uint8), image1=np.zeros((48, 64, 3), np.uint8))
    out = []
    p = pair(1, 200, 0.5)
    out.append(("E_200_50", "E", (p["kpts0"], p["kpts1"], p["K0"], p["K1"]), {}))
    p = pair(2, 60, 0.5)
    scores = np.where(p["is_inlier"], 1.0, 0.0) + np.random.default_rng(0).uniform(0, 1.5, 60)
    out.append(("E_60_50_prosac", "E", (p["kpts0"], p["kpts1"], p["K0"], p["K1"]),
                {"match_scores": scores, "seed": 3}))
    p = pair(3, 200, 0.5, calibrated=False)
    out.append(("F_200_50", "F", (p["kpts0"], p["kpts1"]), {}))
    p = pair(4, 100, 0.2, calibrated=False)
    out.append(("F_100_20_tau", "F", (p["kpts0"], p["kpts1"]),
                {"stopping_inliers": "tau", "final_tau_factor": 3.0, "seed": 7}))
    p = pair(5, 500, 0.2, noise_px=0.2)
    out.append(("E_500_20_precise", "E", (p["kpts0"], p["kpts1"], p["K0"], p["K1"]), {}))
    p = pair(6, 200, 0.5)
    out.append(("E_200_50_loransac", "E", (p["kpts0"], p["kpts1"], p["K0"], p["K1"]),
                {"local_optimization": "lo-ransac", "rival_models": 0}))
    p = pair(7, 100, 0.5)
    out.append(("E_100_50_plain", "E", (p["kpts0"], p["kpts1"], p["K0"], p["K1"]),
                {"noise_adaptive": False, "cheirality": False, "bail_out": False,
                 "max_iterations": 2000, "threshold_px": 1.5}))
    p = pair(8, 300, 0.5)
    out.append(("E_300_50_fsnet_candidates", "E", (p["kpts0"], p["kpts1"], p["K0"], p["K1"]),
                dict(images, method="fsnet_candidate_filter", scorer=NearestToF(p["F"]))))
    p = pair(9, 80, 0.5, calibrated=False)
    out.append(("F_80_50_fsnet", "F", (p["kpts0"], p["kpts1"]),
                dict(images, method="fsnet", scorer=NearestToF(p["F"]),
                     fsnet_max_hypotheses=100, **NO_SIGNIFICANCE_TEST)))
    p = pair(10, 2000, 0.5)
    out.append(("E_2000_50", "E", (p["kpts0"], p["kpts1"], p["K0"], p["K1"]),
                {"batch_size": 128, "trials_factor": 1.5}))
    return out


def run(kind, args, kwargs, flat: bool = False):
    """The case's estimate: its options in the option structs (flat=False) or as the flat
    keywords of the estimator before them (deprecated)."""
    from fsnet_jax.estimation import (
        FSNetOptions,
        RansacOptions,
        RefineOptions,
        estimate_fundamental,
        estimate_relative_pose,
    )
    from fsnet_jax.estimation.options import FLAT_OPTIONS

    fn = estimate_relative_pose if kind == "E" else estimate_fundamental
    if flat:
        return fn(*args, **kwargs)
    fields = {"ransac": {}, "refine": {}, "fsnet": {}}
    plain = {}
    for key, value in kwargs.items():
        if key in FLAT_OPTIONS:
            struct, field = FLAT_OPTIONS[key]
            fields[struct][field] = value
        else:
            plain[key] = value
    return fn(*args, ransac=RansacOptions(**fields["ransac"]),
              refine=RefineOptions(**fields["refine"]), fsnet=FSNetOptions(**fields["fsnet"]),
              **plain)


def main() -> int:
    arrays = {}
    for name, kind, args, kwargs in cases():
        res = run(kind, args, kwargs)
        for f in FIELDS:
            v = getattr(res, f)
            arrays[f"{name}/{f}"] = np.asarray(np.nan if v is None else v)
        print(name, res.success, res.num_inliers, res.iterations, f"{res.model_score:.4f}")
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)
    return 0


if __name__ == "__main__":
    sys.exit(main())

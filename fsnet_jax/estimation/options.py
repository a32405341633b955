"""The estimator's options as small frozen structs (after poselib's RansacOptions / BundleOptions),
each checked when built: a wrong value raises an `InputError` naming the field.

    from fsnet_jax.estimation import RansacOptions, RefineOptions, estimate_relative_pose
    est = estimate_relative_pose(kpts0, kpts1, K0, K1, ransac=RansacOptions(max_iterations=5000),
                                 refine=RefineOptions(rival_models=0))

The defaults are those chosen by measurement (BENCHMARKS.md, "Estimator against its peers").
Before these structs the estimator took every option as a flat keyword argument; those
spellings still work, with a `DeprecationWarning` (`split_flat_options`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import warnings
from typing import Any

from fsnet_jax.errors import InputError

STOPPING_INLIERS = ("tau", "threshold")
LOCAL_OPTIMIZATIONS = ("irls", "lo-ransac")
# The sampling budget (chosen by measurement against poselib, whose defaults are 1000 / 100000
# samples).
DEFAULT_MIN_ITERATIONS = 50
DEFAULT_MAX_ITERATIONS = 100_000
# The last polish's MAGSAC++ tau_max in threshold_px (chosen on development pairs).
FINAL_TAU_FACTOR = 4.5
# Noise adaptation: the smallest share of threshold_px the internal scales shrink to.
MIN_LOSS_SCALE = 0.33
DEFAULT_MAX_NFA = 1.0


def _number(name: str, value: Any, ok, expected: str) -> None:
    bad = isinstance(value, bool) or not isinstance(value, numbers.Real)
    if bad or not ok(value):
        raise InputError(f"{name}: expected {expected}, got {value!r}")


def _integer(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise InputError(f"{name}: expected an integer >= {low}, got {value!r}")


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise InputError(f"{name}: expected one of {', '.join(choices)}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class RansacOptions:
    """The robust loop: sampling, scoring, stopping and the significance test.

    confidence: stop once an all-inlier sample was drawn with this probability,
      1 - (1 - w^s)^k >= confidence (w: the best model's inlier share, k: samples drawn).
    min_iterations, max_iterations: bounds on the minimal samples drawn; min_iterations None is
      min(DEFAULT_MIN_ITERATIONS = 50, max_iterations).
    batch_size: minimal samples solved per vectorised batch.
    tau_factor: MAGSAC++ tau_max = tau_factor * threshold_px.
    stopping_inliers: the inlier share w of the stopping criterion: "threshold" (within
      threshold_px, poselib's count) or "tau" (within tau_max, MAGSAC++'s: it over-states the
      share of accurate inliers with 1 px noise and stops several times earlier where inliers
      are few).
    trials_factor: the stopping criterion's sample count times this (poselib's
      dyn_num_trials_mult).
    bail_out: abandon scoring a sampled model once a random subset of the correspondences shows
      it is unlikely to beat the best so far (Capel's test; from 256 correspondences on, method
      "magsac" only).
    cheirality: E only: MAGSAC++ quality counts only the correspondences that the model's pose
      puts in front of both cameras (near-planar scenes otherwise prefer poses far off).
    max_nfa: the significance level: a model is accepted when its number of false alarms (the
      expected number of models as well supported by random matches;
      `estimation.significance`) is below max_nfa. Smaller is stricter; inf turns the test, and
      sampling's early exit on insignificant support, off.
    """

    confidence: float = 0.9999
    min_iterations: int | None = None
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    batch_size: int = 256
    tau_factor: float = 3.0
    stopping_inliers: str = "threshold"
    trials_factor: float = 1.0
    bail_out: bool = True
    cheirality: bool = True
    max_nfa: float = DEFAULT_MAX_NFA

    def __post_init__(self):
        _number("confidence", self.confidence, lambda v: 0.0 < v < 1.0,
                "a probability in (0, 1)")
        _integer("max_iterations", self.max_iterations, 1)
        if self.min_iterations is not None:
            _integer("min_iterations", self.min_iterations, 0)
            if self.min_iterations > self.max_iterations:
                raise InputError(f"min_iterations / max_iterations: expected 0 <= min <= max, "
                                 f"got {self.min_iterations} / {self.max_iterations}")
        _integer("batch_size", self.batch_size, 1)
        _number("tau_factor", self.tau_factor, lambda v: math.isfinite(v) and v >= 1.0,
                "a number >= 1")
        _choice("stopping_inliers", self.stopping_inliers, STOPPING_INLIERS)
        _number("trials_factor", self.trials_factor, lambda v: math.isfinite(v) and v > 0,
                "a positive number")
        _number("max_nfa", self.max_nfa, lambda v: v > 0,
                "a positive number (inf: no significance test)")

    @property
    def sample_floor(self) -> int:
        """min_iterations, its default resolved (lowered to a smaller max_iterations)."""
        if self.min_iterations is None:
            return min(DEFAULT_MIN_ITERATIONS, self.max_iterations)
        return self.min_iterations


@dataclasses.dataclass(frozen=True)
class RefineOptions:
    """Local optimisation in the loop, the final refinement and noise adaptation.

    local_optimization: "irls" (MAGSAC++-weighted LM over all correspondences,
      sigma-consensus++ style) or "lo-ransac" (inner RANSAC on non-minimal samples of the
      inliers).
    lo_iterations: LM steps of each local optimisation (0: none).
    final_iterations: LM steps of the final refinement over all correspondences (three times as
      many, to a tighter tolerance, for F).
    final_starts: the final refinement starts from the best model and the final_starts - 1
      models that were best before it (method "magsac"); the highest MAGSAC++ quality wins.
    rival_models: the final refinement also starts from this many distinct rivals (the
      best-scored sampled models whose inliers share less than 80 % with the best's and each
      other's, locally optimised first; method "magsac"). 0: none.
    final_tau_factor: the chosen model's last polish is on the MAGSAC++ loss with tau_max =
      final_tau_factor * threshold_px over its support (wider than the loop's, which
      down-weights accurate inliers of 1 px noise). Equal to tau_factor: no wide polish.
    noise_adaptive: a second estimate with every internal scale shrunk to the measured noise
      where the first estimate's inliers are far more precise than threshold_px.
    min_loss_scale: the smallest share of threshold_px that noise adaptation shrinks to.
    """

    local_optimization: str = "irls"
    lo_iterations: int = 5
    final_iterations: int = 30
    final_starts: int = 3
    rival_models: int = 6
    final_tau_factor: float = FINAL_TAU_FACTOR
    noise_adaptive: bool = True
    min_loss_scale: float = MIN_LOSS_SCALE

    def __post_init__(self):
        _choice("local_optimization", self.local_optimization, LOCAL_OPTIMIZATIONS)
        _integer("lo_iterations", self.lo_iterations, 0)
        _integer("final_iterations", self.final_iterations, 0)
        _integer("final_starts", self.final_starts, 1)
        _integer("rival_models", self.rival_models, 0)
        _number("final_tau_factor", self.final_tau_factor,
                lambda v: math.isfinite(v) and v >= 1.0, "a number >= 1")
        _number("min_loss_scale", self.min_loss_scale,
                lambda v: math.isfinite(v) and 0.0 < v <= 1.0, "a number in (0, 1]")


@dataclasses.dataclass(frozen=True)
class FSNetOptions:
    """FSNet in the loop (the fsnet_* methods).

    num_candidates: models FSNet rescores ("fsnet_candidate_filter"; None: the paper's 20 for E,
      10 for F).
    max_hypotheses: sampled hypotheses FSNet scores (method "fsnet").
    """

    num_candidates: int | None = None
    max_hypotheses: int = 500

    def __post_init__(self):
        if self.num_candidates is not None:
            _integer("num_candidates", self.num_candidates, 1)
        _integer("max_hypotheses", self.max_hypotheses, 1)


# The flat keyword arguments of the estimator before the structs -> (struct, field).
FLAT_OPTIONS = {
    **{f.name: ("ransac", f.name) for f in dataclasses.fields(RansacOptions)},
    **{f.name: ("refine", f.name) for f in dataclasses.fields(RefineOptions)},
    "num_candidates": ("fsnet", "num_candidates"),
    "fsnet_max_hypotheses": ("fsnet", "max_hypotheses"),
}


def split_flat_options(flat: dict[str, Any], ransac: RansacOptions, refine: RefineOptions,
                       fsnet: FSNetOptions, *, warn: bool = True, caller: str = "estimator"
                       ) -> tuple[RansacOptions, RefineOptions, FSNetOptions]:
    """The structs with the flat keyword options of `flat` (e.g. {"max_iterations": 500})
    written into them; a DeprecationWarning per call naming the struct fields to use (unless
    warn=False: command lines and benchmarks with flat knobs), a TypeError for unknown names."""
    unknown = sorted(set(flat) - set(FLAT_OPTIONS))
    if unknown:
        raise TypeError(f"{caller}() got unexpected keyword arguments {unknown}")
    if not flat:
        return ransac, refine, fsnet
    structs = {"ransac": ransac, "refine": refine, "fsnet": fsnet}
    changes: dict[str, dict[str, Any]] = {"ransac": {}, "refine": {}, "fsnet": {}}
    for name, value in flat.items():
        struct, field = FLAT_OPTIONS[name]
        changes[struct][field] = value
    if warn:
        moved = ", ".join(f"{n} -> {FLAT_OPTIONS[n][0]}="
                          f"{type(structs[FLAT_OPTIONS[n][0]]).__name__}({FLAT_OPTIONS[n][1]}=...)"
                          for n in flat)
        warnings.warn(f"{caller}: flat option keywords are deprecated; use the option structs: "
                      f"{moved}", DeprecationWarning, stacklevel=4)
    out = {k: dataclasses.replace(v, **changes[k]) if changes[k] else v
           for k, v in structs.items()}
    return out["ransac"], out["refine"], out["fsnet"]


def option_structs(**flat: Any) -> dict[str, Any]:
    """{"ransac": RansacOptions, "refine": RefineOptions, "fsnet": FSNetOptions} from the flat
    option names (FLAT_OPTIONS), for callers with flat knobs (benchmarks' --variant); other
    keywords (method, scorer, ...) pass through unchanged. No warning."""
    options = {k: v for k, v in flat.items() if k in FLAT_OPTIONS}
    rest = {k: v for k, v in flat.items() if k not in FLAT_OPTIONS}
    ransac, refine, fsnet = split_flat_options(options, RansacOptions(), RefineOptions(),
                                               FSNetOptions(), warn=False)
    return dict(rest, ransac=ransac, refine=refine, fsnet=fsnet)

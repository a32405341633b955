"""The two-view problems of the estimator's loop, after poselib's estimator classes: one pair's
matches and scales, with `generate` (minimal samples -> models), `score` (MAGSAC++ quality and
support), `refine` (robust LM) and `local_optimization`, for E (`EssentialProblem`: 5-point
samples in normalised coordinates, cheirality-aware scoring) and F (`FundamentalProblem`:
7-point samples in pixels). Also the input checks that build them.

Models are [3, 3] (E in normalised coordinates, F in pixels); every residual is the Sampson
distance in pixels of the model's pixel fundamental matrix (`pixel`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np

from fsnet_jax.errors import InputError
from fsnet_jax.estimation.significance import SCALES, estimate_log10_nfa, null_pairs
from fsnet_jax.geometry.magsac import BatchScorer, cheiral_scores
from fsnet_jax.geometry.minimal_solvers import five_point_batch, seven_point_batch
from fsnet_jax.geometry.refinement import REL_TOL, homogeneous, robust_lm
from fsnet_jax.geometry.two_view import normalize_points, sampson_signed

LOCAL_OPTIMIZATIONS = ("irls", "lo-ransac")


def sampson_px(F: np.ndarray, x0h: np.ndarray, x1h: np.ndarray) -> np.ndarray:
    """[M] Sampson distances (pixels, >= 0) of one pixel fundamental matrix F [3, 3] to
    [M, 3] homogeneous pixel correspondences: the loop's, the noise estimate's and the
    reported inliers' residual, F not rescaled (as the robust LM's compiled residuals)."""
    return np.abs(sampson_signed(F, x0h, x1h, unit_norm=False))


@dataclasses.dataclass
class TwoViewProblem:
    """One pair's matches and the loop's scales (pixels); `kind`-specific parts in subclasses."""

    kind: ClassVar[str]
    sample_size: ClassVar[int]

    x0: np.ndarray  # [M, 2] pixels
    x1: np.ndarray
    x0h: np.ndarray  # [M, 3] homogeneous pixels
    x1h: np.ndarray
    tau_px: float  # MAGSAC++ tau_max
    threshold_px: float  # the inlier threshold (the internal one after noise adaptation)
    scorer: BatchScorer
    support_px: float  # the inlier threshold of the stopping criterion
    distinct_px: float  # the inlier threshold of the distinctness test (the user's)
    max_nfa: float  # the significance level (inf: no test)
    progress: bool = False  # a progress bar once sampling has run a few seconds
    K0: np.ndarray | None = None  # [3, 3] intrinsics (E)
    K1: np.ndarray | None = None
    x0n: np.ndarray | None = None  # [M, 2] normalised coordinates (E)
    x1n: np.ndarray | None = None
    cheirality: bool = False  # E: score only the correspondences in front of both cameras
    null0: np.ndarray | None = None  # [P, 3] re-paired correspondences (`significance`)
    null1: np.ndarray | None = None

    def pixel(self, models: np.ndarray) -> np.ndarray:
        """[..., 3, 3] models -> fundamental matrices in pixels."""
        return models

    def generate(self, idx: np.ndarray) -> np.ndarray:
        """[B, s] sample indices -> [H, 3, 3] models (all real solutions)."""
        raise NotImplementedError

    def score(self, models: np.ndarray, bail_quality: float | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """[H, 3, 3] models -> MAGSAC++ quality [H] (higher is better) and support [H] (within
        support_px); `bail_quality` enables the bail-out test (`BatchScorer.score`)."""
        return self.scorer.score(self.pixel(models), bail_quality=bail_quality)

    def quality(self, model: np.ndarray) -> tuple[float, int]:
        """MAGSAC++ quality (float64, pixels) and the count within support_px of one model."""
        q, support = self.score(model[None])
        return float(q[0]), int(support[0])

    def inliers(self, model: np.ndarray, px: float) -> np.ndarray:
        """[M] bool: within px (Sampson, pixels)."""
        return self.residuals(model) < px

    def residuals(self, model: np.ndarray) -> np.ndarray:
        """[M] Sampson distances (pixels) of one model to every correspondence."""
        return sampson_px(self.pixel(model), self.x0h, self.x1h)

    def refine(self, model: np.ndarray, tau_px: float, iterations: int,
               mask: np.ndarray | None = None, rel_tol: float = REL_TOL) -> np.ndarray:
        """The robust (MAGSAC++, tau_max = tau_px) Levenberg-Marquardt fit from `model` over
        the correspondences (those of the [M] bool `mask` where given)."""
        x0h, x1h = (self.x0h, self.x1h) if mask is None else (self.x0h[mask], self.x1h[mask])
        return robust_lm(model, x0h, x1h, self.kind, tau_px, self.K0, self.K1,
                         iterations=iterations, rel_tol=rel_tol)[0]

    def local_optimization(self, model: np.ndarray, how: str, iterations: int,
                           rng: np.random.Generator) -> np.ndarray:
        """Polishes a model: "irls" (MAGSAC++-weighted LM over every correspondence) or
        "lo-ransac" (Chum's inner RANSAC: LM fits to 10 non-minimal samples of the inliers, the
        best by MAGSAC++ quality over all correspondences)."""
        if how == "irls":
            return self.refine(model, self.tau_px, iterations)
        inliers = np.flatnonzero(self.inliers(model, self.threshold_px))
        size = min(len(inliers), 4 * self.sample_size)
        best, best_q = model, self.quality(model)[0]
        if size <= self.sample_size:
            return model
        for _ in range(10):
            sub = rng.choice(inliers, size, replace=False)
            fit = robust_lm(best, self.x0h[sub], self.x1h[sub], self.kind, self.tau_px, self.K0,
                            self.K1, iterations=iterations)[0]
            q = self.quality(fit)[0]
            if q > best_q:
                best, best_q = fit, q
        return best

    def significance(self, model: np.ndarray, sampled: tuple[np.ndarray, ...] = (),
                     samples: int = 0) -> tuple[float, float]:
        """log10 NFA at threshold_px of the estimate `model` (F: with its `sampled` models of
        the `samples` minimal samples drawn so far), and the model's chance share within
        threshold_px (`significance.estimate_log10_nfa`)."""
        if self.null0 is None:
            self.null0, self.null1 = null_pairs(self.x0h, self.x1h)
        radii = np.asarray(SCALES) * self.threshold_px
        return estimate_log10_nfa(self.kind, self.pixel(model),
                                  [self.pixel(m) for m in sampled], samples, self.x0h,
                                  self.x1h, self.null0, self.null1, radii)


@dataclasses.dataclass
class FundamentalProblem(TwoViewProblem):
    """F from 7-point samples in pixels, the models whose sample is not on one side of their
    epipole dropped (the oriented epipolar constraint: about 95 % of the models of random
    samples, none of an all-inlier one but for noise at the epipole)."""

    kind: ClassVar[str] = "F"
    sample_size: ClassVar[int] = 7

    def generate(self, idx: np.ndarray) -> np.ndarray:
        models, valid = seven_point_batch(self.x0[idx], self.x1[idx], oriented=True)
        return models[valid]


@dataclasses.dataclass
class EssentialProblem(TwoViewProblem):
    """E from 5-point samples in normalised coordinates; with `cheirality`, MAGSAC++ quality
    and inliers count only the correspondences the model's pose puts in front of both
    cameras."""

    kind: ClassVar[str] = "E"
    sample_size: ClassVar[int] = 5

    def pixel(self, models: np.ndarray) -> np.ndarray:
        return np.linalg.inv(self.K1).T @ models @ np.linalg.inv(self.K0)

    def generate(self, idx: np.ndarray) -> np.ndarray:
        models, valid = five_point_batch(self.x0n[idx], self.x1n[idx])
        return models[valid]

    def score(self, models: np.ndarray, bail_quality: float | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        if self.cheirality:
            q, support, _ = cheiral_scores(models, self.pixel(models), self.x0, self.x1,
                                           self.x0n, self.x1n, self.tau_px, self.support_px,
                                           front_px=0.0)
            return q, support
        return super().score(models, bail_quality)

    def inliers(self, model: np.ndarray, px: float) -> np.ndarray:
        mask = self.residuals(model) < px
        if self.cheirality:
            mask &= cheiral_scores(model[None], self.pixel(model)[None], self.x0, self.x1,
                                   self.x0n, self.x1n, self.tau_px, self.support_px,
                                   front_px=px)[2][0]
        return mask


def make_problem(kind: str, x0: np.ndarray, x1: np.ndarray, K0: np.ndarray | None,
                 K1: np.ndarray | None, threshold_px: float, tau_factor: float,
                 stopping_inliers: str, cheirality: bool, max_nfa: float,
                 distinct_px: float | None = None, progress: bool = False) -> TwoViewProblem:
    """The problem of checked [M, 2] pixel matches (and, for E, intrinsics) at one threshold."""
    support_px = float(threshold_px if stopping_inliers == "threshold"
                       else tau_factor * threshold_px)
    common = dict(
        x0=x0, x1=x1, x0h=homogeneous(x0), x1h=homogeneous(x1),
        tau_px=float(tau_factor * threshold_px), threshold_px=float(threshold_px),
        scorer=BatchScorer(x0, x1, float(tau_factor * threshold_px), support_px),
        support_px=support_px, distinct_px=float(distinct_px or threshold_px),
        max_nfa=float(max_nfa), progress=bool(progress))
    if kind == "F":
        return FundamentalProblem(**common)
    return EssentialProblem(**common, K0=K0, K1=K1, x0n=normalize_points(x0, K0),
                            x1n=normalize_points(x1, K1), cheirality=bool(cheirality))


# ------------------------------------------------------------------------------------------------
# Input checks


def pixel_points(x: Any, name: str) -> np.ndarray:
    """[M, 2] float64 pixel coordinates, every row finite; InputError naming `name`."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name}: expected an [M, 2] array of pixel coordinates ({err})") from None
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"{name}: expected an [M, 2] array of pixel coordinates, got shape "
                         f"{a.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if len(bad):
        raise InputError(f"{name}: {len(bad)} rows are not finite (first: row {bad[0]}); drop "
                         "them before estimation")
    return a


def intrinsics_matrix(K: Any, name: str) -> np.ndarray:
    """A finite, invertible [3, 3] intrinsics matrix with positive focal lengths."""
    try:
        a = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name}: expected a [3, 3] intrinsics matrix ({err})") from None
    if a.shape != (3, 3):
        raise InputError(f"{name}: expected a [3, 3] intrinsics matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: intrinsics must be finite, got {a.tolist()}")
    if a[0, 0] <= 0 or a[1, 1] <= 0 or abs(np.linalg.det(a)) < 1e-12:
        raise InputError(f"{name}: expected positive focal lengths and an invertible matrix, got "
                         f"{a.tolist()}")
    return a


def match_score_array(match_scores: Any, m: int) -> np.ndarray | None:
    """[m] float64 match scores (higher is better; PROSAC's order) or None; InputError if not
    m finite numbers."""
    if match_scores is None:
        return None
    expected = f"expected [{m}] finite scores (higher is better)"
    try:
        s = np.asarray(match_scores, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"match_scores: {expected} ({err})") from None
    if s.shape != (m,):
        raise InputError(f"match_scores: {expected}, got shape {s.shape}")
    bad = np.flatnonzero(~np.isfinite(s))
    if len(bad):
        raise InputError(f"match_scores: {len(bad)} scores are not finite (first: index {bad[0]}); "
                         f"{expected}")
    return s

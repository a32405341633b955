"""Two-view estimation from matches: `estimate_relative_pose` (E) and `estimate_fundamental` (F).

The loop (one pair per call, NumPy + compiled numba kernels):
1. Minimal samples are drawn in vectorised batches (uniform, or PROSAC order when match scores
   are given) and solved by the batched 5-point / 7-point solvers (`geometry.minimal_solvers`).
2. Every solution is scored with MAGSAC++ (`geometry.magsac`) on the pixel Sampson distance,
   for E over the correspondences that the model's pose puts in front of both cameras only
   (`cheirality`; only the models whose plain quality could still win are rescored so),
   with a bail-out test against the best model so far from 256 correspondences on; each time a
   batch holds a model better than the best so far, local optimisation (a few MAGSAC++-weighted
   IRLS / Levenberg-Marquardt steps over all correspondences, sigma-consensus++ style;
   `geometry.refinement.robust_lm`) polishes it.
3. Sampling stops when the standard confidence criterion is met,
   1 - (1 - w^s)^k >= confidence, with w the share of correspondences within threshold_px of
   the best model (as poselib counts; within tau_max, as MAGSAC++ does, with
   stopping_inliers="tau") and k the minimal samples drawn (times trials_factor), within
   [min_iterations, max_iterations]. With PROSAC, w may also be the share among the top-scored
   points that the draws come from (at least 20 s of them).
4. The best model gets a final robust Levenberg-Marquardt over all correspondences, and so do
   the models that were best before it and a few distinct rivals (sampled models explaining
   other inliers, locally optimised); the highest MAGSAC++ quality wins. The winner is then
   polished on a wider MAGSAC++ loss (tau_max = final_tau_factor * threshold_px) over its
   support within the loop's tau_max (for F to a tight tolerance). The reported inliers are
   those within `threshold_px` (Sampson, pixels), and for E the pose is the decomposition whose
   triangulated *inliers* lie in front of both cameras.
5. Noise adaptation (`noise_adaptive`): the defaults scale every internal threshold for inlier
   noise of about threshold_px (MAGSAC++ tau_max = 3 threshold_px). Where the first estimate's
   support says the noise is far smaller (a robust scale estimate, `noise_scale_px`, below
   half of threshold_px even at two standard errors above it), the estimate is run again with
   every internal scale shrunk to max(noise, min_loss_scale * threshold_px), the first
   estimate among the final starts; the reported inliers are still those within threshold_px.

FSNet in the loop (`method`): "fsnet_candidate_filter" (formerly "fsnet_candidates") rescores
the k best distinct models after MAGSAC++ and local optimisation with FSNet;
"fsnet_corresp_filter" does so only for pairs with at most 100 correspondences (the paper's
0-100 bin) and uses MAGSAC++ otherwise; "fsnet" scores the sampled hypotheses themselves (at
most `fsnet_max_hypotheses`). The pair is encoded once per call.

Conventions: keypoints in pixels of the original images, x1^T F x0 = 0, x1 = R x0 + t, unit t.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from fsnet_jax.atomic_io import json_dumps
from fsnet_jax.deprecations import canonical_method
from fsnet_jax.errors import InputError
from fsnet_jax.estimation.degeneracy import inlier_degeneracy, point_degeneracy
from fsnet_jax.estimation.sampling import (
    prosac_samples,
    prosac_schedule,
    schedule_size,
    uniform_samples,
)
from fsnet_jax.estimation.significance import (
    SCALES,
    chance_shares,
    log10_nfa,
    min_significant_support,
    null_pairs,
)
from fsnet_jax.geometry.magsac import BatchScorer, cheiral_scores
from fsnet_jax.geometry.minimal_solvers import five_point_batch, seven_point_batch
from fsnet_jax.geometry.refinement import REL_TOL, homogeneous, robust_lm
from fsnet_jax.geometry.two_view import normalize_points, pose_from_essential, sampson_signed

METHODS = ("magsac", "fsnet_candidate_filter", "fsnet_corresp_filter", "fsnet")
# The paper's candidate filter keeps the 10 (F) / 20 (E) best MAGSAC++ models for FSNet.
DEFAULT_CANDIDATES = {"F": 10, "E": 20}
# The paper's correspondence filter hands pairs with 0-100 correspondences to FSNet.
CORRESP_FILTER_MAX = 100
STOPPING_INLIERS = ("tau", "threshold")
# The sampling budget (BENCHMARKS.md, issue 10: chosen by measurement against poselib, whose
# defaults are 1000 / 100000 samples).
DEFAULT_MIN_ITERATIONS = 50
DEFAULT_MAX_ITERATIONS = 100_000
# Rivals (`rival_models`): the best few models of each batch are kept for the final comparison.
RIVALS_PER_BATCH = 3
# The last polish's MAGSAC++ tau_max in threshold_px (`final_tau_factor`; chosen on development
# pairs, BENCHMARKS.md, issue 10).
FINAL_TAU_FACTOR = 4.5
# Noise adaptation (`noise_adaptive`): a second estimate at the measured noise scale when it is
# below this share of threshold_px, at least `min_loss_scale` of it.
ADAPT_BELOW = 0.5
MIN_LOSS_SCALE = 0.33
# Model significance (`max_nfa`, `estimation.significance`): sampling gives up once no model is
# significant after the samples that, with the stopping confidence, draw one all-inlier sample
# from this inlier share (or the share a significant model would need, if higher): the least
# inlier share that the estimator is sure to find.
EXIT_INLIER_SHARE = 0.25
DEFAULT_MAX_NFA = 1.0
# With progress=True, a sampling loop still running after this many seconds shows a bar.
PROGRESS_AFTER_S = 2.0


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


# ------------------------------------------------------------------------------------------------
# Input checks


def _points(x: Any, name: str) -> np.ndarray:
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


def _intrinsics(K: Any, name: str) -> np.ndarray:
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


def _check_options(method, threshold_px, confidence, min_iterations, max_iterations,
                   match_scores, m, tau_factor, batch_size):
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if not (np.isfinite(threshold_px) and threshold_px > 0):
        raise InputError(f"threshold_px: expected a positive number of pixels, got {threshold_px}")
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence: expected a probability in (0, 1), got {confidence}")
    if int(max_iterations) < 1 or int(min_iterations) < 0 or min_iterations > max_iterations:
        raise InputError(f"min_iterations / max_iterations: expected 0 <= min <= max, max >= 1, "
                         f"got {min_iterations} / {max_iterations}")
    if not (np.isfinite(tau_factor) and tau_factor >= 1.0):
        raise InputError(f"tau_factor: expected a number >= 1, got {tau_factor}")
    if int(batch_size) < 1:
        raise InputError(f"batch_size: expected >= 1, got {batch_size}")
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


# ------------------------------------------------------------------------------------------------
# The loop


def _sampson_px(F: np.ndarray, x0h: np.ndarray, x1h: np.ndarray) -> np.ndarray:
    """[M] Sampson distances (pixels, >= 0) of one pixel fundamental matrix F [3, 3] to
    [M, 3] homogeneous pixel correspondences: the loop's, the noise estimate's and the
    reported inliers' residual, F not rescaled (as the robust LM's compiled residuals)."""
    return np.abs(sampson_signed(F, x0h, x1h, unit_norm=False))


@dataclasses.dataclass
class _Problem:
    kind: str
    x0: np.ndarray  # [M, 2] pixels
    x1: np.ndarray
    x0h: np.ndarray  # [M, 3] homogeneous pixels
    x1h: np.ndarray
    K0: np.ndarray | None
    K1: np.ndarray | None
    x0n: np.ndarray | None  # normalised (E)
    x1n: np.ndarray | None
    tau_px: float
    threshold_px: float
    scorer: BatchScorer
    support_px: float  # the inlier threshold of the stopping criterion
    cheirality: bool = False  # E: score only the correspondences in front of both cameras
    distinct_px: float = 0.0  # the inlier threshold of the distinctness test (the user's)
    max_nfa: float = DEFAULT_MAX_NFA  # the significance level (inf: no test)
    null0: np.ndarray | None = None  # [P, 3] re-paired correspondences (`significance`)
    null1: np.ndarray | None = None
    progress: bool = False  # a progress bar once sampling has run PROGRESS_AFTER_S

    @property
    def sample_size(self) -> int:
        return 5 if self.kind == "E" else 7

    def pixel(self, models: np.ndarray) -> np.ndarray:
        """[..., 3, 3] models -> fundamental matrices in pixels."""
        if self.kind == "E":
            return np.linalg.inv(self.K1).T @ models @ np.linalg.inv(self.K0)
        return models

    def solve(self, idx: np.ndarray) -> np.ndarray:
        """[B, s] sample indices -> [H, 3, 3] models (all real solutions)."""
        if self.kind == "E":
            models, valid = five_point_batch(self.x0n[idx], self.x1n[idx])
        else:
            models, valid = seven_point_batch(self.x0[idx], self.x1[idx])
        return models[valid]

    def score(self, models: np.ndarray, bail_quality: float | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """[H, 3, 3] models -> MAGSAC++ quality [H] and support [H] (within support_px); with
        `cheirality`, over the correspondences in front of both cameras only."""
        if self.cheirality:
            q, support, _ = cheiral_scores(models, self.pixel(models), self.x0, self.x1,
                                           self.x0n, self.x1n, self.tau_px, self.support_px)
            return q, support
        return self.scorer.score(self.pixel(models), bail_quality=bail_quality)

    def quality(self, model: np.ndarray) -> tuple[float, int]:
        """MAGSAC++ quality (float64, pixels) and the count within support_px of one model."""
        q, support = self.score(model[None])
        return float(q[0]), int(support[0])

    def inliers(self, model: np.ndarray, px: float) -> np.ndarray:
        """[M] bool: within px (Sampson, pixels) and, with `cheirality`, in front of both
        cameras for the model's pose."""
        mask = self.residuals(model) < px
        if self.cheirality:
            mask &= cheiral_scores(model[None], self.pixel(model)[None], self.x0, self.x1,
                                   self.x0n, self.x1n, self.tau_px, self.support_px)[2][0]
        return mask

    def residuals(self, model: np.ndarray) -> np.ndarray:
        """[M] Sampson distances (pixels) of one model to every correspondence."""
        return _sampson_px(self.pixel(model), self.x0h, self.x1h)

    def significance(self, model: np.ndarray) -> tuple[float, float]:
        """log10 NFA of one model at threshold_px, and its chance share within threshold_px."""
        if self.null0 is None:
            self.null0, self.null1 = null_pairs(self.x0h, self.x1h)
        radii = np.asarray(SCALES) * self.threshold_px
        alpha = chance_shares(self.pixel(model), self.null0, self.null1, radii)
        return (log10_nfa(self.kind, self.residuals(model), alpha, radii),
                float(alpha[SCALES.index(1.0)]))


def _required_samples(inlier_ratio: float, s: int, confidence: float) -> float:
    if inlier_ratio >= 1.0:
        return 0.0
    p = inlier_ratio**s
    if p <= 0.0:
        return math.inf
    return math.log(1.0 - confidence) / math.log1p(-p)


LOCAL_OPTIMIZATIONS = ("irls", "lo-ransac")


def _local_optimization(prob: _Problem, model: np.ndarray, how: str, iterations: int,
                        rng: np.random.Generator) -> np.ndarray:
    """Polishes a model: "irls" (MAGSAC++-weighted LM over every correspondence) or "lo-ransac"
    (Chum's inner RANSAC: LM fits to 10 non-minimal samples of the inliers, the best by MAGSAC++
    quality over all correspondences)."""
    if how == "irls":
        return robust_lm(model, prob.x0h, prob.x1h, prob.kind, prob.tau_px, prob.K0, prob.K1,
                         iterations=iterations)[0]
    inliers = np.flatnonzero(prob.inliers(model, prob.threshold_px))
    size = min(len(inliers), 4 * prob.sample_size)
    best, best_q = model, prob.quality(model)[0]
    if size <= prob.sample_size:
        return model
    for _ in range(10):
        sub = rng.choice(inliers, size, replace=False)
        fit = robust_lm(best, prob.x0h[sub], prob.x1h[sub], prob.kind, prob.tau_px, prob.K0,
                        prob.K1, iterations=iterations)[0]
        q = prob.quality(fit)[0]
        if q > best_q:
            best, best_q = fit, q
    return best


@dataclasses.dataclass
class _LoopResult:
    best: np.ndarray | None
    best_quality: float
    iterations: int
    refinements: int
    candidates: list  # [(quality, model)] best of each batch: FSNet's candidates, the rivals
    sampled: list  # [H, 3, 3] arrays of the first sampled hypotheses (method "fsnet")
    timings: dict
    previous_bests: list  # the models that were best before `best` (oldest first)


def _sample_and_score(prob: _Problem, rng: np.random.Generator, order: np.ndarray | None,
                      confidence: float, min_iterations: int, max_iterations: int,
                      batch_size: int, lo_iterations: int, local_optimization: str,
                      keep_candidates: int, keep_sampled: int,
                      trials_factor: float = 1.0, bail_out: bool = True,
                      keep_per_batch: int = 1) -> _LoopResult:
    m = len(prob.x0)
    s = prob.sample_size
    schedule = prosac_schedule(m, s) if order is not None else None
    timings = {"sampling": 0.0, "solving": 0.0, "scoring": 0.0, "local_optimization": 0.0}
    best, best_q, best_support = None, -np.inf, 0
    previous_bests: list = []
    drawn, refinements = 0, 0
    candidates: list = []
    sampled: list = []
    n_sampled = 0
    needed = float(max(min_iterations, 1))
    # Significance (`max_nfa`): until a model is significant, sampling stops after give_up draws.
    testing = math.isfinite(prob.max_nfa)
    significant = not testing
    give_up = max(float(min_iterations), _required_samples(EXIT_INLIER_SHARE, s, confidence))
    least_alpha = 1.0
    t_loop, bar = time.perf_counter(), None
    while drawn < max_iterations and (drawn < min_iterations or drawn < needed) and (
            significant or drawn < give_up):
        if bar is not None:
            bar.n = drawn
            bar.set_postfix(best_support=best_support, refresh=False)
            bar.update(0)
        elif prob.progress and time.perf_counter() - t_loop > PROGRESS_AFTER_S:
            bar = tqdm(total=max_iterations, initial=drawn, desc=f"estimate {prob.kind}",
                       unit="sample", leave=False, dynamic_ncols=True)
        batch = int(min(max_iterations - drawn,
                        max(batch_size // 4, min(batch_size, needed - drawn))))
        batch = max(batch, 1)
        t0 = time.perf_counter()
        if order is None:
            idx = uniform_samples(rng, m, s, batch)
        else:
            idx = order[prosac_samples(rng, schedule, drawn, s, batch)]
        t1 = time.perf_counter()
        models = prob.solve(idx)
        t2 = time.perf_counter()
        drawn += batch
        timings["sampling"] += t1 - t0
        timings["solving"] += t2 - t1
        if len(models) == 0:
            continue
        if n_sampled < keep_sampled:
            sampled.append(models[: keep_sampled - n_sampled])
            n_sampled += len(sampled[-1])
        # The bail-out test only for plain MAGSAC++: FSNet's candidates need every score.
        scores, supports = prob.scorer.score(
            prob.pixel(models), bail_quality=best_q if (bail_out and keep_candidates <= 1)
            else None)
        if prob.cheirality:
            scores, supports = _cheiral_rescore(prob, models, scores,
                                                max(keep_candidates, keep_per_batch))
        if keep_candidates > 1:
            top = np.argsort(-scores, kind="stable")[:keep_candidates]
        elif keep_per_batch > 1:
            # Rivals for the final comparison (`_estimate`): the batch's best few that the
            # bail-out test did not abandon.
            top = np.argsort(-scores, kind="stable")[:keep_per_batch]
            top = top[:max(1, int(np.sum(np.isfinite(scores[top]))))]
        else:
            top = np.array([int(np.argmax(scores))])
        t3 = time.perf_counter()
        timings["scoring"] += t3 - t2
        for i in top[1:]:
            candidates.append((float(scores[i]), models[i]))
        q, support = float(scores[top[0]]), int(supports[top[0]])
        candidates.append((q, models[top[0]]))
        if q > best_q:
            if best is not None:
                previous_bests.append(best)
            best, best_q, best_support = models[top[0]], q, support
            if lo_iterations > 0:
                refined = _local_optimization(prob, best, local_optimization, lo_iterations,
                                              rng)
                refinements += 1
                q_lo, support_lo = prob.quality(refined)
                if q_lo > best_q:
                    best, best_q, best_support = refined, q_lo, support_lo
            needed = trials_factor * _required_samples(best_support / m, s, confidence)
            if not significant:
                # The least support a significant model could have, at the smallest chance
                # share of the models that were best so far (a model of a higher share needs
                # more support, and one poor model must not end the search early).
                nfa, alpha = prob.significance(best)
                significant = nfa < math.log10(prob.max_nfa)
                least_alpha = min(least_alpha, alpha)
                k_min = min_significant_support(prob.kind, m, least_alpha, prob.max_nfa)
                give_up = max(float(min_iterations), _required_samples(
                    max(EXIT_INLIER_SHARE, min(k_min / m, 1.0)), s, confidence))
            if order is not None:
                # PROSAC draws from the top of the score order: an all-inlier sample is as
                # likely as the best model's inlier share there (over at least 20 s points, so
                # that a model never vouches for its own sample).
                top = order[: min(m, max(20 * s, int(schedule_size(schedule, drawn, s))))]
                r_top = prob.residuals(best)[top]
                needed = min(needed, trials_factor * _required_samples(
                    float(np.mean(r_top < prob.support_px)), s, confidence))
        timings["local_optimization"] += time.perf_counter() - t3
    if bar is not None:
        bar.close()
    return _LoopResult(best, best_q, drawn, refinements, candidates, sampled, timings,
                       previous_bests)


CHEIRAL_CHUNK = 8


def _cheiral_rescore(prob: _Problem, models: np.ndarray, raw: np.ndarray, k: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The batch's k best models by the cheirality-aware quality (`_Problem.score`), found
    without rescoring all of them: a model's plain MAGSAC++ quality `raw` bounds its
    cheirality-aware one from above, so models are rescored in descending raw order until the
    next raw quality cannot beat the k-th best rescored one. The rest get -inf."""
    quality = np.full(len(raw), -np.inf)
    support = np.zeros(len(raw), np.int64)
    order = np.argsort(-raw, kind="stable")
    order = order[np.isfinite(raw[order])]
    done = 0
    while done < len(order):
        chunk = order[done:done + CHEIRAL_CHUNK]
        quality[chunk], support[chunk] = prob.score(models[chunk])
        done += len(chunk)
        if done < len(order) and done >= k:
            kth = np.partition(quality[order[:done]], done - k)[done - k]
            if raw[order[done]] <= kth:
                break
    return quality, support


def _distinct_candidates(prob: _Problem, candidates: list, k: int, lo_iterations: int,
                         local_optimization: str, rng: np.random.Generator,
                         exclude: tuple[np.ndarray, ...] = ()) -> list[np.ndarray]:
    """The k best distinct models after local optimisation (distinct: inlier sets that share
    less than 80 % of the smaller one, with each other and with the `exclude` models')."""
    out: list[np.ndarray] = []
    # At the user's threshold_px also in a noise-adapted second estimate: at its smaller scale,
    # partial fits of one motion overlap less and filled FSNet's slots (the two-motion pair of
    # tests/test_estimation_fsnet.py).
    masks: list[np.ndarray] = [prob.inliers(model, prob.distinct_px) for model in exclude]
    for _, model in sorted(candidates, key=lambda c: -c[0]):
        if len(out) >= k:
            break
        mask = prob.inliers(model, prob.distinct_px)
        # Models explaining (almost) the same inliers are one model to FSNet; polishing them
        # would converge to the same local optimum. The overlap is measured on the smaller set:
        # with the longer sampling of the threshold stopping count, 20 partial fits of one
        # motion (Jaccard overlaps < 0.9 with each other) filled the k slots and left the
        # second motion out (the two-motion pair of tests/test_estimation_fsnet.py).
        if any(np.sum(mask & m0) >= 0.8 * max(min(np.sum(mask), np.sum(m0)), 1)
               for m0 in masks):
            continue
        out.append(_local_optimization(prob, model, local_optimization, lo_iterations, rng))
        masks.append(mask)
    return out


def _fsnet_choose(prob: _Problem, models: list[np.ndarray] | np.ndarray, scorer, image0, image1
                  ) -> tuple[int, float, float]:
    """FSNet's preferred model (one encoding of the pair): index, predicted e_t and e_R."""
    F = prob.pixel(np.asarray(models, np.float64))
    F = F / np.linalg.norm(F.reshape(len(F), 9), axis=1)[:, None, None]
    pred = np.asarray(scorer.score_images(image0, image1, F), np.float64).reshape(len(F), 2)
    err = np.where(np.all(np.isfinite(pred), axis=1), pred.max(axis=1), np.inf)
    i = int(np.argmin(err))
    return i, float(pred[i, 0]), float(pred[i, 1])


def _failure(kind, method, m, reason, iterations, threshold_px, seed, timings, refinements=0):
    return TwoViewEstimate(
        success=False, failure_reason=reason, kind=kind, method=method, E=None, F=None, R=None,
        t=None, inlier_mask=np.zeros(m, bool), num_inliers=0, inlier_ratio=0.0,
        iterations=iterations, model_score=0.0, refinements=refinements,
        threshold_px=float(threshold_px), seed=int(seed), timings=timings)


def noise_scale_px(x0: np.ndarray, x1: np.ndarray, F: np.ndarray, tau_px: float,
                   front: np.ndarray | None = None, dof: int = 0) -> tuple[float, int]:
    """A robust estimate of the inliers' noise, pixels, and the number of residuals it rests on.

    1.4826 * the median Sampson distance of the correspondences within tau_px of the pixel
    fundamental matrix F (and in `front`, an [M] bool mask, where given), times
    sqrt(n / (n - dof)) for a model of `dof` parameters fitted to those n residuals (a fitted
    model's residuals understate the noise: with 12 inliers of 1 px noise, F's median residual
    says about 0.3 px). nan with fewer than dof + 8 of them. x0, x1: [M, 2] pixels; F: [3, 3].
    For Gaussian noise of standard deviation sigma in each image coordinate the Sampson
    distance spreads by about sigma (BENCHMARKS.md, issue 10), so the estimate is about sigma.
    """
    r = _sampson_px(F, homogeneous(x0), homogeneous(x1))
    keep = r < tau_px
    if front is not None:
        keep &= front
    n = int(keep.sum())
    if n < dof + 8:
        return float("nan"), n
    return float(1.4826 * np.median(r[keep]) * math.sqrt(n / (n - dof))), n


_COMPILED: set = set()


def _compile(kind: str) -> float:
    """Seconds spent compiling (or loading from numba's cache) the kernels of `kind`'s
    estimator: the first call per process runs a small fixed problem first, so that the
    call's own timings measure the estimate alone (reported apart as timings["compile"])."""
    if kind in _COMPILED:
        return 0.0
    _COMPILED.add(kind)
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    X = np.c_[rng.uniform(-2, 2, (40, 2)), rng.uniform(4, 8, 40)]
    x0 = X[:, :2] / X[:, 2:] * 500 + [320, 240]
    Y = X + [0.5, 0.0, 0.1]
    x1 = Y[:, :2] / Y[:, 2:] * 500 + [320, 240]
    if kind == "E":
        estimate_relative_pose(x0, x1, K, K, max_iterations=200)
    else:
        estimate_fundamental(x0, x1, max_iterations=200)
    return time.perf_counter() - t0


def _estimate(kind: str, kpts0, kpts1, K0, K1, *, seed, max_nfa, **kw) -> TwoViewEstimate:
    """`_estimate_adaptive` with a fresh seed for seed=None, and its model's significance and
    degeneracy checked at threshold_px (a failure where either test fails)."""
    compile_s = _compile(kind)
    if seed is None:
        seed = int(np.random.default_rng().integers(2**63))
    elif isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed: expected a non-negative integer or None, got {seed!r}")
    if not (isinstance(max_nfa, (int, float, np.number)) and max_nfa > 0):
        raise InputError(f"max_nfa: expected a positive number (inf: no significance test), "
                         f"got {max_nfa!r}")
    res = _estimate_adaptive(kind, kpts0, kpts1, K0, K1, seed=int(seed), max_nfa=max_nfa, **kw)
    if compile_s:
        res.timings["compile"] = compile_s
    if not res.success:
        return res
    t0 = time.perf_counter()
    x0 = np.asarray(kpts0, np.float64)
    x1 = np.asarray(kpts1, np.float64)
    mask = res.inlier_mask
    reason = inlier_degeneracy(kind, x0[mask], x1[mask], res.threshold_px)
    thr = float(res.threshold_px)
    x0h, x1h = homogeneous(x0), homogeneous(x1)
    radii = np.asarray(SCALES) * thr
    null0, null1 = null_pairs(x0h, x1h)
    nfa = log10_nfa(kind, _sampson_px(res.F, x0h, x1h), chance_shares(res.F, null0, null1, radii),
                    radii)
    timings = dict(res.timings, significance=time.perf_counter() - t0)
    timings["total"] = timings.get("total", 0.0) + timings["significance"]
    if reason is None and nfa >= math.log10(max_nfa):
        reason = "not significant"
    if reason is None:
        return dataclasses.replace(res, log10_nfa=nfa, timings=timings)
    return dataclasses.replace(
        _failure(kind, res.method, len(x0), reason, res.iterations, thr, res.seed, timings,
                 res.refinements), log10_nfa=nfa)


def _estimate_adaptive(kind: str, kpts0, kpts1, K0, K1, *, noise_adaptive, min_loss_scale,
                       **kw) -> TwoViewEstimate:
    """`_estimate_at_scale`, and where the first estimate's inliers are much more precise than
    threshold_px says (noise scale below ADAPT_BELOW * threshold_px), a second estimate with
    every internal scale (MAGSAC++ tau_max, the support counts, the last polish) shrunk to the
    measured noise, at least min_loss_scale * threshold_px; the reported inliers are still
    those within threshold_px. For the FSNet methods the first estimate is MAGSAC++'s alone
    (it only measures the noise), so that FSNet encodes the pair once per call."""
    if not (np.isfinite(min_loss_scale) and 0.0 < min_loss_scale <= 1.0):
        raise InputError(f"min_loss_scale: expected a number in (0, 1], got {min_loss_scale}")
    if kw["min_iterations"] is None:
        # The default floor, lowered to a smaller max_iterations (the caller capped the budget).
        kw["min_iterations"] = min(DEFAULT_MIN_ITERATIONS, max(int(kw["max_iterations"]), 0))
    if not noise_adaptive:
        return _estimate_at_scale(kind, kpts0, kpts1, K0, K1, **kw)
    method = kw["method"]
    if method in METHODS[1:]:  # an unknown method fails in the first estimate
        _check_fsnet_inputs(method, kw["scorer"], kw["image0"], kw["image1"])
    fsnet = _uses_fsnet(method, np.shape(kpts0)[0] if np.ndim(kpts0) else 0)
    first = _estimate_at_scale(kind, kpts0, kpts1, K0, K1,
                               **(dict(kw, method="magsac") if fsnet else kw))
    scale = _adapted_scale(kind, kpts0, kpts1, K0, K1, first, kw, min_loss_scale)
    second = None
    if scale is not None:
        # The first estimate competes in the second one's final comparison (as one of its
        # starts): with few samples, the second loop can miss the basin the first one found.
        start = first.E if kind == "E" else first.F
        second = _estimate_at_scale(kind, kpts0, kpts1, K0, K1, extra_starts=(start,),
                                    distinct_px=float(kw["threshold_px"]),
                                    **dict(kw, threshold_px=float(kw["threshold_px"]) * scale))
        if not second.success:
            second = None
    if second is None:
        if not fsnet:
            return first
        if not first.success:  # FSNet would choose among no models either
            return dataclasses.replace(first, method=method)
        second = _estimate_at_scale(kind, kpts0, kpts1, K0, K1, **kw)
        if not second.success:
            return second
    thr = float(kw["threshold_px"])
    inliers = _sampson_px(second.F, homogeneous(np.asarray(kpts0, np.float64)),
                          homogeneous(np.asarray(kpts1, np.float64))) < thr
    timings = {k: first.timings.get(k, 0.0) + second.timings.get(k, 0.0)
               for k in set(first.timings) | set(second.timings)}
    return dataclasses.replace(
        second, inlier_mask=inliers, num_inliers=int(inliers.sum()),
        inlier_ratio=float(inliers.mean()), threshold_px=thr, timings=timings,
        iterations=first.iterations + second.iterations,
        refinements=first.refinements + second.refinements)


def _adapted_scale(kind: str, kpts0, kpts1, K0, K1, first: TwoViewEstimate, kw: dict,
                   min_loss_scale: float) -> float | None:
    """The share of threshold_px that the second estimate's internal scales shrink to, or None
    (no second estimate: the first failed, or its support is not clearly more precise)."""
    if not first.success:
        return None
    thr = float(kw["threshold_px"])
    x0 = np.asarray(kpts0, np.float64)
    x1 = np.asarray(kpts1, np.float64)
    front = None
    if kind == "E" and kw["cheirality"]:
        x0n = normalize_points(x0, np.asarray(K0, np.float64))
        x1n = normalize_points(x1, np.asarray(K1, np.float64))
        front = cheiral_scores(first.E[None], first.F[None], x0, x1, x0n, x1n,
                               kw["tau_factor"] * thr, thr)[2][0]
    sigma, n = noise_scale_px(x0, x1, first.F, kw["tau_factor"] * thr, front,
                              dof=5 if kind == "E" else 7)
    # Adapt only when even a high estimate of the noise (two standard errors of the median's
    # scale estimate, about 1.16 sigma / sqrt(n)) is below ADAPT_BELOW * threshold_px: where
    # inliers are few, a low estimate is often chance (measured on 1 px noise pairs,
    # BENCHMARKS.md).
    scale = sigma / thr
    if not (np.isfinite(scale) and scale * (1.0 + 2.32 / math.sqrt(n)) < ADAPT_BELOW):
        return None
    return max(scale, float(min_loss_scale))


def _uses_fsnet(method: str, num_matches: int) -> bool:
    """Whether `method` lets FSNet choose on a pair with `num_matches` correspondences."""
    return method in ("fsnet_candidate_filter", "fsnet") or (
        method == "fsnet_corresp_filter" and num_matches <= CORRESP_FILTER_MAX)


def _check_fsnet_inputs(method: str, scorer: Any, image0: Any, image1: Any) -> None:
    """InputError unless the FSNet methods have a scorer and both images."""
    if method == "magsac":
        return
    if scorer is None:
        raise InputError(f"scorer: method {method!r} needs an FSNetScorer (and image0, image1)")
    for name, img in (("image0", image0), ("image1", image1)):
        if img is None or np.ndim(img) not in (2, 3):
            raise InputError(f"{name}: method {method!r} needs the pair's images (HxW or HxWxC "
                             f"arrays), got {None if img is None else np.shape(img)}")


def _estimate_at_scale(kind: str, kpts0, kpts1, K0, K1, *, image0, image1, scorer, method,
                       match_scores, threshold_px, confidence, min_iterations, max_iterations,
                       seed, tau_factor, batch_size, lo_iterations, local_optimization,
                       final_iterations, num_candidates, fsnet_max_hypotheses,
                       stopping_inliers, trials_factor, bail_out, final_starts, rival_models,
                       final_tau_factor, cheirality, max_nfa, progress, extra_starts=(),
                       distinct_px=None) -> TwoViewEstimate:
    t_start = time.perf_counter()
    x0 = _points(kpts0, "kpts0")
    x1 = _points(kpts1, "kpts1")
    if len(x0) != len(x1):
        raise InputError(f"kpts0 and kpts1: expected the same number of correspondences, got "
                         f"{len(x0)} and {len(x1)}")
    m = len(x0)
    if int(final_starts) < 1:
        raise InputError(f"final_starts: expected >= 1, got {final_starts}")
    if int(rival_models) < 0:
        raise InputError(f"rival_models: expected >= 0, got {rival_models}")
    if not (np.isfinite(final_tau_factor) and final_tau_factor >= 1.0):
        raise InputError(f"final_tau_factor: expected a number >= 1, got {final_tau_factor}")
    if not (np.isfinite(trials_factor) and trials_factor > 0):
        raise InputError(f"trials_factor: expected a positive number, got {trials_factor}")
    if stopping_inliers not in STOPPING_INLIERS:
        raise InputError(f"stopping_inliers: expected one of {', '.join(STOPPING_INLIERS)}, got "
                         f"{stopping_inliers!r}")
    if local_optimization not in LOCAL_OPTIMIZATIONS:
        raise InputError(f"local_optimization: expected one of {', '.join(LOCAL_OPTIMIZATIONS)}, "
                         f"got {local_optimization!r}")
    scores = _check_options(method, threshold_px, confidence, min_iterations, max_iterations,
                            match_scores, m, tau_factor, batch_size)
    if kind == "E":
        K0 = _intrinsics(K0, "K0")
        K1 = _intrinsics(K1, "K1")
    _check_fsnet_inputs(method, scorer, image0, image1)
    use_fsnet = _uses_fsnet(method, m)

    s = 5 if kind == "E" else 7
    timings: dict[str, float] = {}
    if m < s:
        timings["total"] = time.perf_counter() - t_start
        return _failure(kind, method, m, f"fewer than {s} correspondences ({m})", 0,
                        threshold_px, seed, timings)
    for x in (x0, x1):
        reason = point_degeneracy(x)
        if reason is not None:
            timings["total"] = time.perf_counter() - t_start
            return _failure(kind, method, m, reason, 0, threshold_px, seed, timings)

    support_px = float(threshold_px if stopping_inliers == "threshold"
                       else tau_factor * threshold_px)
    prob = _Problem(
        kind=kind, x0=x0, x1=x1, x0h=homogeneous(x0), x1h=homogeneous(x1), K0=K0, K1=K1,
        x0n=normalize_points(x0, K0) if kind == "E" else None,
        x1n=normalize_points(x1, K1) if kind == "E" else None,
        tau_px=float(tau_factor * threshold_px), threshold_px=float(threshold_px),
        scorer=BatchScorer(x0, x1, float(tau_factor * threshold_px), support_px),
        support_px=support_px, cheirality=bool(cheirality) and kind == "E",
        distinct_px=float(distinct_px or threshold_px), max_nfa=float(max_nfa),
        progress=bool(progress))
    rng = np.random.default_rng(seed)
    order = None if scores is None else np.argsort(-scores, kind="stable")
    k_candidates = int(num_candidates or DEFAULT_CANDIDATES[kind])
    loop = _sample_and_score(
        prob, rng, order, confidence, int(min_iterations), int(max_iterations), int(batch_size),
        int(lo_iterations), local_optimization,
        keep_candidates=k_candidates if use_fsnet else 1,
        keep_sampled=int(fsnet_max_hypotheses) if (use_fsnet and method == "fsnet") else 0,
        trials_factor=float(trials_factor), bail_out=bool(bail_out),
        keep_per_batch=RIVALS_PER_BATCH if int(rival_models) > 0 else 1)
    timings.update(loop.timings)
    if loop.best is None:
        timings["total"] = time.perf_counter() - t_start
        return _failure(kind, method, m, "no minimal sample gave a model (degenerate points)",
                        loop.iterations, threshold_px, seed, timings, loop.refinements)

    start = loop.best
    fsnet_t = fsnet_r = None
    if use_fsnet:
        t0 = time.perf_counter()
        if method == "fsnet":
            pool = np.concatenate(loop.sampled)[: int(fsnet_max_hypotheses)]
        else:
            pool = _distinct_candidates(prob, loop.candidates, k_candidates, int(lo_iterations),
                                        local_optimization, rng)
        i, fsnet_t, fsnet_r = _fsnet_choose(prob, pool, scorer, image0, image1)
        start = pool[i]
        timings["fsnet"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # The final LM from the best model and (MAGSAC++ alone) the ones that were best before it:
    # a later sample with a higher score can polish into a worse local optimum than an earlier
    # best (measured: one 2000/20 % F pair, 2.39 degrees from the last best against 0.20 from
    # the best of 64 samples earlier).
    starts = [start] if use_fsnet else [start] + loop.previous_bests[::-1][: final_starts - 1]
    if not use_fsnet and int(rival_models) > 0:
        starts += _distinct_candidates(prob, loop.candidates, int(rival_models),
                                       int(lo_iterations), local_optimization, rng,
                                       exclude=(start,))
    if not use_fsnet:
        starts += list(extra_starts)
    model, q_model = start, -np.inf
    # F's 7-parameter Sampson cost is flat along directions that still move the pose: its
    # final LM runs to a tight tolerance (measured on 200/20 % F pairs: pose errors 2.8 -> 1.6
    # and 3.2 -> 1.6 degrees); E converges in the default steps. With several starts, F's are
    # compared after the default steps and only the winner runs to the tight tolerance (the
    # same accuracy on 22 development pairs at a fraction of the cost of polishing them all).
    two_stage = kind == "F" and len(starts) > 1
    for begin in starts:
        tight = kind == "F" and not two_stage
        fit, _ = robust_lm(begin, prob.x0h, prob.x1h, kind, prob.tau_px, K0, K1,
                           iterations=int(final_iterations) * (3 if tight else 1),
                           rel_tol=1e-10 if tight else REL_TOL)
        # The final LM only moves downhill from its start; keep the start if it scores better.
        for cand in (fit, begin):
            q_cand, _ = prob.quality(cand)
            if q_cand > q_model:
                model, q_model = cand, q_cand
    final_tau = float(final_tau_factor * threshold_px)
    if final_tau != prob.tau_px:
        # The chosen model's last polish minimises a wider MAGSAC++ loss (sigma_max = final_tau
        # / k): the loop's tau_max (sigma_max 0.82 px at the default 3 px) is right for telling
        # models apart but down-weights the many inliers of 1 px noise whose Sampson distance
        # exceeds 1 px, which costs accuracy (measured on development pairs, BENCHMARKS.md).
        # It runs on the model's support within the loop's tau_max only: over all
        # correspondences the wide loss lets outliers just beyond tau_max pull the model
        # (measured at 75 % outliers). Its optimum is what the user gets, whatever its quality
        # at tau_max.
        support = prob.inliers(model, prob.tau_px)
        if int(support.sum()) > s + 2:
            tight = kind == "F"
            model, _ = robust_lm(model, prob.x0h[support], prob.x1h[support], kind, final_tau,
                                 K0, K1, iterations=int(final_iterations) * (3 if tight else 1),
                                 rel_tol=1e-10 if tight else REL_TOL)
            q_model, _ = prob.quality(model)
    elif two_stage:
        fit, _ = robust_lm(model, prob.x0h, prob.x1h, kind, prob.tau_px, K0, K1,
                           iterations=3 * int(final_iterations), rel_tol=1e-10)
        q_fit, _ = prob.quality(fit)
        if q_fit > q_model:
            model, q_model = fit, q_fit
    r = prob.residuals(model)
    inliers = r < threshold_px
    n_in = int(inliers.sum())
    timings["final_refinement"] = time.perf_counter() - t0
    if n_in < s + 1:
        timings["total"] = time.perf_counter() - t_start
        return _failure(kind, method, m,
                        f"no model with enough inliers (best: {n_in} within {threshold_px} px, "
                        f"need {s + 1})", loop.iterations, threshold_px, seed, timings,
                        loop.refinements)
    F = prob.pixel(model)
    F = F / np.linalg.norm(F)
    E = R = t = None
    if kind == "E":
        E = model / np.linalg.norm(model)
        R, t, _ = pose_from_essential(E, prob.x0n[inliers], prob.x1n[inliers])
        R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
    timings["total"] = time.perf_counter() - t_start
    return TwoViewEstimate(
        success=True, failure_reason=None, kind=kind, method=method, E=E, F=F, R=R, t=t,
        inlier_mask=inliers, num_inliers=n_in, inlier_ratio=n_in / m,
        iterations=loop.iterations, model_score=float(q_model), refinements=loop.refinements,
        threshold_px=float(threshold_px), seed=int(seed), timings=timings,
        fsnet_error_t=fsnet_t, fsnet_error_R=fsnet_r, fsnet_used=use_fsnet)


_DOC_ARGS = """
    Args:
      kpts0, kpts1: [M, 2] matched keypoints, pixels of the original images (finite).
      image0, image1: the pair's images (uint8 HxW or HxWxC), needed by the FSNet methods.
      scorer: an `FSNetScorer` (anything with `score_images(image0, image1, F) -> [N, 2]`
        predicted (e_t, e_R) degrees, lower is better); needed by the FSNet methods.
      method: "magsac", "fsnet_candidate_filter", "fsnet_corresp_filter" or "fsnet" (module doc).
      match_scores: [M] match qualities, higher is better: PROSAC sampling order.
      threshold_px: inlier threshold on the Sampson distance, pixels (the reported inliers).
      confidence: stop once an all-inlier sample was drawn with this probability.
      min_iterations, max_iterations: bounds on the number of minimal samples; min_iterations
        None (the default) is min(DEFAULT_MIN_ITERATIONS = 50, max_iterations).
      seed: the random generator's seed; the same seed gives the same result. None: fresh
        randomness, the seed drawn reported in the result's `seed` (pass it to repeat the run).
      tau_factor: MAGSAC++ tau_max = tau_factor * threshold_px.
      stopping_inliers: which correspondences are the inlier share w of the stopping criterion:
        "threshold" (within threshold_px, poselib's count; the default) or "tau" (within
        tau_max, MAGSAC++'s: it over-states the share of accurate inliers with 1 px noise and
        stops several times earlier where inliers are few, BENCHMARKS.md).
      trials_factor: the confidence criterion's sample count is multiplied by this (poselib's
        dyn_num_trials_mult): the inlier share of the best model so far over-states that of
        an all-inlier sample accurate enough to find it.
      bail_out: abandon scoring a sampled model once a random subset of the correspondences
        shows it is unlikely to beat the best so far (Capel's bail-out test; from 256
        correspondences on, method "magsac" only; `geometry.magsac`).
      batch_size: minimal samples solved per vectorised batch.
      lo_iterations: LM steps of each local optimisation (0: none).
      local_optimization: "irls" (sigma-consensus++ style MAGSAC++-weighted LM over all
        correspondences; the default, chosen by measurement, see BENCHMARKS.md) or "lo-ransac"
        (inner RANSAC on non-minimal samples of the inliers).
      final_iterations: LM steps of the final refinement over all correspondences (three times
        as many, to a tighter tolerance, for F).
      final_starts: the final refinement starts from the best model and the final_starts - 1
        models that were best before it (method "magsac"), and keeps the highest MAGSAC++
        quality.
      rival_models: the final refinement also starts from this many rivals (method "magsac"):
        the best-scored sampled models (the RIVALS_PER_BATCH best of each batch) whose inliers
        within threshold_px share less than 80 % with the best model's and with each other,
        each locally optimised first. Where inliers are few, the best model can sit in a wrong
        basin while a sample it outscored polishes into a higher-quality model near the true
        pose (BENCHMARKS.md, issue 10). 0: none.
      final_tau_factor: the chosen model is last polished (an LM to a tight tolerance for F,
        final_iterations steps for E) on the MAGSAC++ loss with tau_max = final_tau_factor *
        threshold_px, wider than the loop's: the loop's loss, right for comparing models,
        down-weights accurate inliers whose noise puts them beyond tau_max / k (about 0.8 px
        at the defaults). Equal to tau_factor: no wide polish (F's winner is polished to a
        tight tolerance on the loop's loss and kept if its quality rises).
      cheirality: E only: MAGSAC++ quality counts only the correspondences that the model's
        pose (the decomposition of highest such quality) puts in front of both cameras. Where
        inliers lie near a plane, an essential matrix far from the true one can fit as many
        correspondences while putting some behind a camera (BENCHMARKS.md, issue 10).
      noise_adaptive: a second estimate at the measured noise scale where the inliers are far
        more precise than threshold_px (module doc, step 5). With the FSNet methods the first
        estimate is MAGSAC++'s alone and FSNet runs in the final one (one pair encoding).
      min_loss_scale: the smallest share of threshold_px that noise adaptation shrinks the
        internal scales to.
      num_candidates: models FSNet rescores ("fsnet_candidate_filter"; default 20 for E, 10
        for F).
      fsnet_max_hypotheses: sampled hypotheses FSNet scores ("fsnet").
      max_nfa: the significance level: the model is accepted when its number of false alarms
        (the expected number of models as well supported by random matches,
        `estimation.significance`) is below max_nfa; 1 by default, smaller is stricter, inf
        turns the test (and sampling's early exit on insignificant support) off. The result's
        `log10_nfa` reports it.
      progress: a progress bar (stderr) once sampling has run for PROGRESS_AFTER_S seconds.

    The first call per process and kind also compiles (or loads from numba's on-disk cache)
    the compiled kernels, on a small fixed problem: its seconds are timings["compile"], apart
    from the estimate's stages and "total".

    Returns:
      A `TwoViewEstimate`; degenerate input (points on a line, F's inliers on a plane) and a
      model random matches could have supported (failure_reason "not significant") give
      success=False and a failure_reason.

    Raises:
      InputError: naming the argument, for wrong shapes, non-finite keypoints or intrinsics,
        mismatched lengths, unknown methods or missing FSNet inputs.
"""


def estimate_relative_pose(
    kpts0: Any, kpts1: Any, K0: Any, K1: Any, *, image0: Any = None, image1: Any = None,
    scorer: Any = None, method: str = "magsac", match_scores: Any = None,
    threshold_px: float = 1.0, confidence: float = 0.9999,
    min_iterations: int | None = None, max_iterations: int = DEFAULT_MAX_ITERATIONS,
    seed: int | None = 0, tau_factor: float = 3.0, batch_size: int = 256,
    lo_iterations: int = 5, local_optimization: str = "irls", final_iterations: int = 30,
    num_candidates: int | None = None, fsnet_max_hypotheses: int = 500,
    stopping_inliers: str = "threshold", trials_factor: float = 1.0, bail_out: bool = True,
    final_starts: int = 3, rival_models: int = 6, final_tau_factor: float = FINAL_TAU_FACTOR,
    cheirality: bool = True, noise_adaptive: bool = True,
    min_loss_scale: float = MIN_LOSS_SCALE, max_nfa: float = DEFAULT_MAX_NFA,
    progress: bool = False,
) -> TwoViewEstimate:
    """Relative pose of a calibrated pair: E, R, t (x1 = R x0 + t, unit t) from matches.

    K0, K1: [3, 3] intrinsics of the two images (finite, positive focal lengths).
    """
    return _estimate(
        "E", kpts0, kpts1, K0, K1, image0=image0, image1=image1, scorer=scorer,
        method=canonical_method(method),
        match_scores=match_scores, threshold_px=threshold_px, confidence=confidence,
        min_iterations=min_iterations, max_iterations=max_iterations, seed=seed,
        tau_factor=tau_factor, batch_size=batch_size, lo_iterations=lo_iterations,
        local_optimization=local_optimization,
        final_iterations=final_iterations, num_candidates=num_candidates,
        fsnet_max_hypotheses=fsnet_max_hypotheses, stopping_inliers=stopping_inliers,
        trials_factor=trials_factor, bail_out=bail_out, final_starts=final_starts,
        rival_models=rival_models, final_tau_factor=final_tau_factor, cheirality=cheirality,
        noise_adaptive=noise_adaptive, min_loss_scale=min_loss_scale, max_nfa=max_nfa,
        progress=progress)


def estimate_fundamental(
    kpts0: Any, kpts1: Any, *, image0: Any = None, image1: Any = None, scorer: Any = None,
    method: str = "magsac", match_scores: Any = None, threshold_px: float = 1.0,
    confidence: float = 0.9999, min_iterations: int | None = None,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    seed: int | None = 0, tau_factor: float = 3.0, batch_size: int = 256, lo_iterations: int = 5,
    local_optimization: str = "irls", final_iterations: int = 30,
    num_candidates: int | None = None, fsnet_max_hypotheses: int = 500,
    stopping_inliers: str = "threshold", trials_factor: float = 1.0, bail_out: bool = True,
    final_starts: int = 3, rival_models: int = 6, final_tau_factor: float = FINAL_TAU_FACTOR,
    cheirality: bool = True, noise_adaptive: bool = True,
    min_loss_scale: float = MIN_LOSS_SCALE, max_nfa: float = DEFAULT_MAX_NFA,
    progress: bool = False,
) -> TwoViewEstimate:
    """Fundamental matrix of an uncalibrated pair (x1^T F x0 = 0, pixels) from matches."""
    return _estimate(
        "F", kpts0, kpts1, None, None, image0=image0, image1=image1, scorer=scorer,
        method=canonical_method(method), match_scores=match_scores, threshold_px=threshold_px,
        confidence=confidence, min_iterations=min_iterations, max_iterations=max_iterations,
        seed=seed, tau_factor=tau_factor, batch_size=batch_size, lo_iterations=lo_iterations,
        local_optimization=local_optimization,
        final_iterations=final_iterations, num_candidates=num_candidates,
        fsnet_max_hypotheses=fsnet_max_hypotheses, stopping_inliers=stopping_inliers,
        trials_factor=trials_factor, bail_out=bail_out, final_starts=final_starts,
        rival_models=rival_models, final_tau_factor=final_tau_factor, cheirality=cheirality,
        noise_adaptive=noise_adaptive, min_loss_scale=min_loss_scale, max_nfa=max_nfa,
        progress=progress)


estimate_relative_pose.__doc__ += _DOC_ARGS
estimate_fundamental.__doc__ += _DOC_ARGS

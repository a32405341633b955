"""The robust loop (after poselib's `ransac`): minimal samples drawn in vectorised batches
(`estimation.sampling`), solved and scored by the problem (`estimation.problem`), each new best
model locally optimised, until the confidence criterion holds, the budget is spent, or no model
is significant after the samples that would have found one (`estimation.significance`).
Also the rivals / FSNet candidates the loop keeps: `distinct_candidates`.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from tqdm import tqdm

from fsnet_jax.estimation.options import RansacOptions, RefineOptions
from fsnet_jax.estimation.problem import TwoViewProblem
from fsnet_jax.estimation.sampling import (
    prosac_samples,
    prosac_schedule,
    schedule_size,
    uniform_samples,
)
from fsnet_jax.estimation.significance import min_significant_support

# Model significance (`max_nfa`): sampling gives up once no model is significant after the
# samples that, with the stopping confidence, draw one all-inlier sample from this inlier share
# (or the share a significant model would need, if higher): the least inlier share that the
# estimator is sure to find.
EXIT_INLIER_SHARE = 0.25
# With progress=True, a sampling loop still running after this many seconds shows a bar.
PROGRESS_AFTER_S = 2.0


def required_samples(inlier_ratio: float, s: int, confidence: float) -> float:
    """Samples k with 1 - (1 - w^s)^k >= confidence for inlier share w (inf for w = 0)."""
    if inlier_ratio >= 1.0:
        return 0.0
    p = inlier_ratio**s
    if p <= 0.0:
        return math.inf
    return math.log(1.0 - confidence) / math.log1p(-p)


def samples_for_subset(k: int, m: int, s: int, confidence: float) -> float:
    """Uniform samples of s of m points that draw one all from a given k of them with
    probability `confidence` (C(k, s) / C(m, s) per sample; inf for k < s)."""
    k = min(int(k), m)
    if k < s:
        return math.inf
    if k == m:
        return 0.0
    p = math.exp(math.lgamma(k + 1) - math.lgamma(k - s + 1) - math.lgamma(m + 1)
                 + math.lgamma(m - s + 1))
    return math.log(1.0 - confidence) / math.log1p(-p)


@dataclasses.dataclass
class LoopResult:
    best: np.ndarray | None
    best_quality: float
    iterations: int
    refinements: int
    candidates: list  # [(quality, model)] best of each batch: FSNet's candidates, the rivals
    sampled: list  # [H, 3, 3] arrays of the first sampled hypotheses (method "fsnet")
    timings: dict
    previous_bests: list  # the models that were best before `best` (oldest first)


def sample_and_score(prob: TwoViewProblem, rng: np.random.Generator, order: np.ndarray | None,
                     ransac: RansacOptions, refine: RefineOptions, keep_candidates: int,
                     keep_sampled: int, keep_per_batch: int = 1) -> LoopResult:
    """The loop on one problem.

    Args:
      rng: the estimator's generator (samples, LO-RANSAC subsets).
      order: [M] indices in decreasing match score (PROSAC), or None (uniform sampling).
      ransac, refine: the options (`estimation.options`).
      keep_candidates: the best models per batch kept as FSNet's candidates (1: only the best,
        and the bail-out test may run); keep_sampled: the first sampled models kept (method
        "fsnet"); keep_per_batch: the best models per batch kept as rivals.
    """
    confidence, batch_size = ransac.confidence, ransac.batch_size
    min_iterations, max_iterations = ransac.sample_floor, ransac.max_iterations
    trials_factor, bail_out = float(ransac.trials_factor), ransac.bail_out
    lo_iterations, local_optimization = refine.lo_iterations, refine.local_optimization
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
    give_up = max(float(min_iterations), required_samples(EXIT_INLIER_SHARE, s, confidence))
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
        models = prob.generate(idx)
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
            scores, supports = cheiral_rescore(prob, models, scores,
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
                refined = prob.local_optimization(best, local_optimization, lo_iterations,
                                                  rng)
                refinements += 1
                q_lo, support_lo = prob.quality(refined)
                if q_lo > best_q:
                    best, best_q, best_support = refined, q_lo, support_lo
            needed = trials_factor * required_samples(best_support / m, s, confidence)
            if not significant:
                # The least support a significant model could have, at the smallest chance
                # share of the models that were best so far (a model of a higher share needs
                # more support, and one poor model must not end the search early).
                nfa, alpha = prob.significance(best, (models[top[0]],), drawn)
                significant = nfa < math.log10(prob.max_nfa)
                least_alpha = min(least_alpha, alpha)
                k_min = min_significant_support(prob.kind, m, least_alpha, prob.max_nfa,
                                                samples=max_iterations)
                share = max(EXIT_INLIER_SHARE, min(k_min / m, 1.0))
                if prob.kind == "F":
                    # F: the chance of an all-inlier sample without replacement: (k / M)^7
                    # overstates it where k is small (3.6x for 12 of 25), and F's exit came
                    # before the model of 12 true inliers among 25 was found. E keeps the
                    # power (its results are pinned; its exit was measured so).
                    give_up = max(float(min_iterations), samples_for_subset(
                        math.ceil(share * m), m, s, confidence))
                else:
                    give_up = max(float(min_iterations), required_samples(share, s, confidence))
            if order is not None:
                # PROSAC draws from the top of the score order: an all-inlier sample is as
                # likely as the best model's inlier share there (over at least 20 s points, so
                # that a model never vouches for its own sample).
                top = order[: min(m, max(20 * s, int(schedule_size(schedule, drawn, s))))]
                r_top = prob.residuals(best)[top]
                needed = min(needed, trials_factor * required_samples(
                    float(np.mean(r_top < prob.support_px)), s, confidence))
        timings["local_optimization"] += time.perf_counter() - t3
    if bar is not None:
        bar.close()
    return LoopResult(best, best_q, drawn, refinements, candidates, sampled, timings,
                       previous_bests)


CHEIRAL_CHUNK = 8


def cheiral_rescore(prob: TwoViewProblem, models: np.ndarray, raw: np.ndarray, k: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The batch's k best models by the cheirality-aware quality (`EssentialProblem.score`), found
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


def distinct_candidates(prob: TwoViewProblem, candidates: list, k: int, lo_iterations: int,
                         local_optimization: str, rng: np.random.Generator,
                         exclude: tuple[np.ndarray, ...] = ()) -> list[np.ndarray]:
    """The k best distinct models after local optimisation (distinct: inlier sets that share
    less than 80 % of the smaller one, with each other and with the `exclude` models')."""
    out: list[np.ndarray] = []
    # At the user's threshold_px also in a noise-adapted second estimate: at its smaller scale,
    # partial fits of one motion overlap less and filled FSNet's slots (the two-motion pair of
    # tests/estimation/test_estimator_fsnet.py).
    masks: list[np.ndarray] = [prob.inliers(model, prob.distinct_px) for model in exclude]
    for _, model in sorted(candidates, key=lambda c: -c[0]):
        if len(out) >= k:
            break
        mask = prob.inliers(model, prob.distinct_px)
        # Models explaining (almost) the same inliers are one model to FSNet; polishing them
        # would converge to the same local optimum. The overlap is measured on the smaller set:
        # with the longer sampling of the threshold stopping count, 20 partial fits of one
        # motion (Jaccard overlaps < 0.9 with each other) filled the k slots and left the
        # second motion out (the two-motion pair of tests/estimation/test_estimator_fsnet.py).
        if any(np.sum(mask & m0) >= 0.8 * max(min(np.sum(mask), np.sum(m0)), 1)
               for m0 in masks):
            continue
        out.append(prob.local_optimization(model, local_optimization, lo_iterations, rng))
        masks.append(mask)
    return out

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
most `FSNetOptions.max_hypotheses`). The pair is encoded once per call.

6. Significance (`RansacOptions.max_nfa`): the winner is tested a contrario against random
   matches (`estimation.significance`; F: its support on one side of the epipole, and each
   loop's best sampled models are tested too), and its inliers for degeneracy (a line, F's
   plane: `estimation.degeneracy`); either failing is success=False with the reason.

Modules: options (`RansacOptions`, `RefineOptions`, `FSNetOptions`), the problems E and F
(`problem`), the loop (`ransac`), sampling, significance, degeneracy, noise adaptation (`noise`),
the result (`result.TwoViewEstimate`); this module is the API and the final refinement.

Conventions: keypoints in pixels of the original images, x1^T F x0 = 0, x1 = R x0 + t, unit t.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from fsnet_jax.deprecations import canonical_method
from fsnet_jax.errors import InputError
from fsnet_jax.estimation.degeneracy import inlier_degeneracy, point_degeneracy
from fsnet_jax.estimation.noise import adapted_scale
from fsnet_jax.estimation.options import (
    FSNetOptions,
    RansacOptions,
    RefineOptions,
    split_flat_options,
)
from fsnet_jax.estimation.problem import (
    TwoViewProblem,
    intrinsics_matrix,
    make_problem,
    match_score_array,
    pixel_points,
    sampson_px,
)
from fsnet_jax.estimation.ransac import distinct_candidates, sample_and_score
from fsnet_jax.estimation.result import TwoViewEstimate, failure
from fsnet_jax.estimation.significance import (
    ORIENTED,
    SAMPLED_TESTED,
    SCALES,
    estimate_log10_nfa,
    null_pairs,
)
from fsnet_jax.geometry.refinement import homogeneous
from fsnet_jax.geometry.two_view import pose_from_essential

METHODS = ("magsac", "fsnet_candidate_filter", "fsnet_corresp_filter", "fsnet")
# The paper's candidate filter keeps the 10 (F) / 20 (E) best MAGSAC++ models for FSNet.
DEFAULT_CANDIDATES = {"F": 10, "E": 20}
# The paper's correspondence filter hands pairs with 0-100 correspondences to FSNet.
CORRESP_FILTER_MAX = 100
# Rivals (`RefineOptions.rival_models`): the best few models of each batch are kept for the final
# comparison.
RIVALS_PER_BATCH = 3


@dataclasses.dataclass(frozen=True)
class _Call:
    """One call's checked arguments (the same for both estimates of noise adaptation)."""

    kind: str
    x0: np.ndarray  # [M, 2] pixels
    x1: np.ndarray
    K0: np.ndarray | None
    K1: np.ndarray | None
    image0: Any
    image1: Any
    scorer: Any
    method: str
    scores: np.ndarray | None  # [M] match scores or None
    threshold_px: float
    seed: int
    ransac: RansacOptions
    refine: RefineOptions
    fsnet: FSNetOptions
    progress: bool
    # F's significance test (`significance`): each loop's best sampled models and samples
    # drawn, [(models [K, 3, 3] in pixels, samples)], filled by `_estimate_at_scale`.
    sampled: list = dataclasses.field(default_factory=list)


def _fsnet_choose(prob: TwoViewProblem, models: list[np.ndarray] | np.ndarray, scorer, image0,
                  image1) -> tuple[int, float, float]:
    """FSNet's preferred model (one encoding of the pair): index, predicted e_t and e_R."""
    F = prob.pixel(np.asarray(models, np.float64))
    F = F / np.linalg.norm(F.reshape(len(F), 9), axis=1)[:, None, None]
    pred = np.asarray(scorer.score_images(image0, image1, F), np.float64).reshape(len(F), 2)
    err = np.where(np.all(np.isfinite(pred), axis=1), pred.max(axis=1), np.inf)
    i = int(np.argmin(err))
    return i, float(pred[i, 0]), float(pred[i, 1])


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
        estimate_relative_pose(x0, x1, K, K, ransac=RansacOptions(max_iterations=200))
    else:
        estimate_fundamental(x0, x1, ransac=RansacOptions(max_iterations=200))
    return time.perf_counter() - t0


def _estimate(kind: str, kpts0, kpts1, K0, K1, *, image0, image1, scorer, method, ransac,
              refine, fsnet, match_scores, threshold_px, seed, progress, flat,
              caller) -> TwoViewEstimate:
    """Checks the arguments, estimates (`_estimate_adaptive`) and tests the model's
    significance and degeneracy at threshold_px (a failure where either test fails)."""
    ransac, refine, fsnet = split_flat_options(flat, ransac, refine, fsnet, caller=caller)
    for name, value, cls in (("ransac", ransac, RansacOptions), ("refine", refine, RefineOptions),
                             ("fsnet", fsnet, FSNetOptions)):
        if not isinstance(value, cls):
            raise InputError(f"{name}: expected a {cls.__name__}, got {type(value).__name__}")
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if not (isinstance(threshold_px, (int, float, np.number)) and np.isfinite(threshold_px)
            and threshold_px > 0):
        raise InputError(f"threshold_px: expected a positive number of pixels, got {threshold_px}")
    if seed is None:
        seed = int(np.random.default_rng().integers(2**63))
    elif isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed: expected a non-negative integer or None, got {seed!r}")
    x0 = pixel_points(kpts0, "kpts0")
    x1 = pixel_points(kpts1, "kpts1")
    if len(x0) != len(x1):
        raise InputError(f"kpts0 and kpts1: expected the same number of correspondences, got "
                         f"{len(x0)} and {len(x1)}")
    scores = match_score_array(match_scores, len(x0))
    if kind == "E":
        K0 = intrinsics_matrix(K0, "K0")
        K1 = intrinsics_matrix(K1, "K1")
    _check_fsnet_inputs(method, scorer, image0, image1)
    call = _Call(kind, x0, x1, K0, K1, image0, image1, scorer, method, scores,
                 float(threshold_px), int(seed), ransac, refine, fsnet, bool(progress))
    compile_s = _compile(kind)
    res = _estimate_adaptive(call)
    if compile_s:
        res.timings["compile"] = compile_s
    if not res.success:
        return res
    t0 = time.perf_counter()
    mask = res.inlier_mask
    reason = inlier_degeneracy(kind, x0[mask], x1[mask], res.threshold_px)
    thr = float(res.threshold_px)
    x0h, x1h = homogeneous(x0), homogeneous(x1)
    radii = np.asarray(SCALES) * thr
    null0, null1 = null_pairs(x0h, x1h)
    sampled = [m for models, _ in call.sampled for m in models]
    samples = sum(n for _, n in call.sampled)
    nfa = estimate_log10_nfa(kind, res.F, sampled, samples, x0h, x1h, null0, null1, radii)[0]
    timings = dict(res.timings, significance=time.perf_counter() - t0)
    timings["total"] = timings.get("total", 0.0) + timings["significance"]
    if reason is None and nfa >= math.log10(ransac.max_nfa):
        reason = "not significant"
    if reason is None:
        return dataclasses.replace(res, log10_nfa=nfa, timings=timings)
    return dataclasses.replace(
        failure(kind, res.method, len(x0), reason, res.iterations, thr, res.seed, timings,
                res.refinements), log10_nfa=nfa)


def _estimate_adaptive(call: _Call) -> TwoViewEstimate:
    """`_estimate_at_scale`, and where the first estimate's inliers are much more precise than
    threshold_px says (noise scale below noise.ADAPT_BELOW * threshold_px), a second estimate
    with every internal scale (MAGSAC++ tau_max, the support counts, the last polish) shrunk to
    the measured noise, at least min_loss_scale * threshold_px; the reported inliers are still
    those within threshold_px. For the FSNet methods the first estimate is MAGSAC++'s alone
    (it only measures the noise), so that FSNet encodes the pair once per call."""
    if not call.refine.noise_adaptive:
        return _estimate_at_scale(call)
    kind, method, thr = call.kind, call.method, call.threshold_px
    fsnet = _uses_fsnet(method, len(call.x0))
    first = _estimate_at_scale(dataclasses.replace(call, method="magsac") if fsnet else call)
    scale = adapted_scale(kind, call.x0, call.x1, call.K0, call.K1, first, thr, call.ransac,
                          call.refine.min_loss_scale)
    second = None
    if scale is not None:
        # The first estimate competes in the second one's final comparison (as one of its
        # starts): with few samples, the second loop can miss the basin the first one found.
        start = first.E if kind == "E" else first.F
        second = _estimate_at_scale(dataclasses.replace(call, threshold_px=thr * scale),
                                    extra_starts=(start,), distinct_px=thr)
        if not second.success:
            second = None
    if second is None:
        if not fsnet:
            return first
        if not first.success:  # FSNet would choose among no models either
            return dataclasses.replace(first, method=method)
        second = _estimate_at_scale(call)
        if not second.success:
            return second
    inliers = sampson_px(second.F, homogeneous(call.x0), homogeneous(call.x1)) < thr
    timings = {k: first.timings.get(k, 0.0) + second.timings.get(k, 0.0)
               for k in set(first.timings) | set(second.timings)}
    return dataclasses.replace(
        second, inlier_mask=inliers, num_inliers=int(inliers.sum()),
        inlier_ratio=float(inliers.mean()), threshold_px=thr, timings=timings,
        iterations=first.iterations + second.iterations,
        refinements=first.refinements + second.refinements)


def _estimate_at_scale(call: _Call, extra_starts=(), distinct_px=None) -> TwoViewEstimate:
    """One estimate at call.threshold_px: the loop, FSNet's choice, the final refinement."""
    t_start = time.perf_counter()
    kind, method, threshold_px, seed = call.kind, call.method, call.threshold_px, call.seed
    x0, x1, ransac, refine = call.x0, call.x1, call.ransac, call.refine
    m = len(x0)
    use_fsnet = _uses_fsnet(method, m)
    s = 5 if kind == "E" else 7
    timings: dict[str, float] = {}
    if m < s:
        timings["total"] = time.perf_counter() - t_start
        return failure(kind, method, m, f"fewer than {s} correspondences ({m})", 0,
                       threshold_px, seed, timings)
    for x in (x0, x1):
        reason = point_degeneracy(x)
        if reason is not None:
            timings["total"] = time.perf_counter() - t_start
            return failure(kind, method, m, reason, 0, threshold_px, seed, timings)

    prob = make_problem(kind, x0, x1, call.K0, call.K1, threshold_px, ransac.tau_factor,
                        ransac.stopping_inliers, ransac.cheirality, ransac.max_nfa,
                        distinct_px=distinct_px, progress=call.progress)
    rng = np.random.default_rng(seed)
    order = None if call.scores is None else np.argsort(-call.scores, kind="stable")
    k_candidates = int(call.fsnet.num_candidates or DEFAULT_CANDIDATES[kind])
    max_hypotheses = call.fsnet.max_hypotheses
    loop = sample_and_score(
        prob, rng, order, ransac, refine, keep_candidates=k_candidates if use_fsnet else 1,
        keep_sampled=max_hypotheses if (use_fsnet and method == "fsnet") else 0,
        keep_per_batch=RIVALS_PER_BATCH if refine.rival_models > 0 else 1)
    timings.update(loop.timings)
    if ORIENTED[kind]:
        ranked = sorted(loop.candidates, key=lambda c: -c[0])[:SAMPLED_TESTED]
        call.sampled.append(([prob.pixel(model) for _, model in ranked], loop.iterations))
    if loop.best is None:
        timings["total"] = time.perf_counter() - t_start
        return failure(kind, method, m, "no minimal sample gave a model (degenerate points)",
                       loop.iterations, threshold_px, seed, timings, loop.refinements)

    start = loop.best
    fsnet_t = fsnet_r = None
    if use_fsnet:
        t0 = time.perf_counter()
        if method == "fsnet":
            pool = np.concatenate(loop.sampled)[:max_hypotheses]
        else:
            pool = distinct_candidates(prob, loop.candidates, k_candidates, refine.lo_iterations,
                                       refine.local_optimization, rng)
        i, fsnet_t, fsnet_r = _fsnet_choose(prob, pool, call.scorer, call.image0, call.image1)
        start = pool[i]
        timings["fsnet"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # The final LM from the best model and (MAGSAC++ alone) the ones that were best before it:
    # a later sample with a higher score can polish into a worse local optimum than an earlier
    # best (measured: one 2000/20 % F pair, 2.39 degrees from the last best against 0.20 from
    # the best of 64 samples earlier).
    starts = [start] if use_fsnet else (
        [start] + loop.previous_bests[::-1][: refine.final_starts - 1])
    if not use_fsnet and refine.rival_models > 0:
        starts += distinct_candidates(prob, loop.candidates, refine.rival_models,
                                      refine.lo_iterations, refine.local_optimization, rng,
                                      exclude=(start,))
    if not use_fsnet:
        starts += list(extra_starts)
    model, q_model = _final_refinement(prob, starts, refine, threshold_px)
    r = prob.residuals(model)
    inliers = r < threshold_px
    n_in = int(inliers.sum())
    timings["final_refinement"] = time.perf_counter() - t0
    if n_in < s + 1:
        timings["total"] = time.perf_counter() - t_start
        return failure(kind, method, m,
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


def _final_refinement(prob: TwoViewProblem, starts: list[np.ndarray], refine: RefineOptions,
                      threshold_px: float) -> tuple[np.ndarray, float]:
    """The robust LM from every start, the highest MAGSAC++ quality kept, then the wide polish:
    the chosen model and its quality."""
    kind, iterations = prob.kind, refine.final_iterations
    model, q_model = starts[0], -np.inf
    # F's 7-parameter Sampson cost is flat along directions that still move the pose: its
    # final LM runs to a tight tolerance (measured on 200/20 % F pairs: pose errors 2.8 -> 1.6
    # and 3.2 -> 1.6 degrees); E converges in the default steps. With several starts, F's are
    # compared after the default steps and only the winner runs to the tight tolerance (the
    # same accuracy on 22 development pairs at a fraction of the cost of polishing them all).
    two_stage = kind == "F" and len(starts) > 1
    for begin in starts:
        tight = kind == "F" and not two_stage
        if tight:
            fit = prob.refine(begin, prob.tau_px, iterations * 3, rel_tol=1e-10)
        else:
            fit = prob.refine(begin, prob.tau_px, iterations)
        # The final LM only moves downhill from its start; keep the start if it scores better.
        for cand in (fit, begin):
            q_cand, _ = prob.quality(cand)
            if q_cand > q_model:
                model, q_model = cand, q_cand
    final_tau = float(refine.final_tau_factor * threshold_px)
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
        if int(support.sum()) > prob.sample_size + 2:
            if kind == "F":
                model = prob.refine(model, final_tau, iterations * 3, support, rel_tol=1e-10)
            else:
                model = prob.refine(model, final_tau, iterations, support)
            q_model, _ = prob.quality(model)
    elif two_stage:
        fit = prob.refine(model, prob.tau_px, 3 * iterations, rel_tol=1e-10)
        q_fit, _ = prob.quality(fit)
        if q_fit > q_model:
            model, q_model = fit, q_fit
    return model, q_model


_DOC_ARGS = """
    Args:
      kpts0, kpts1: [M, 2] matched keypoints, pixels of the original images (finite).
      image0, image1: the pair's images (uint8 HxW or HxWxC), needed by the FSNet methods.
      scorer: an `FSNetScorer` (anything with `score_images(image0, image1, F) -> [N, 2]`
        predicted (e_t, e_R) degrees, lower is better); needed by the FSNet methods.
      method: "magsac", "fsnet_candidate_filter", "fsnet_corresp_filter" or "fsnet" (module
        doc; "fsnet_candidates", the old name, still works with a DeprecationWarning).
      ransac: `RansacOptions` (confidence, iteration bounds, MAGSAC++ tau, stopping count,
        bail-out, cheirality, the significance level max_nfa).
      refine: `RefineOptions` (local optimisation, final refinement, rivals, noise adaptation).
      fsnet: `FSNetOptions` (candidates, sampled hypotheses).
      match_scores: [M] match qualities, higher is better: PROSAC sampling order.
      threshold_px: inlier threshold on the Sampson distance, pixels (the reported inliers).
      seed: the random generator's seed; the same seed gives the same result. None: fresh
        randomness, the seed drawn reported in the result's `seed` (pass it to repeat the run).
      progress: a progress bar (stderr) once sampling has run for a few seconds.
      **flat: the options' fields as flat keywords (max_iterations=..., rival_models=...,
        fsnet_max_hypotheses=...), the estimator's arguments before the structs: deprecated
        (a DeprecationWarning), written into the structs.

    The first call per process and kind also compiles (or loads from numba's on-disk cache)
    the compiled kernels, on a small fixed problem: its seconds are timings["compile"], apart
    from the estimate's stages and "total".

    Returns:
      A `TwoViewEstimate`; degenerate input (points on a line, F's inliers on a plane) and a
      model random matches could have supported (failure_reason "not significant", see
      `result.log10_nfa`) give success=False and a failure_reason.

    Raises:
      InputError: naming the argument, for wrong shapes, non-finite keypoints or intrinsics,
        mismatched lengths, unknown methods, bad options or missing FSNet inputs.
"""

_DEFAULT_RANSAC, _DEFAULT_REFINE, _DEFAULT_FSNET = RansacOptions(), RefineOptions(), FSNetOptions()


def estimate_relative_pose(
    kpts0: Any, kpts1: Any, K0: Any, K1: Any, *, image0: Any = None, image1: Any = None,
    scorer: Any = None, method: str = "magsac", ransac: RansacOptions = _DEFAULT_RANSAC,
    refine: RefineOptions = _DEFAULT_REFINE, fsnet: FSNetOptions = _DEFAULT_FSNET,
    match_scores: Any = None, threshold_px: float = 1.0, seed: int | None = 0,
    progress: bool = False, **flat: Any,
) -> TwoViewEstimate:
    """Relative pose of a calibrated pair: E, R, t (x1 = R x0 + t, unit t) from matches.

    K0, K1: [3, 3] intrinsics of the two images (finite, positive focal lengths).
    """
    return _estimate("E", kpts0, kpts1, K0, K1, image0=image0, image1=image1, scorer=scorer,
                     method=canonical_method(method), ransac=ransac, refine=refine, fsnet=fsnet,
                     match_scores=match_scores, threshold_px=threshold_px, seed=seed,
                     progress=progress, flat=flat, caller="estimate_relative_pose")


def estimate_fundamental(
    kpts0: Any, kpts1: Any, *, image0: Any = None, image1: Any = None, scorer: Any = None,
    method: str = "magsac", ransac: RansacOptions = _DEFAULT_RANSAC,
    refine: RefineOptions = _DEFAULT_REFINE, fsnet: FSNetOptions = _DEFAULT_FSNET,
    match_scores: Any = None, threshold_px: float = 1.0, seed: int | None = 0,
    progress: bool = False, **flat: Any,
) -> TwoViewEstimate:
    """Fundamental matrix of an uncalibrated pair (x1^T F x0 = 0, pixels) from matches."""
    return _estimate("F", kpts0, kpts1, None, None, image0=image0, image1=image1, scorer=scorer,
                     method=canonical_method(method), ransac=ransac, refine=refine, fsnet=fsnet,
                     match_scores=match_scores, threshold_px=threshold_px, seed=seed,
                     progress=progress, flat=flat, caller="estimate_fundamental")


estimate_relative_pose.__doc__ += _DOC_ARGS
estimate_fundamental.__doc__ += _DOC_ARGS

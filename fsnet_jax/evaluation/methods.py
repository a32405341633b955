"""The scoring methods of the paper's tables, all selecting through `fsnet_jax.selection.select`.

Every method turns one pool into scores [H] (higher is better); `select` then takes the best
hypothesis, refines it on its inliers and measures it, so every method shares the pool, the
refinement and the error computation:

- `ransac`: inlier counts at `ransac_threshold_px`.
- `magsac`: MAGSAC++ quality with `magsac_tau_max_px`.
- `fsnet`: -max(e_t, e_R) of FSNet's predicted errors.
- `fsnet_corresp_filter`: FSNet when the pair has at most `corresp_threshold` correspondences
  (the paper's "0-100" split, `metrics.LOW_CORRESPONDENCE_MAX`), MAGSAC++ otherwise.
- `fsnet_candidate_filter`: MAGSAC++ keeps its top k hypotheses (k = 10 for F, 20 for E unless
  `candidate_k` says otherwise), FSNet picks among them.

Two references need no model (validation reports them beside FSNet): `random`, a uniformly
random hypothesis (seeded by `MethodConfig.seed` and the pair's name), and `oracle`, the
hypothesis with the smallest true max(e_R, e_t) (pools with ground truth only).

`PairContext` holds one pair's pool and caches what the methods share: the RANSAC and MAGSAC++
scores, FSNet's pair encoding and per-hypothesis predictions (each hypothesis is scored at most once
per pair, whichever methods ask) and one refined model per selected hypothesis index (the
refinement of a hypothesis does not depend on which method picked it; each method's `Selection`
still carries its own scores). It also times each component.
"""

from __future__ import annotations

import dataclasses
import time
import zlib
from typing import Any

import jax
import numpy as np

from fsnet_jax.deprecations import canonical_method
from fsnet_jax.errors import InputError
from fsnet_jax.evaluation.estimator_rows import (
    ESTIMATOR_FSNET_METHODS,
    ESTIMATOR_METHODS,
    estimator_selection,
)
from fsnet_jax.metrics import LOW_CORRESPONDENCE_MAX
from fsnet_jax.models.fsnet import Geometry
from fsnet_jax.preprocessing import preprocess, read_image
from fsnet_jax.ranking import best_index, selection_cost
from fsnet_jax.selection import Selection, magsac_scorer, ransac_scorer, select

# The paper's pool-based methods, then the estimator's rows (`evaluation.estimator_rows`)
# on the same correspondences.
POOL_METHOD_NAMES = ("ransac", "magsac", "fsnet", "fsnet_corresp_filter", "fsnet_candidate_filter")
METHOD_NAMES = POOL_METHOD_NAMES + ESTIMATOR_METHODS
REFERENCE_METHODS = ("random", "oracle")
FSNET_METHODS = frozenset({"fsnet", "fsnet_corresp_filter", "fsnet_candidate_filter"}
                          | ESTIMATOR_FSNET_METHODS)
# The paper's candidate-filter k, from its validation search.
DEFAULT_CANDIDATE_K = {"fundamental": 10, "essential": 20}
# Timing components, in seconds; the per-method costs below are sums of these.
TIMING_KEYS = ("ransac", "magsac", "fsnet_encode", "fsnet_scoring", "refinement")


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    """Settings shared by all methods.

    Attributes:
      ransac_threshold_px: RANSAC inlier threshold, pixels (Sampson distance).
      magsac_tau_max_px: MAGSAC++ largest threshold tau_max, pixels.
      inlier_threshold_px: threshold of the inliers the refinement uses, pixels (all methods).
      refine: refine selected hypotheses (least squares + Levenberg-Marquardt).
      corresp_threshold: the correspondence filter uses FSNet for pairs with at most this many
        correspondences (default: the paper's 0-100 split).
      candidate_k: MAGSAC++ candidates FSNet chooses from; None = 10 for F pools, 20 for E.
      loss: the loss the FSNet weights were trained with; it decides how FSNet's outputs rank
        hypotheses (`ranking.selection_cost`; for the paper's losses the smallest
        predicted max(e_t, e_R) wins).
      seed: base seed of the `random` reference.
    """

    ransac_threshold_px: float = 1.0
    magsac_tau_max_px: float = 3.0
    inlier_threshold_px: float = 1.0
    refine: bool = True
    corresp_threshold: int = LOW_CORRESPONDENCE_MAX
    candidate_k: int | None = None
    loss: str = "soft_l1"
    seed: int = 0

    def k_for(self, kind: str) -> int:
        """The candidate-filter k for a pool of `kind`."""
        return int(self.candidate_k) if self.candidate_k is not None else DEFAULT_CANDIDATE_K[kind]


def check_methods(methods: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Validates method names (InputError naming `--methods` otherwise); keeps the given order."""
    known = METHOD_NAMES + REFERENCE_METHODS
    methods = [canonical_method(m) for m in methods]
    bad = [m for m in methods if m not in known]
    if bad or not methods:
        raise InputError(f"--methods: expected names from {', '.join(known)}, got "
                         f"{', '.join(methods) or 'none'}")
    return tuple(dict.fromkeys(methods))


class FSNetPoolPredictor:
    """FSNet for pools: loads and encodes a pair's images once, predicts the errors (e_t, e_R),
    degrees, lower is better, of any subset of hypotheses (`PairContext.fsnet_scores` turns
    them into scores, higher is better).

    Args:
      scorer: an `fsnet_jax.scoring.FSNetScorer`.
      max_cached_pairs: encodings kept (pairs are usually evaluated one after the other).
    """

    def __init__(self, scorer: Any, max_cached_pairs: int = 2):
        self.scorer = scorer
        self.max_cached_pairs = max(1, int(max_cached_pairs))
        self._encodings: dict[tuple[str, str], tuple[Any, Any]] = {}

    def warmup(self) -> None:
        """Compiles the encoder and one scoring chunk on a blank pair, so that per-pair timings
        measure running, not JIT compilation."""
        s = self.scorer.image_size
        blank = np.zeros((1, s, s, 3), np.float32)
        features = self.scorer.encode(blank, blank)
        one = np.ones(2, np.float32)
        # score_encoded returns host arrays, so this blocks until both programs have run.
        # x1^T F x0 = 0 for a sideways motion: horizontal epipolar lines, finite everywhere.
        F = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]], np.float32)
        self.scorer.score_encoded(features, F, Geometry(0 * one, one, 0 * one, one))

    @staticmethod
    def image_paths(pool: dict[str, Any]) -> tuple[str, str]:
        """(image0, image1) paths stored in a pool; InputError when the pool has none."""
        a, b = pool.get("image0"), pool.get("image1")
        if not a or not b:
            raise InputError("pool: has no image0/image1 paths, which FSNet needs")
        return str(a), str(b)

    def encode(self, pool: dict[str, Any]) -> tuple[Any, Any]:
        """(PairFeatures, Geometry) of a pool's images, cached by their paths.

        Raises:
          InputError naming the image file when it is missing or unreadable.
        """
        key = self.image_paths(pool)
        if key not in self._encodings:
            size, resize = self.scorer.image_size, self.scorer.resize
            pa = preprocess(read_image(key[0]), size, key[0], resize)
            pb = preprocess(read_image(key[1]), size, key[1], resize)
            # JAX dispatches asynchronously: wait, so that encode time is not billed to scoring.
            features = jax.block_until_ready(self.scorer.encode(pa.image, pb.image))
            while len(self._encodings) >= self.max_cached_pairs:
                self._encodings.pop(next(iter(self._encodings)))
            self._encodings[key] = (features, Geometry(pa.disp, pa.scale, pb.disp, pb.scale))
        return self._encodings[key]

    def predict(self, pool: dict[str, Any], indices: np.ndarray | None = None) -> np.ndarray:
        """FSNet's (e_t, e_R) predictions, degrees, for hypotheses `indices` (all by default).

        Returns:
          [len(indices), 2] float32 (translation, rotation).
        """
        features, geometry = self.encode(pool)
        fs = np.asarray(pool["fundamentals"], np.float32)
        if indices is not None:
            fs = fs[np.asarray(indices, dtype=np.int64)]
        return self.scorer.score_encoded(features, fs, geometry)


# The name this class had before (it returns errors, not scores); for code written against it.
FSNetPoolScorer = FSNetPoolPredictor


def top_k(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k highest scores, best first (ties by index, so runs are reproducible)."""
    scores = np.asarray(scores, dtype=np.float64)
    order = np.argsort(-np.where(np.isfinite(scores), scores, -np.inf), kind="stable")
    return order[: max(1, int(k))]


class PairContext:
    """One pair's pool with the caches and timings its methods share.

    Args:
      name: the pair's name.
      pool: its hypothesis pool (`fsnet_jax.hypotheses.load_pool`).
      config: method settings.
      fsnet: FSNet for pools, or None when no FSNet method is evaluated.
    """

    def __init__(self, name: str, pool: dict[str, Any], config: MethodConfig,
                 fsnet: FSNetPoolPredictor | None = None):
        self.name = name
        self.pool = pool
        self.config = config
        self.fsnet = fsnet
        self.kind = str(pool["kind"])
        self.num_hypotheses = int(len(pool["fundamentals"]))
        self.num_correspondences = int(len(pool["keypoints0"]))
        self.timings = dict.fromkeys(TIMING_KEYS, 0.0)
        self.hypotheses_scored = 0
        self.refinements = 0
        self._cached_scores: dict[str, np.ndarray] = {}
        self._fsnet = np.full((self.num_hypotheses, 2), np.nan)
        self._fsnet_done = np.zeros(self.num_hypotheses, dtype=bool)
        self._selections: dict[int, Selection] = {}
        self._estimates: dict[str, tuple[Selection, float]] = {}

    # Shared scores ------------------------------------------------------------------------------

    def _correspondence_scores(self, name: str, scorer) -> np.ndarray:
        """[H] scores of a correspondence-based scorer, computed once per pair and timed."""
        if name not in self._cached_scores:
            start = time.perf_counter()
            self._cached_scores[name] = np.asarray(scorer(self.pool), dtype=np.float64)
            self.timings[name] += time.perf_counter() - start
        return self._cached_scores[name]

    def ransac_scores(self) -> np.ndarray:
        """[H] RANSAC inlier counts."""
        return self._correspondence_scores(
            "ransac", ransac_scorer(self.config.ransac_threshold_px))

    def magsac_scores(self) -> np.ndarray:
        """[H] MAGSAC++ qualities."""
        return self._correspondence_scores(
            "magsac", magsac_scorer(self.config.magsac_tau_max_px))

    def fsnet_predictions(self, indices: np.ndarray | None = None) -> np.ndarray:
        """[H, 2] FSNet (e_t, e_R) predictions, degrees; rows outside `indices` may be NaN.

        Hypotheses already scored for this pair are not scored again.
        """
        if self.fsnet is None:
            raise InputError("FSNet methods need --weights (or a synthetic_cpu training run)")
        wanted = np.arange(self.num_hypotheses) if indices is None else np.asarray(indices)
        todo = wanted[~self._fsnet_done[wanted]]
        if len(todo):
            start = time.perf_counter()
            self.fsnet.encode(self.pool)
            encoded = time.perf_counter()
            self._fsnet[todo] = self.fsnet.predict(self.pool, todo)
            self._fsnet_done[todo] = True
            self.timings["fsnet_encode"] += encoded - start
            self.timings["fsnet_scoring"] += time.perf_counter() - encoded
            self.hypotheses_scored += len(todo)
        return self._fsnet

    def fsnet_scores(self, indices: np.ndarray | None = None) -> np.ndarray:
        """[H] FSNet's scores, -selection_cost of its predictions (-max(e_t, e_R) for the
        paper's losses); -inf outside `indices`."""
        pred = self.fsnet_predictions(indices)
        scores = np.full(self.num_hypotheses, -np.inf)
        rows = np.arange(self.num_hypotheses) if indices is None else np.asarray(indices)
        scores[rows] = -np.asarray(selection_cost(pred[rows], self.config.loss), np.float64)
        return scores

    def random_scores(self) -> np.ndarray:
        """[H] uniform random scores (their argmax is a uniformly random hypothesis), seeded by
        the config's seed and the pair's name, so a pair's pick does not depend on pair order."""
        rng = np.random.default_rng([int(self.config.seed), zlib.crc32(self.name.encode())])
        return rng.uniform(size=self.num_hypotheses)

    def oracle_scores(self) -> np.ndarray:
        """[H] -max(e_R, e_t) of the pool's ground truth (InputError without it)."""
        if "err_R" not in self.pool or "err_t" not in self.pool:
            raise InputError(f"{self.name}: the oracle needs pools with ground-truth errors")
        return -np.maximum(np.asarray(self.pool["err_R"], np.float64),
                           np.asarray(self.pool["err_t"], np.float64))

    # Methods -----------------------------------------------------------------------------------

    def candidate_scores(self, k: int) -> np.ndarray:
        """Candidate filter: FSNet's scores on MAGSAC++'s top k, -inf elsewhere.

        When FSNet gives no finite score among them, MAGSAC++'s own scores are returned.
        """
        candidates = top_k(self.magsac_scores(), min(k, self.num_hypotheses))
        scores = self.fsnet_scores(candidates)
        if not np.isfinite(scores[candidates]).any():
            return self.magsac_scores()
        return scores

    def corresp_filter_uses_fsnet(self) -> bool:
        """Whether the correspondence filter hands this pair to FSNet (at most
        `corresp_threshold` correspondences, inclusive like the paper's 0-100 split)."""
        return self.num_correspondences <= self.config.corresp_threshold

    def method_scores(self, method: str) -> np.ndarray:
        """[H] scores of one method (see the module docstring), higher is better."""
        if method == "ransac":
            return self.ransac_scores()
        if method == "magsac":
            return self.magsac_scores()
        if method == "fsnet":
            return self.fsnet_scores()
        if method == "fsnet_corresp_filter":
            return self.fsnet_scores() if self.corresp_filter_uses_fsnet() else self.magsac_scores()
        if method == "fsnet_candidate_filter":
            return self.candidate_scores(self.config.k_for(self.kind))
        if method == "random":
            return self.random_scores()
        if method == "oracle":
            return self.oracle_scores()
        raise InputError(f"--methods: unknown method {method!r}; expected one of {METHOD_NAMES}")

    def select_scores(self, scores: np.ndarray) -> Selection:
        """`select` with precomputed scores; the refined model is cached by the hypothesis the
        scores pick, the returned `Selection` carries these scores."""
        if self.num_hypotheses == 0:
            return select(self.pool, lambda _: scores, refine=self.config.refine,
                          inlier_threshold_px=self.config.inlier_threshold_px)
        index = best_index(scores)
        if index not in self._selections:
            start = time.perf_counter()
            self._selections[index] = select(
                self.pool, lambda _: scores, refine=self.config.refine,
                inlier_threshold_px=self.config.inlier_threshold_px,
            )
            self.timings["refinement"] += time.perf_counter() - start
            self.refinements += 1
        return dataclasses.replace(self._selections[index],
                                   scores=np.asarray(scores, np.float64).astype(np.float32))

    def run_estimator(self, method: str) -> Selection:
        """The estimator's result on this pair's correspondences (ESTIMATOR_METHODS), cached."""
        if method not in self._estimates:
            if method in ESTIMATOR_FSNET_METHODS and self.fsnet is None:
                raise InputError(f"{method} needs --weights")
            scorer = self.fsnet.scorer if self.fsnet is not None else None
            self._estimates[method] = estimator_selection(
                self.pool, method, scorer, threshold_px=self.config.inlier_threshold_px)
        return self._estimates[method][0]

    def run(self, method: str) -> Selection:
        """The selection of one method on this pair."""
        if method in ESTIMATOR_METHODS:
            return self.run_estimator(method)
        if self.num_hypotheses == 0:
            return self.select_scores(np.zeros(0))
        return self.select_scores(self.method_scores(method))

    # Timing ------------------------------------------------------------------------------------

    def method_seconds(self, method: str) -> float:
        """What `method` alone would have cost on this pair, seconds: the components it uses
        (FSNet scoring pro rata for the hypotheses it needs) plus one refinement."""
        if method in ESTIMATOR_METHODS:
            return self._estimates[method][1] if method in self._estimates else 0.0
        t = self.timings
        refine = t["refinement"] / max(self.refinements, 1)
        per_hypothesis = t["fsnet_scoring"] / max(self.hypotheses_scored, 1)

        def fsnet_cost(n: int) -> float:
            return t["fsnet_encode"] + per_hypothesis * n

        if method == "ransac":
            return t["ransac"] + refine
        if method in REFERENCE_METHODS:
            return refine
        if method == "magsac":
            return t["magsac"] + refine
        if method == "fsnet":
            return fsnet_cost(self.num_hypotheses) + refine
        if method == "fsnet_corresp_filter":
            if self.corresp_filter_uses_fsnet():
                return fsnet_cost(self.num_hypotheses) + refine
            return t["magsac"] + refine
        k = min(self.config.k_for(self.kind), self.num_hypotheses)
        return t["magsac"] + fsnet_cost(k) + refine

"""The scoring methods of the paper's tables, all selecting through `fsnet_jax.selection.select`.

Every method turns one pool into scores [H] (higher is better); `select` then takes the best
hypothesis, refines it on its inliers and measures it, so every method shares the pool, the
refinement and the error computation:

- `ransac`: inlier counts at `ransac_threshold_px`.
- `magsac`: MAGSAC++ quality with `magsac_tau_max_px`.
- `fsnet`: -max(e_t, e_R) of FSNet's predicted errors.
- `fsnet_corresp_filter`: FSNet when the pair has fewer than `corresp_threshold` correspondences,
  MAGSAC++ otherwise.
- `fsnet_candidate_filter`: MAGSAC++ keeps its top k hypotheses (k = 10 for F, 20 for E unless
  `candidate_k` says otherwise), FSNet picks among them.

`PairContext` holds one pair's pool and caches what the methods share: the RANSAC and MAGSAC++
scores, FSNet's pair encoding and per-hypothesis predictions (each hypothesis is scored at most once
per pair, whichever methods ask) and one `Selection` per selected hypothesis index (the refinement
of a hypothesis does not depend on which method picked it). It also times each component.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from fsnet_jax.errors import InputError
from fsnet_jax.estimation.evaluation import (
    ESTIMATOR_FSNET_METHODS,
    ESTIMATOR_METHODS,
    estimator_selection,
)
from fsnet_jax.selection import Scorer, Selection, magsac_scorer, ransac_scorer, select

# The paper's pool-based methods, then the estimator's rows (`fsnet_jax.estimation.evaluation`)
# on the same correspondences.
POOL_METHOD_NAMES = ("ransac", "magsac", "fsnet", "fsnet_corresp_filter", "fsnet_candidate_filter")
METHOD_NAMES = POOL_METHOD_NAMES + ESTIMATOR_METHODS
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
      corresp_threshold: the correspondence filter uses FSNet below this many correspondences.
      candidate_k: MAGSAC++ candidates FSNet chooses from; None = 10 for F pools, 20 for E.
    """

    ransac_threshold_px: float = 1.0
    magsac_tau_max_px: float = 3.0
    inlier_threshold_px: float = 1.0
    refine: bool = True
    corresp_threshold: int = 100
    candidate_k: int | None = None

    def k_for(self, kind: str) -> int:
        """The candidate-filter k for a pool of `kind`."""
        return int(self.candidate_k) if self.candidate_k is not None else DEFAULT_CANDIDATE_K[kind]


def check_methods(methods: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Validates method names (InputError naming `--methods` otherwise); keeps the given order."""
    bad = [m for m in methods if m not in METHOD_NAMES]
    if bad or not methods:
        raise InputError(f"--methods: expected names from {', '.join(METHOD_NAMES)}, got "
                         f"{', '.join(methods) or 'none'}")
    return tuple(dict.fromkeys(methods))


class FSNetPoolScorer:
    """FSNet for pools: loads and encodes a pair's images once, scores any subset of hypotheses.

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
        from fsnet_jax.models.fsnet import Geometry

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
        import jax

        from fsnet_jax.models.fsnet import Geometry
        from fsnet_jax.preprocessing import preprocess, read_image

        key = self.image_paths(pool)
        if key not in self._encodings:
            size = self.scorer.image_size
            pa = preprocess(read_image(key[0]), size, key[0])
            pb = preprocess(read_image(key[1]), size, key[1])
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


def fsnet_scorer(fsnet: FSNetPoolScorer) -> Scorer:
    """A `select` scorer from FSNet: -max(e_t, e_R) of its predictions (NaN stays NaN)."""

    def scorer(pool: dict[str, Any]) -> np.ndarray:
        return -np.max(fsnet.predict(pool).astype(np.float64), axis=1)

    scorer.__name__ = "fsnet"
    return scorer


def best_index(scores: np.ndarray) -> int:
    """The row `select` picks for these scores (NaN counts as worst)."""
    scores = np.asarray(scores, dtype=np.float64)
    return int(np.argmax(np.where(np.isfinite(scores), scores, -np.inf)))


def top_k(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k highest scores, best first (ties by index, so runs are reproducible)."""
    scores = np.asarray(scores, dtype=np.float64)
    order = np.argsort(-np.where(np.isfinite(scores), scores, -np.inf), kind="stable")
    return order[: max(1, int(k))]


class PairContext:
    """One pair's pool with the caches and timings its methods share.

    Args:
      name: the pair's name.
      pool: its hypothesis pool (`fsnet_jax.pools.load_pool`).
      config: method settings.
      fsnet: FSNet for pools, or None when no FSNet method is evaluated.
    """

    def __init__(self, name: str, pool: dict[str, Any], config: MethodConfig,
                 fsnet: FSNetPoolScorer | None = None):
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
        self._ransac: np.ndarray | None = None
        self._magsac: np.ndarray | None = None
        self._fsnet = np.full((self.num_hypotheses, 2), np.nan)
        self._fsnet_done = np.zeros(self.num_hypotheses, dtype=bool)
        self._selections: dict[int, Selection] = {}
        self._estimates: dict[str, tuple[Selection, float]] = {}

    # Shared scores ------------------------------------------------------------------------------

    def ransac_scores(self) -> np.ndarray:
        """[H] RANSAC inlier counts."""
        if self._ransac is None:
            start = time.perf_counter()
            self._ransac = np.asarray(ransac_scorer(self.config.ransac_threshold_px)(self.pool),
                                      dtype=np.float64)
            self.timings["ransac"] += time.perf_counter() - start
        return self._ransac

    def magsac_scores(self) -> np.ndarray:
        """[H] MAGSAC++ qualities."""
        if self._magsac is None:
            start = time.perf_counter()
            self._magsac = np.asarray(magsac_scorer(self.config.magsac_tau_max_px)(self.pool),
                                      dtype=np.float64)
            self.timings["magsac"] += time.perf_counter() - start
        return self._magsac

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
        """[H] -max(e_t, e_R) of FSNet's predictions; -inf outside `indices`."""
        pred = self.fsnet_predictions(indices)
        scores = np.full(self.num_hypotheses, -np.inf)
        rows = np.arange(self.num_hypotheses) if indices is None else np.asarray(indices)
        scores[rows] = -np.max(pred[rows], axis=1)
        return scores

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

    def method_scores(self, method: str) -> np.ndarray:
        """[H] scores of one method (see the module docstring), higher is better."""
        if method == "ransac":
            return self.ransac_scores()
        if method == "magsac":
            return self.magsac_scores()
        if method == "fsnet":
            return self.fsnet_scores()
        if method == "fsnet_corresp_filter":
            if self.num_correspondences < self.config.corresp_threshold:
                return self.fsnet_scores()
            return self.magsac_scores()
        if method == "fsnet_candidate_filter":
            return self.candidate_scores(self.config.k_for(self.kind))
        raise InputError(f"--methods: unknown method {method!r}; expected one of {METHOD_NAMES}")

    def select_scores(self, scores: np.ndarray) -> Selection:
        """`select` with precomputed scores, cached by the hypothesis they pick."""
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
        return self._selections[index]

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
        if method == "magsac":
            return t["magsac"] + refine
        if method == "fsnet":
            return fsnet_cost(self.num_hypotheses) + refine
        if method == "fsnet_corresp_filter":
            if self.num_correspondences < self.config.corresp_threshold:
                return fsnet_cost(self.num_hypotheses) + refine
            return t["magsac"] + refine
        k = min(self.config.k_for(self.kind), self.num_hypotheses)
        return t["magsac"] + fsnet_cost(k) + refine

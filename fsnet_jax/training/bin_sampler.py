"""Which pair and which hypothesis each training example is.

The paper: "we cluster the hypotheses into bins based on the pose error and randomly select a bin,
from which one hypothesis is uniformly sampled". Pools are dominated by bad hypotheses; drawing a
bin first gives the good ones (and the ground truth) as much weight as the bad ones. Empty bins are
never drawn.

Examples are numbered globally (example k of the run is batch k // B, slot k % B). Which pair
example k reads is the input pipeline's (`input_pipeline.pair_order`: a seeded permutation per
epoch); the hypothesis draw of example k uses its own generator seeded by (seed, k). Nothing is
carried from one example to the next, so the data order of a run is a pure function of (seed, k):
resuming at any step, on any number of workers or hosts, gives the same examples.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

# Pose-error bin edges, degrees: fine where hypotheses are good, coarse where all are bad.
DEFAULT_BIN_EDGES = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 40.0, 80.0, 180.0)
# Stream tag of the hypothesis draws (1 since the pair permutation, now grain's, used stream 0).
_HYPOTHESIS_STREAM = 1


def hypothesis_bins(errors_deg: Any, edges: Sequence[float] = DEFAULT_BIN_EDGES) -> np.ndarray:
    """The bin of each hypothesis' pose error.

    Args:
      errors_deg: [H] pose errors max(e_R, e_t), degrees; non-finite = unusable.
      edges: [K + 1] increasing bin edges, degrees; bin i is [edges[i], edges[i + 1]), the last
        one closed; errors beyond the last edge go into the last bin.

    Returns:
      [H] int bin index in [0, K), -1 for unusable hypotheses.
    """
    e = np.asarray(errors_deg, dtype=np.float64).reshape(-1)
    edges = np.asarray(edges, dtype=np.float64)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"bin edges must be increasing with at least 2 entries, got {edges}")
    bins = np.clip(np.searchsorted(edges, e, side="right") - 1, 0, len(edges) - 2)
    return np.where(np.isfinite(e), bins, -1)


def draw_hypothesis(errors_deg: Any, rng: np.random.Generator,
                    edges: Sequence[float] = DEFAULT_BIN_EDGES) -> int:
    """A hypothesis index: a non-empty bin uniformly, then a hypothesis of it uniformly.

    Args:
      errors_deg: [H] pose errors, degrees (non-finite ones are never drawn).
      rng: the generator of this example.
      edges: bin edges, degrees (see `hypothesis_bins`).

    Returns:
      index into the H hypotheses. Raises ValueError when no hypothesis is usable.
    """
    bins, present = _nonempty_bins(errors_deg, edges)
    return _member(bins, present[rng.integers(present.size)], rng)


def _nonempty_bins(errors_deg: Any, edges: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    bins = hypothesis_bins(errors_deg, edges)
    present = np.unique(bins[bins >= 0])
    if present.size == 0:
        raise ValueError("no hypothesis with a finite pose error")
    return bins, present


def _member(bins: np.ndarray, chosen: int, rng: np.random.Generator) -> int:
    members = np.flatnonzero(bins == chosen)
    return int(members[rng.integers(members.size)])


def draw_hypotheses(errors_deg: Any, rng: np.random.Generator, count: int,
                    edges: Sequence[float] = DEFAULT_BIN_EDGES) -> np.ndarray:
    """`count` hypothesis indices of one pair: distinct bins (while there are enough), each
    drawn uniformly, then a hypothesis in each uniformly.

    Each draw is still uniform over the non-empty bins (marginally), as in the paper; drawing
    the bins without replacement spreads one pair's hypotheses over the error range, so the
    shared image encoding is supervised with good and bad hypotheses together. `count == 1` is
    exactly `draw_hypothesis` with the same generator.

    Returns:
      [count] int indices into the H hypotheses. Raises ValueError when none is usable.
    """
    if count == 1:
        return np.array([draw_hypothesis(errors_deg, rng, edges)])
    bins, present = _nonempty_bins(errors_deg, edges)
    chosen = rng.choice(present, size=count, replace=count > present.size)
    return np.array([_member(bins, b, rng) for b in chosen])


def example_rng(seed: int, example: int) -> np.random.Generator:
    """The generator of global example `example` (hypothesis draw and any augmentation)."""
    return np.random.default_rng([int(seed), _HYPOTHESIS_STREAM, int(example)])

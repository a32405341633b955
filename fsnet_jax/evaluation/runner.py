"""The loop over pairs: every method on every pool, per-pair records, timings, skipped pairs.

`evaluate.py` and training validation both run through `evaluate_pairs`. A pair with one of the
documented per-pair input failures (a corrupt or unreadable pool file, no image paths, a missing
or undecodable image: `PairSkipped`) is reported (`skipped`, with its reason) and left out of
every method's metrics, so all methods are always compared on the same pairs; it never ends the
run. Anything else is a bug and raises, so that it cannot pass for a pair that "failed".
"""

from __future__ import annotations

import logging
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from fsnet_jax.errors import InputError
from fsnet_jax.evaluation.analyses import NEEDS_FSNET
from fsnet_jax.evaluation.methods import (
    FSNET_METHODS,
    TIMING_KEYS,
    FSNetPoolPredictor,
    MethodConfig,
    PairContext,
)
from fsnet_jax.evaluation.sources import PoolRef
from fsnet_jax.hypotheses import load_pool

log = logging.getLogger(__name__)
GOOD_POSE_DEG = 10.0


class PairSkipped(Exception):
    """A pair that cannot be evaluated; `reason` is the category the report counts."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


def pool_best_error(pool: dict[str, Any]) -> float | None:
    """The smallest max(e_R, e_t) of any hypothesis in the pool, degrees (None without GT)."""
    if "err_R" not in pool or "err_t" not in pool:
        return None
    err = np.maximum(np.asarray(pool["err_R"]), np.asarray(pool["err_t"]))
    return float(np.min(err)) if len(err) else None


def _selection_record(selection) -> dict[str, Any]:
    out = {
        "index": int(selection.index),
        "err_R": None if selection.err_R is None else float(selection.err_R),
        "err_t": None if selection.err_t is None else float(selection.err_t),
        "num_inliers": int(np.sum(selection.inliers)),
        "refined": bool(selection.refined),
        "R": None if selection.R is None else np.asarray(selection.R, float).round(8).tolist(),
        "t": None if selection.t is None else np.asarray(selection.t, float).round(8).tolist(),
    }
    return out


def evaluate_pair(ref: PoolRef, methods: Sequence[str], config: MethodConfig,
                  fsnet: FSNetPoolPredictor | None, hooks: dict[str, Any]) -> dict[str, Any]:
    """Runs every method (and every analysis hook) on one pair.

    Args:
      ref: the pair. methods: method names. config: method settings.
      fsnet: FSNet for pools (needed by FSNet methods and some analyses).
      hooks: {analysis name: callable(ctx, selections, ref) -> dict | None}.

    Returns:
      The pair's record: name, kind, num_correspondences, num_hypotheses, empty_reason,
      best_pool_error, methods {name: selection record}, seconds {name: seconds},
      timings {component: seconds}, hypotheses_scored, analyses {name: dict}.

    Raises:
      PairSkipped for a pair that cannot be evaluated (the caller reports and skips it).
    """
    try:
        pool = load_pool(ref.path)
    except InputError as err:
        raise PairSkipped("unreadable pool", str(err)) from err
    except (zipfile.BadZipFile, EOFError, KeyError, OSError, ValueError) as err:
        # A truncated or foreign .npz can fail inside NumPy before load_pool can name it.
        raise PairSkipped("unreadable pool", f"{ref.path}: not a readable pool "
                                             f"({type(err).__name__}: {err})") from err
    if ref.images is not None:
        pool = dict(pool, image0=ref.images[0], image1=ref.images[1])
    ctx = PairContext(ref.name, pool, config, fsnet)
    if fsnet is not None and ctx.num_hypotheses and (
            FSNET_METHODS.intersection(methods) or NEEDS_FSNET.intersection(hooks)):
        # Reading the images first, so a missing one skips the pair for every method alike.
        try:
            paths = fsnet.image_paths(pool)
        except InputError as err:
            raise PairSkipped("no image paths", f"{ref.path}: {err}") from err
        for path in paths:
            if not Path(path).is_file():
                raise PairSkipped("missing image", f"image file {path} not found")
        start = time.perf_counter()
        try:
            fsnet.encode(pool)
        except InputError as err:
            raise PairSkipped("unreadable image", str(err)) from err
        ctx.timings["fsnet_encode"] += time.perf_counter() - start
    selections = {m: ctx.run(m) for m in methods}
    record = {
        "name": ref.name,
        "kind": ctx.kind,
        "num_correspondences": ctx.num_correspondences,
        "num_hypotheses": ctx.num_hypotheses,
        "empty_reason": str(pool.get("empty_reason", "")),
        "best_pool_error": pool_best_error(pool),
        "methods": {m: _selection_record(s) for m, s in selections.items()},
        "seconds": {m: round(ctx.method_seconds(m), 6) for m in methods},
    }
    analyses = {}
    for name, hook in hooks.items():
        result = hook(ctx, selections, ref)
        if result is not None:
            analyses[name] = result
    record["analyses"] = analyses
    record["timings"] = {k: round(v, 6) for k, v in ctx.timings.items()}
    record["hypotheses_scored"] = ctx.hypotheses_scored
    record["refinements"] = ctx.refinements
    return record


def evaluate_pairs(pairs: Sequence[PoolRef], methods: Sequence[str], config: MethodConfig,
                   fsnet: FSNetPoolPredictor | None = None, hooks: dict[str, Any] | None = None,
                   progress: bool = True) -> tuple[list[dict[str, Any]], dict[str, dict[str, str]]]:
    """Evaluates every pair (see `evaluate_pair`) with a progress bar.

    Returns:
      (records of the evaluated pairs, {pair name: {'reason', 'detail'}} of the skipped ones).
    """
    hooks = hooks or {}
    records: list[dict[str, Any]] = []
    skipped: dict[str, dict[str, str]] = {}
    bar = tqdm(pairs, desc="evaluate", unit="pair", disable=not progress)
    for ref in bar:
        try:
            records.append(evaluate_pair(ref, methods, config, fsnet, hooks))
        except PairSkipped as skip:
            skipped[ref.name] = {"reason": skip.reason, "detail": skip.detail}
        if ref.name in skipped:
            log.warning("skipped pair %s: %s", ref.name, skipped[ref.name]["detail"])
        bar.set_postfix(skipped=len(skipped), refresh=False)
    bar.close()
    return records, skipped


def timing_summary(records: Sequence[dict[str, Any]], methods: Sequence[str]) -> dict[str, Any]:
    """Per-component and per-method timings over the evaluated pairs.

    Returns:
      {'components': {name: {'total_s', 'per_pair_median_s'}}, 'fsnet_per_hypothesis_ms',
      'refinement_per_selection_ms', 'methods': {name: {'total_s', 'per_pair_mean_s',
      'per_pair_median_s'}}} over the pairs with hypotheses. The first pairs include JIT
      compilation of the correspondence scorers; medians are robust to it.
    """
    comps = {}
    # Empty pools cost nothing and would pull the medians to zero.
    busy = [r for r in records if r["num_hypotheses"]]
    for key in TIMING_KEYS:
        values = np.array([r["timings"][key] for r in busy]) if busy else np.zeros(0)
        comps[key] = {"total_s": round(float(values.sum()), 4),
                      "per_pair_median_s": round(float(np.median(values)), 6)
                      if len(values) else None}
    scored = sum(r["hypotheses_scored"] for r in records)
    per_hyp = [r["timings"]["fsnet_scoring"] / r["hypotheses_scored"] for r in records
               if r["hypotheses_scored"]]
    refinements = sum(r["refinements"] for r in records)
    out = {
        "components": comps,
        "fsnet_hypotheses_scored": int(scored),
        "fsnet_per_hypothesis_ms": round(1e3 * float(np.median(per_hyp)), 4) if per_hyp else None,
        "refinements": int(refinements),
        "refinement_per_selection_ms": round(
            1e3 * comps["refinement"]["total_s"] / refinements, 4) if refinements else None,
        "methods": {},
    }
    for m in methods:
        values = np.array([r["seconds"][m] for r in busy]) if busy else np.zeros(0)
        out["methods"][m] = {
            "total_s": round(float(values.sum()), 4),
            "per_pair_mean_s": round(float(values.mean()), 6) if len(values) else None,
            "per_pair_median_s": round(float(np.median(values)), 6) if len(values) else None,
        }
    return out

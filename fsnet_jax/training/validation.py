"""Validation on held-out pools: the hypothesis each method prefers, scored by `fsnet_jax.metrics`.

Per pair, FSNet scores every hypothesis of the pool and the one with the smallest
`losses.selection_cost` is taken; its ground-truth errors (from the pool, no refinement, so the
comparison is about selection alone) go into mAA@10 and the medians. Two references need no
model: `random` (a uniformly random pick with a fixed seed; `val_maa_random` is its expected mAA,
computed exactly as the mean over the pool's hypotheses) and `oracle` (the hypothesis with the
smallest true error). RANSAC and
MAGSAC++ (`fsnet_jax.selection` scorers) are available for the final report.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from fsnet_jax.metrics import accuracies, mean_average_accuracy, pose_metrics
from fsnet_jax.training.input_pipeline import PoolEntry
from fsnet_jax.training.losses import resolve_loss, selection_cost

THRESHOLDS = np.arange(1, 11)


def expected_random_maa(err_R: np.ndarray, err_t: np.ndarray) -> float:
    """mAA@10 of one pair under a uniformly random pick (mean of the per-hypothesis mAA)."""
    e = np.maximum(err_R, err_t)
    return float(accuracies(e, THRESHOLDS).mean()) if e.size else 0.0


def gain_over_random(chosen_max_err: np.ndarray, random_maa: np.ndarray,
                     resamples: int = 2000, seed: int = 0) -> dict[str, float]:
    """The model's mAA@10 minus random selection's, with a paired bootstrap over pairs.

    Args:
      chosen_max_err: [P] max(e_R, e_t) of the hypothesis the model picked per pair, degrees.
      random_maa: [P] expected mAA@10 of a random pick per pair (`expected_random_maa`).
      resamples: bootstrap resamples (pairs drawn with replacement, both methods together).

    Returns:
      {"gain": mean difference, "gain_lo" / "gain_hi": its 95 % percentile interval,
       "p_gain_le_0": share of resamples without a gain}; zeros when P = 0.
    """
    e = np.asarray(chosen_max_err, np.float64).reshape(-1)
    r = np.asarray(random_maa, np.float64).reshape(-1)
    if e.size == 0:
        return {"gain": 0.0, "gain_lo": 0.0, "gain_hi": 0.0, "p_gain_le_0": 1.0}
    e = np.where(np.isfinite(e), e, 180.0)
    diff = (e[:, None] < THRESHOLDS[None, :]).mean(axis=1) - r
    idx = np.random.default_rng(seed).integers(0, e.size, (int(resamples), e.size))
    boot = diff[idx].mean(axis=1)
    return {"gain": float(diff.mean()), "gain_lo": float(np.percentile(boot, 2.5)),
            "gain_hi": float(np.percentile(boot, 97.5)),
            "p_gain_le_0": float(np.mean(boot <= 0))}


def _pick(cost: np.ndarray) -> int:
    cost = np.where(np.isfinite(cost), cost, np.inf)
    return int(np.argmin(cost))


def validate(scorer: Any, entries: Sequence[PoolEntry], loss: str,
             baselines: Sequence[str] = (), progress: bool = False) -> dict[str, Any]:
    """Selection metrics of the model (and optional baselines) on held-out pools.

    Args:
      scorer: an `fsnet_jax.scoring.FSNetScorer` holding the weights to validate.
      entries: validation pairs (pools with err_R / err_t).
      loss: the training loss (decides how outputs rank hypotheses).
      baselines: any of "ransac", "magsac" to also select with them (slower; final report).
      progress: tqdm bar over pairs.

    Returns:
      {"val_maa", "val_maa_R", "val_maa_t", "val_median_R", "val_median_t" (FSNet, all pairs),
       "val_maa_random", "val_maa_oracle", "val_maa_gain" (FSNet minus random, paired over
       pairs) with its bootstrap 95 % interval "val_maa_gain_lo" / "val_maa_gain_hi" and
       "val_p_gain_le_0", "val_pairs", "val_skipped",
       "splits": {method: pose_metrics(...)}} with mAA in [0, 1] and medians in degrees.
    """
    from fsnet_jax.pools import load_pool
    from fsnet_jax.preprocessing import read_image

    scorers = {}
    if "ransac" in baselines:
        from fsnet_jax.selection import ransac_scorer

        scorers["ransac"] = ransac_scorer(1.0)
    if "magsac" in baselines:
        from fsnet_jax.selection import magsac_scorer

        scorers["magsac"] = magsac_scorer(3.0)
    methods = ["fsnet", "random", "oracle", *scorers]
    rng = np.random.default_rng(0)
    chosen: dict[str, list[tuple[float, float]]] = {m: [] for m in methods}
    random_maa, counts, skipped = [], [], 0
    it = entries
    if progress:
        from tqdm import tqdm

        it = tqdm(entries, desc="validation", unit="pair", leave=False)
    for entry in it:
        try:
            pool = load_pool(entry.pool_file)
            err_R = np.asarray(pool["err_R"], np.float64)
            err_t = np.asarray(pool["err_t"], np.float64)
            if len(err_R) == 0:
                raise ValueError("empty pool")
            pred = scorer.score_images(read_image(entry.image0), read_image(entry.image1),
                                       pool["fundamentals"])
        except Exception:  # noqa: BLE001 - a bad pair is counted, never the end of validation
            skipped += 1
            continue
        picks = {"fsnet": _pick(selection_cost(pred, loss)),
                 "random": int(rng.integers(len(err_R))),
                 "oracle": _pick(np.maximum(err_R, err_t))}
        for name, fn in scorers.items():
            picks[name] = _pick(-np.asarray(fn(pool), np.float64))
        for name, i in picks.items():
            chosen[name].append((err_R[i], err_t[i]))
        random_maa.append(expected_random_maa(err_R, err_t))
        counts.append(entry.num_correspondences)
    splits = {}
    for name in methods:
        arr = np.asarray(chosen[name], np.float64).reshape(-1, 2)
        splits[name] = pose_metrics(arr[:, 0], arr[:, 1], counts)
    fs = splits["fsnet"]["all"]
    oracle = np.asarray(chosen["oracle"]).reshape(-1, 2)
    picked = np.asarray(chosen["fsnet"], np.float64).reshape(-1, 2).max(axis=1)
    gain = gain_over_random(picked, np.asarray(random_maa))
    return {
        "val_maa": fs["maa"], "val_maa_R": fs["maa_R"], "val_maa_t": fs["maa_t"],
        "val_median_R": fs["median_R"], "val_median_t": fs["median_t"],
        "val_maa_random": float(np.mean(random_maa)) if random_maa else 0.0,
        "val_maa_oracle": mean_average_accuracy(oracle.max(axis=1)) if len(oracle) else 0.0,
        "val_maa_gain": gain["gain"], "val_maa_gain_lo": gain["gain_lo"],
        "val_maa_gain_hi": gain["gain_hi"], "val_p_gain_le_0": gain["p_gain_le_0"],
        "val_pairs": len(counts), "val_skipped": skipped, "splits": splits,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m fsnet_jax.training.validation --workdir DIR`: selection metrics of a trained
    run's exported model on its validation pools (or others), next to random, oracle, RANSAC and
    MAGSAC++; writes DIR/validation.json and prints it."""
    import argparse
    import json
    from pathlib import Path

    from fsnet_jax.atomic_io import write_json
    from fsnet_jax.checkpoint.io import load_checkpoint
    from fsnet_jax.scoring import FSNetScorer
    from fsnet_jax.training.input_pipeline import list_pools
    from fsnet_jax.training.metrics_log import jsonable

    p = argparse.ArgumentParser(prog="python -m fsnet_jax.training.validation",
                                description=main.__doc__)
    p.add_argument("--workdir", required=True, help="training workdir (holds config.json)")
    p.add_argument("--weights", help="exported model folder (default WORKDIR/model_best)")
    p.add_argument("--pools", nargs="+", help="pool folders (default: the run's val_pools)")
    p.add_argument("--baselines", nargs="*", default=["ransac", "magsac"],
                   choices=["ransac", "magsac"], help="also select with these")
    p.add_argument("--chunk-size", type=int, default=100, help="hypotheses per scoring call")
    args = p.parse_args(argv)
    workdir = Path(args.workdir)
    run = json.loads((workdir / "config.json").read_text())
    config, variables = load_checkpoint(Path(args.weights or workdir / "model_best"))
    entries, _ = list_pools(args.pools or run["data"]["val_pools"], 1,
                            run["data"].get("image_root") or None)
    result = validate(FSNetScorer(config, variables, chunk_size=args.chunk_size), entries,
                      resolve_loss(run), args.baselines, progress=True)
    write_json(workdir / "validation.json", jsonable(result))
    print(json.dumps({m: v["all"] for m, v in result["splits"].items()}, indent=2))
    print(f"FSNet mAA@10 {result['val_maa']:.4f} against random {result['val_maa_random']:.4f}: "
          f"gain {result['val_maa_gain']:+.4f} (95 % bootstrap interval "
          f"[{result['val_maa_gain_lo']:+.4f}, {result['val_maa_gain_hi']:+.4f}]) on "
          f"{result['val_pairs']} pairs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

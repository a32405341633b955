"""How much of the selection signal a scorer could see, and how much a trained model sees.

    python benchmarks/selection_signal.py --pools runs/recipe/data/test_pools/essential \
        [--weights runs/recipe/seed0/model_best] [--limit N] \
        [--out benchmarks/results/selection_signal_<commit>.json]

Per split of the pairs by correspondence count (0-25, 26-100, 100-inf, all), the mAA@10 of
max(e_R, e_t) (degrees) of the hypothesis picked from each pool by
- `oracle`: the smallest true error;
- `re1_oracle`: the smallest RE1, the mean Sampson error of the pair's dense depth-derived
  matches (pixels; the pools' `re1`): the ceiling of a scorer that reads off perfectly whether a
  hypothesis' epipolar lines pass through the true matches, which is what FSNet's epipolar
  attention can observe;
- with `--weights`, `fsnet`: the model's smallest selection cost (max of its predicted errors);
and the mean over pools of the Spearman correlations between RE1 and the true error and, with
`--weights`, between the model's cost and RE1 and between its cost and the true error. A model
whose cost correlates with RE1 only weakly picks at random among a pool's few good hypotheses
(about 1 in 40 of a test pool's hypotheses is within 10 degrees). Pools with fewer than two
hypotheses or no finite RE1 are skipped and counted. Prints a table; writes the JSON to --out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _commit() -> str:
    """HEAD's short hash (results are named by it), "unknown" outside a git checkout."""
    from fsnet_jax.evaluation.tables import git_commit

    return (git_commit(REPO)["commit"] or "unknown")[:7]


def pool_rows(entries, scorer=None, progress: bool = True) -> tuple[list[dict], int]:
    """Per pool: correspondences, the picks' errors (degrees) and the rank correlations
    (`training.report.pool_ranking`)."""
    from tqdm import tqdm

    from fsnet_jax.hypotheses import load_pool
    from fsnet_jax.metrics import spearman
    from fsnet_jax.preprocessing import read_image
    from fsnet_jax.ranking import max_error_cost
    from fsnet_jax.training.report import pool_ranking

    rows, skipped = [], 0
    for entry in tqdm(entries, disable=not progress, desc="pools"):
        pool = load_pool(entry.pool_file)
        re1 = np.asarray(pool.get("re1", []), np.float64)
        if len(re1) < 2 or not np.isfinite(re1).any():
            skipped += 1
            continue
        cost = None
        if scorer is not None:
            pred = scorer.score_images(read_image(entry.image0), read_image(entry.image1),
                                       pool["fundamentals"])
            cost = np.asarray(max_error_cost(pred), np.float64)
        ranking = pool_ranking(pool["err_R"], pool["err_t"], re1, cost)
        err = ranking["max_err"]
        row = {"correspondences": int(entry.num_correspondences), "oracle": float(err.min()),
               "re1_oracle": ranking["re1_pick"],
               "rho_re1_err": spearman(np.where(np.isfinite(re1), re1, 1e12), err)}
        if cost is not None:
            row.update(fsnet=float(err[np.argmin(np.where(np.isfinite(cost), cost, np.inf))]),
                       rho_cost_re1=ranking["rank_corr_re1"], rho_cost_err=ranking["rank_corr"])
        rows.append(row)
    return rows, skipped


def summarise(rows: list[dict]) -> dict[str, dict]:
    """{split: {"pairs", method: mAA@10, rho_*: mean Spearman}} over the pool rows."""
    from fsnet_jax.metrics import correspondence_splits, mean_average_accuracy

    splits = correspondence_splits([r["correspondences"] for r in rows])
    out = {}
    for name, mask in splits.items():
        chosen = [r for r, m in zip(rows, mask, strict=True) if m]
        s = {"pairs": len(chosen)}
        for key in ("oracle", "re1_oracle", "fsnet"):
            if chosen and key in chosen[0]:
                s[key] = mean_average_accuracy(np.array([r[key] for r in chosen]))
        for key in ("rho_re1_err", "rho_cost_re1", "rho_cost_err"):
            if chosen and key in chosen[0]:
                s[key] = float(np.nanmean([r[key] for r in chosen]))
        out[name] = s
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pools", nargs="+", required=True, help="pool folders (with pools.json)")
    p.add_argument("--weights", help="an exported model folder (train.py's model_best)")
    p.add_argument("--limit", type=int, default=0, help="at most this many pools (0: all)")
    p.add_argument("--out", help="result JSON (default benchmarks/results/"
                   "selection_signal_<commit>.json)")
    args = p.parse_args(argv)
    from fsnet_jax.training.input_pipeline import list_pools

    out = Path(args.out or REPO / "benchmarks" / "results"
               / f"selection_signal_{_commit()}.json")
    if out.is_dir() or not out.absolute().parent.is_dir():
        p.error(f"--out {out}: expected a file path in an existing folder")
    if args.limit < 0:
        p.error(f"--limit: expected >= 0, got {args.limit}")
    entries, _ = list_pools(args.pools, 1)
    if args.limit:
        entries = entries[: args.limit]
    scorer = None
    if args.weights:
        from fsnet_jax.checkpoint.io import load_checkpoint
        from fsnet_jax.scoring import FSNetScorer

        config, variables = load_checkpoint(Path(args.weights))
        scorer = FSNetScorer(config, variables, chunk_size=128)
    rows, skipped = pool_rows(entries, scorer, progress=sys.stderr.isatty())
    if not rows:
        p.error(f"--pools {' '.join(args.pools)}: no pool with two or more hypotheses and RE1")
    result = {"benchmark": "selection_signal", "commit": _commit(),
              "date": time.strftime("%Y-%m-%d", time.gmtime()),
              "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
              "command": " ".join(sys.argv), "pools": args.pools, "weights": args.weights,
              "skipped": skipped, "splits": summarise(rows)}
    out.write_text(json.dumps(result, indent=1))
    keys = ["pairs", "oracle", "re1_oracle", "fsnet", "rho_re1_err", "rho_cost_re1",
            "rho_cost_err"]
    print("| split | " + " | ".join(keys) + " |")
    print("|" + " --- |" * (len(keys) + 1))
    for name, s in result["splits"].items():
        cells = [str(s[k]) if k == "pairs" else (f"{s[k]:.3f}" if k in s else "-") for k in keys]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print(f"({skipped} pools skipped: fewer than two hypotheses or no RE1); wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

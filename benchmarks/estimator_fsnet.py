"""FSNet in the estimator's loop, where correspondences are few (issue 10): does a trained
FSNet's view of the images make `fsnet_jax.estimate_relative_pose` more accurate?

The pairs are the HELD-OUT rendered scenes of a `configs/synthetic_cpu.py` run (its
`WORKDIR/data/test_pools/essential`: scenes from other seeds than the training scenes, so the
model never saw them), each with its own SIFT matches (the correspondences the pools were built
from, outliers included; the pools' hypotheses are not used), its intrinsics, its two rendered
images and its true pose. Each pair's matches are subsampled, with a fixed seed per pair and
size, to regimes of --sizes correspondences (a pair with fewer matches than a regime's size is
left out of it and counted); "all" keeps every match. Every method gets identical inputs:

- `magsac`: the estimator alone (MAGSAC++ scoring, IRLS local optimisation, final LM);
- `fsnet_candidate_filter`: its 20 best distinct models rescored by FSNet, the one FSNet prefers
  refined; `fsnet_corresp_filter`: FSNet chooses when the pair has at most 100 correspondences
  (identical to `fsnet_candidate_filter` there), MAGSAC++ otherwise; `fsnet`: FSNet scores up to 500
  sampled hypotheses;
- peers (optional, `pip install -e ".[peers]"`): OpenCV USAC_MAGSAC and poselib, run as in
  `benchmarks/estimator_peers.py`.

The error of a pair is max(e_R, e_t) in degrees (e_t = min(a, 180 - a)); a failure counts as
180 degrees. Reported per regime: AUC@5/10/20, mAA@10, median error, median and 90th-percentile
time per pair, and for each FSNet method a paired bootstrap 95% interval of its AUC@10 minus
magsac's (2000 resamples over the regime's pairs). FSNet's and numba's compilation runs on the
first pair before timing and is reported apart.

    export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
        XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
    python benchmarks/estimator_fsnet.py --pools runs/synthetic_cpu/data/test_pools/essential \
        --weights runs/synthetic_cpu/model_last --out benchmarks/results/estimator_fsnet_COMMIT.json

(3.6 min on one core of this machine for the recipe's 795 test pairs with the three default
methods at sizes 25,50,all, compilation excluded; result and reading: BENCHMARKS.md, "FSNet in
the estimator's loop".)

Use the run's final model (`model_last`): `model_best` is chosen on the validation pairs, so
with `val_pools` (runs without a test split) it would be scored on the pairs that chose it.
`--report-from FILE` rebuilds the tables from an earlier --out (or its `.partial.json`, written
every 10 pairs) without running anything.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from estimator_peers import RUNNERS, _parse_options, pair_error, paired_bootstrap, summarise

from fsnet_jax.data.build_pools import pair_seed
from fsnet_jax.estimation import estimate_relative_pose
from fsnet_jax.estimation.options import option_structs
from fsnet_jax.hypotheses import read_pool_arrays, read_pool_index
from fsnet_jax.preprocessing import read_image

FSNET_METHODS = ("fsnet_candidate_filter", "fsnet_corresp_filter", "fsnet")
POOL_KEYS = ("keypoints0", "keypoints1", "K0", "K1", "T_0to1", "image0", "image1")


def subsample(num_matches: int, size: int | str, seed: int, name: str) -> np.ndarray | None:
    """Indices of the matches a regime keeps: `size` of `num_matches`, drawn without replacement
    with a seed of (seed, pair name, size), sorted; every match for size "all"; None when the
    pair has fewer than `size` matches (it is not in the regime)."""
    if size == "all":
        return np.arange(num_matches)
    if num_matches < int(size):
        return None
    rng = np.random.default_rng(pair_seed(seed, f"{name}/{size}"))
    return np.sort(rng.choice(num_matches, int(size), replace=False))


def load_pair(path: Path) -> dict[str, Any]:
    """A pool's matches (finite rows), intrinsics, true pose and images, as the benchmark's pair
    dict (the keys of `estimator_peers.pair_error`: kpts0/kpts1 [M, 2] px, K0/K1, R, t)."""
    pool = read_pool_arrays(path, POOL_KEYS)
    k0 = np.asarray(pool["keypoints0"], np.float64).reshape(-1, 2)
    k1 = np.asarray(pool["keypoints1"], np.float64).reshape(-1, 2)
    finite = np.all(np.isfinite(k0), axis=1) & np.all(np.isfinite(k1), axis=1)
    T = np.asarray(pool["T_0to1"], np.float64)
    return {"kpts0": k0[finite], "kpts1": k1[finite], "K0": np.asarray(pool["K0"], np.float64),
            "K1": np.asarray(pool["K1"], np.float64), "R": T[:3, :3], "t": T[:3, 3],
            "image0": read_image(str(pool["image0"])), "image1": read_image(str(pool["image1"]))}


def run_method(pair: dict[str, Any], method: str, scorer: Any, seed: int,
               variants: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """One method on one (subsampled) pair: {'error' deg, 'time' s} (+ FSNet's prediction).
    `variants`: {name: estimate_relative_pose options} of the methods 'magsac_<name>'."""
    t = time.perf_counter()
    if method in RUNNERS:
        try:
            out = RUNNERS[method](pair, "E")
        except Exception as err:  # noqa: BLE001 - a peer failing on a pair is its failure
            print(f"{method} failed: {err}", file=sys.stderr)
            out = None
        return {"error": round(pair_error(pair, "E", out), 4),
                "time": round(time.perf_counter() - t, 5)}
    if method.startswith("magsac_"):  # an options variant of the estimator alone
        kw = dict((variants or {})[method[len("magsac_"):]])
        method = "magsac"
    elif method == "magsac":
        kw = {}
    else:
        kw = {"scorer": scorer, "image0": pair["image0"], "image1": pair["image1"]}
    r = estimate_relative_pose(pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"],
                               **option_structs(method=method, seed=seed, **kw))
    dt = time.perf_counter() - t
    rec = {"error": round(pair_error(pair, "E", (r.R, r.t) if r.success else None), 4),
           "time": round(dt, 5), "num_inliers": int(r.num_inliers)}
    if r.fsnet_used:  # FSNet's predicted errors of the model it chose, degrees
        rec["fsnet_pred_e_t"] = round(float(r.fsnet_error_t), 3)
        rec["fsnet_pred_e_R"] = round(float(r.fsnet_error_R), 3)
    return rec


def report(records: list[dict[str, Any]], methods: list[str], sizes: list[str],
           skipped: dict[str, int]) -> dict[str, Any]:
    """Per-regime summaries (`estimator_peers.summarise`) and FSNet-minus-magsac intervals."""
    rng = np.random.default_rng(0)
    out = []
    for size in sizes:
        rs = [r for r in records if r["size"] == size]
        entry: dict[str, Any] = {"size": size, "pairs": len(rs), "skipped": skipped.get(size, 0)}
        if not rs:
            out.append(entry)
            continue
        err = {m: np.array([r[m]["error"] for r in rs]) for m in methods}
        for m in methods:
            entry[m] = summarise(err[m], np.array([r[m]["time"] for r in rs]))
            entry[m]["median_error"] = float(np.median(err[m]))
            if (m in FSNET_METHODS or m.startswith("magsac_")) and "magsac" in methods:
                lo, hi = paired_bootstrap(err[m], err["magsac"], rng)
                entry[m]["vs_magsac"] = {"auc10_diff": entry[m]["auc10"]
                                         - entry["magsac"]["auc10"], "ci95": [lo, hi],
                                         "better": int(np.sum(err[m] < err["magsac"] - 0.1)),
                                         "worse": int(np.sum(err[m] > err["magsac"] + 0.1))}
        out.append(entry)
    return {"methods": methods, "regimes": out}


def markdown(rep: dict[str, Any]) -> str:
    lines = ["| correspondences | pairs | method | AUC@5 | AUC@10 | AUC@20 | mAA@10 | median err "
             "| median ms | p90 ms | AUC@10 - magsac [95% CI] | better / worse than magsac |",
             "|" + " --- |" * 12]
    for e in rep["regimes"]:
        for m in rep["methods"]:
            if m not in e:
                continue
            s = e[m]
            v = s.get("vs_magsac")
            diff = (f"{v['auc10_diff']:+.3f} [{v['ci95'][0]:+.3f}, {v['ci95'][1]:+.3f}]"
                    if v else "")
            bw = f"{v['better']} / {v['worse']}" if v else ""
            lines.append(f"| {e['size']} | {e['pairs']} | {m} | {s['auc5']:.3f} | "
                         f"{s['auc10']:.3f} | {s['auc20']:.3f} | {s['maa10']:.3f} | "
                         f"{s['median_error']:.2f} | {s['median_ms']:.0f} | {s['p90_ms']:.0f} "
                         f"| {diff} | {bw} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pools", help="a folder of essential pools with pools.json (held-out "
                   "scenes: WORKDIR/data/test_pools/essential)")
    p.add_argument("--weights", help="FSNet weights: a checkpoint folder (WORKDIR/model_last) or "
                   "an official .pth")
    p.add_argument("--sizes", default="25,50,100,all", help="comma list of regime sizes "
                   "(correspondences per pair; 'all' = every match)")
    p.add_argument("--methods", default="magsac,fsnet_candidate_filter,fsnet_corresp_filter",
                   help=f"comma list: magsac, {', '.join(FSNET_METHODS)}, and peers "
                   f"{', '.join(RUNNERS)}")
    p.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="also the estimator alone with these estimate_relative_pose options, "
                   "as method magsac_NAME (e.g. 'thr033:threshold_px=0.33'); repeatable")
    p.add_argument("--max-pairs", type=int, help="the first N pairs of the index only")
    # No default here (0, below): --report-from must see whether it was given, to refuse it.
    p.add_argument("--seed", type=int, help="subsampling and estimator seed (default 0)")
    p.add_argument("--out", help="results .json (report and per-pair records)")
    p.add_argument("--report-from", help="rebuild the report from this earlier --out (or its "
                   ".partial.json) and exit")
    args = p.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    variants = {}
    for spec in args.variant:
        name, _, kv = spec.partition(":")
        if not name or not kv:
            p.error(f"--variant: expected NAME:KEY=VALUE,..., got {spec!r}")
        variants[name] = _parse_options(kv)
        methods.append(f"magsac_{name}")
    sizes = [s for s in args.sizes.split(",") if s]
    unknown = [m for m in methods if m not in ("magsac", *FSNET_METHODS, *RUNNERS)
               and not m.startswith("magsac_")]
    if unknown:
        p.error(f"--methods: unknown {unknown}")
    if args.report_from:
        # The report is rebuilt from the file's records alone: what runs the methods is unused.
        unused = [flag for flag, value in (("--out", args.out), ("--pools", args.pools),
                                           ("--weights", args.weights),
                                           ("--max-pairs", args.max_pairs),
                                           ("--seed", args.seed)) if value is not None]
        if unused:
            p.error(f"{' / '.join(unused)}: not used with --report-from (it rebuilds the report "
                    "from the file's records)")
        data = json.loads(Path(args.report_from).read_text())
        print(markdown(report(data["records"], methods, sizes, data.get("skipped", {}))))
        return 0
    if not args.pools:
        p.error("--pools is required")
    if not args.weights and any(m in FSNET_METHODS for m in methods):
        p.error("--weights is required by the FSNet methods")
    if args.seed is None:
        args.seed = 0
    folder = Path(args.pools)
    entries = read_pool_index(folder)  # pools without hypotheses still hold their matches
    if args.max_pairs:
        entries = entries[: args.max_pairs]
    scorer = None
    if args.weights:
        import fsnet_jax

        config, variables = fsnet_jax.load_checkpoint(args.weights)
        scorer = fsnet_jax.FSNetScorer(config, variables)

    records: list[dict[str, Any]] = []
    skipped: dict[str, int] = {}
    compile_s = None
    t_run = time.perf_counter()
    for i, entry in enumerate(entries):
        name = str(Path(entry["file"]).with_suffix(""))  # scene/pair: names repeat per scene
        pair = load_pair(folder / entry["file"])
        if compile_s is None:  # numba's and XLA's first calls, on the first pair, untimed
            t0 = time.perf_counter()
            for m in methods:
                run_method(dict(pair), m, scorer, args.seed, variants)
            if scorer is not None:  # every padded chunk shape the scorer can meet
                chunk = int(scorer.chunk_size)
                for k in sorted({min(1 << j, chunk) for j in range(chunk.bit_length())}):
                    scorer.score_images(pair["image0"], pair["image1"],
                                        np.repeat(np.eye(3)[None], k, axis=0))
            compile_s = time.perf_counter() - t0
            print(f"warm-up (compilation) {compile_s:.1f} s", file=sys.stderr, flush=True)
        for size in sizes:
            idx = subsample(len(pair["kpts0"]), size, args.seed, name)
            if idx is None:
                skipped[size] = skipped.get(size, 0) + 1
                continue
            sub = dict(pair, kpts0=pair["kpts0"][idx], kpts1=pair["kpts1"][idx])
            row = {"pair": name, "size": size, "num_matches": int(len(pair["kpts0"]))}
            for m in methods:
                row[m] = run_method(sub, m, scorer, args.seed, variants)
            records.append(row)
        if args.out and (i + 1) % 10 == 0:
            partial = Path(args.out).with_suffix(".partial.json")
            partial.parent.mkdir(parents=True, exist_ok=True)
            partial.write_text(json.dumps({"skipped": skipped, "records": records}))
        print(f"pair {i + 1}/{len(entries)} {name} ({len(pair['kpts0'])} matches): " + ", ".join(
            f"{r['size']}: " + " ".join(f"{r[m]['error']:.1f}" for m in methods)
            for r in records if r["pair"] == name) + f" [{time.perf_counter() - t_run:.0f} s]",
            file=sys.stderr, flush=True)
    rep = report(records, methods, sizes, skipped)
    rep.update(compile_s=compile_s, pools=str(folder), weights=args.weights, seed=args.seed,
               num_pairs=len(entries))
    print(markdown(rep))
    print(f"\nwarm-up (compilation, excluded): {compile_s:.1f} s")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        # One line per pair and regime: the file stays small enough to keep in the repository.
        Path(args.out).write_text(
            '{"report": ' + json.dumps(rep, indent=1) + ',\n"skipped": ' + json.dumps(skipped)
            + ',\n"records": [\n' + ",\n".join(json.dumps(r) for r in records) + "\n]}\n")
        Path(args.out).with_suffix(".partial.json").unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Our two-view estimator against the field's: OpenCV USAC_MAGSAC, poselib, pycolmap, pymagsac.

Every method gets identical inputs: synthetic correspondences from
`fsnet_jax.data.synthetic_matches` (random scenes seen by two cameras, 1 px Gaussian noise,
uniform outliers), regimes of --sizes correspondences x --outliers outlier shares, --cases pairs
each; with --f-cases > 0 an uncalibrated variant (two different unknown focal lengths) runs every
method's fundamental-matrix estimator too. The error of a pair is max(e_R, e_t) in degrees
(e_t = min(a, 180 - a)); a failure counts as 180 degrees. Reported per regime and overall:
AUC@5/10/20 (the LoFTR / SuperGlue convention), mAA@10, median and 90th-percentile time per pair,
and a paired bootstrap 95% interval of AUC@10 ours minus the best peer's. Our compilation
(the first call per padded shape) runs on warm-up pairs before timing and is reported apart.

    pip install -e ".[peers]"
    nice -n 5 python benchmarks/estimator_peers.py --cases 10 --f-cases 5 \
        --out benchmarks/results/estimator_peers_COMMIT.json

Peers run with their defaults except the inlier threshold (1 px; pymagsac's sigma 1 px) and
pymagsac's iteration bounds (its default max of 1000 is far below the others'); OpenCV gets
normalised points with the threshold divided by the focal length for E, as its documentation
asks, confidence 0.9999.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from fsnet_jax.data.synthetic_matches import synthetic_pair
from fsnet_jax.estimation import estimate_fundamental, estimate_relative_pose
from fsnet_jax.estimation.options import option_structs
from fsnet_jax.geometry.two_view import (
    normalize_points,
    pose_errors_of_fundamentals,
    rotation_error_deg,
    translation_error_deg,
)
from fsnet_jax.metrics import mean_average_accuracy, pose_auc

WIDTH, HEIGHT = 640, 480
PEERS = ("opencv", "poselib", "pycolmap", "pymagsac")


# ------------------------------------------------------------------------------------------------
# Methods: each returns (R, t) for E pairs or F for uncalibrated ones (None on failure).


def _poselib_camera(poselib, K):
    return poselib.Camera("PINHOLE", [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], WIDTH, HEIGHT)


def run_ours(pair, kind, **options):
    """Our estimate; `options`: the estimator's keywords, its option structs' fields flat."""
    options = option_structs(**options)
    if kind == "E":
        r = estimate_relative_pose(pair["kpts0"], pair["kpts1"], pair["K0"], pair["K1"],
                                   **options)
        return (r.R, r.t) if r.success else None
    r = estimate_fundamental(pair["kpts0"], pair["kpts1"], **options)
    return r.F if r.success else None


def run_opencv(pair, kind):
    import cv2

    if kind == "E":
        x0n = normalize_points(pair["kpts0"], pair["K0"])
        x1n = normalize_points(pair["kpts1"], pair["K1"])
        f = np.mean([pair["K0"][0, 0], pair["K0"][1, 1], pair["K1"][0, 0], pair["K1"][1, 1]])
        E, mask = cv2.findEssentialMat(x0n, x1n, np.eye(3), method=cv2.USAC_MAGSAC, prob=0.9999,
                                       threshold=1.0 / f)
        if E is None or E.shape != (3, 3):
            return None
        _, R, t, _ = cv2.recoverPose(E, x0n, x1n, np.eye(3), mask=mask)
        return R, t.ravel()
    F, _ = cv2.findFundamentalMat(pair["kpts0"], pair["kpts1"], cv2.USAC_MAGSAC, 1.0, 0.9999)
    return F if F is not None and F.shape == (3, 3) else None


def run_poselib(pair, kind):
    import poselib

    opt = {"max_epipolar_error": 1.0}
    if kind == "E":
        pose, _ = poselib.estimate_relative_pose(
            pair["kpts0"], pair["kpts1"], _poselib_camera(poselib, pair["K0"]),
            _poselib_camera(poselib, pair["K1"]), opt, {})
        return pose.R, pose.t
    F, _ = poselib.estimate_fundamental(pair["kpts0"], pair["kpts1"], opt, {})
    return F


def run_pycolmap(pair, kind):
    import pycolmap

    opt = pycolmap.RANSACOptions(max_error=1.0)
    if kind == "E":
        cams = [pycolmap.Camera(model="PINHOLE", width=WIDTH, height=HEIGHT,
                                params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
                for K in (pair["K0"], pair["K1"])]
        out = pycolmap.estimate_essential_matrix(pair["kpts0"], pair["kpts1"], cams[0], cams[1],
                                                 opt)
        if out is None:
            return None
        pose = out["cam2_from_cam1"]
        return pose.rotation.matrix(), np.asarray(pose.translation)
    out = pycolmap.estimate_fundamental_matrix(pair["kpts0"], pair["kpts1"], opt)
    return None if out is None else out["F"]


def run_pymagsac(pair, kind):
    import pymagsac

    corr = np.ascontiguousarray(np.c_[pair["kpts0"], pair["kpts1"]], dtype=np.float64)
    common = dict(probabilities=[], sampler=0, use_magsac_plus_plus=True, sigma_th=1.0,
                  conf=0.9999, min_iters=50, max_iters=10000)
    if kind == "E":
        E, mask = pymagsac.findEssentialMatrix(corr, pair["K0"], pair["K1"], WIDTH, HEIGHT, WIDTH,
                                               HEIGHT, **common)
        if E is None or np.shape(E) != (3, 3) or mask is None or np.sum(mask) < 5:
            return None
        import cv2

        x0n = normalize_points(pair["kpts0"], pair["K0"])
        x1n = normalize_points(pair["kpts1"], pair["K1"])
        m = np.asarray(mask, np.uint8).reshape(-1, 1)
        _, R, t, _ = cv2.recoverPose(np.asarray(E, np.float64), x0n, x1n, np.eye(3), mask=m)
        return R, t.ravel()
    F, mask = pymagsac.findFundamentalMatrix(corr, WIDTH, HEIGHT, WIDTH, HEIGHT, **common)
    return F if F is not None and np.shape(F) == (3, 3) else None


RUNNERS = {"opencv": run_opencv, "poselib": run_poselib, "pycolmap": run_pycolmap,
           "pymagsac": run_pymagsac}


def pair_error(pair, kind, out) -> float:
    if out is None:
        return 180.0
    if kind == "E":
        R, t = out
        t = np.asarray(t, np.float64).ravel()
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or np.linalg.norm(t) == 0:
            return 180.0
        return max(float(rotation_error_deg(np.asarray(R, np.float64), pair["R"])),
                   float(translation_error_deg(t, pair["t"])))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = pair["R"], pair["t"]
    inl = pair["is_inlier"]
    er, et = pose_errors_of_fundamentals(np.asarray(out, np.float64), pair["K0"], pair["K1"],
                                         pair["kpts0"][inl], pair["kpts1"][inl], T)
    return float(max(er[0], et[0]))


# ------------------------------------------------------------------------------------------------


def summarise(errors: np.ndarray, times: np.ndarray) -> dict:
    auc5, auc10, auc20 = (float(a) for a in pose_auc(errors, (5.0, 10.0, 20.0)))
    return {"auc5": auc5, "auc10": auc10, "auc20": auc20,
            "maa10": mean_average_accuracy(errors, 10),
            "median_ms": float(np.median(times) * 1e3),
            "p90_ms": float(np.percentile(times, 90) * 1e3), "pairs": int(len(errors))}


def paired_bootstrap(ours: np.ndarray, peer: np.ndarray, rng, draws: int = 2000):
    """95% interval of AUC@10(ours) - AUC@10(peer) over resampled pairs (same pairs for both)."""
    n = len(ours)
    diffs = np.empty(draws)
    for i in range(draws):
        idx = rng.integers(0, n, n)
        diffs[i] = pose_auc(ours[idx], (10.0,))[0] - pose_auc(peer[idx], (10.0,))[0]
    return float(np.percentile(diffs, 2.5)), float(np.percentile(diffs, 97.5))


def _parse_options(spec: str) -> dict:
    """'a=1,b=x' -> {'a': 1, 'b': 'x'} (ints, then floats, else strings)."""
    out = {}
    for item in filter(None, spec.split(",")):
        key, _, value = item.partition("=")
        for cast in (int, float, str):
            try:
                out[key.strip()] = cast(value)
                break
            except ValueError:
                continue
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="25,60,200,500,2000")
    p.add_argument("--outliers", default="0.2,0.5,0.75")
    p.add_argument("--cases", type=int, default=10, help="E pairs per regime")
    p.add_argument("--f-cases", type=int, default=5, help="F pairs per regime (0: no F variant)")
    p.add_argument("--peers", default=",".join(PEERS))
    p.add_argument("--ours", default="irls", help="comma list of our variants: irls, lo-ransac")
    p.add_argument("--max-iterations", type=int,
                   help="our most minimal samples (default: the estimator's)")
    p.add_argument("--stopping-inliers", choices=("tau", "threshold"),
                   help="our stopping criterion's inlier count (estimate_* stopping_inliers; "
                   "default: the estimator's)")
    p.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                   help="an extra variant of ours, ours_NAME, with these estimate_* keyword "
                   "arguments over the defaults (numbers or strings), e.g. "
                   "'thr:stopping_inliers=threshold,min_iterations=1000'; repeatable")
    p.add_argument("--regimes", default="", help="comma list of KIND:N/OUTLIERS (e.g. "
                   "'E:25/0.5,F:200/0.5'): run only these regimes of the --sizes x --outliers "
                   "grid (default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fsnet-weights", help="also time method fsnet_candidate_filter with these "
                   "FSNet weights on --fsnet-cases pairs per E regime (random images: with "
                   "weights not trained on these scenes the rows measure cost only)")
    p.add_argument("--fsnet-cases", type=int, default=2)
    p.add_argument("--out", help="results .json")
    p.add_argument("--reuse-peers", default="", help="comma list of peers whose per-pair results "
                   "are read from --reuse-from (an earlier --out of the same --seed: the pairs are "
                   "identical) instead of rerun; their times are then from that run")
    p.add_argument("--reuse-from", help="an earlier results .json for --reuse-peers")
    p.add_argument("--first-case", type=int, default=0, help="index of each regime's first pair: "
                   "with --cases N, pairs first..first+N-1 (the same pairs as a run that went "
                   "that far; extends an earlier run with new pairs)")
    p.add_argument("--merge-records", default="", help="comma list of earlier --out files (same "
                   "--seed, other pairs) whose records join this run's in the report; every "
                   "method of this run must be in them")
    args = p.parse_args(argv)
    if args.fsnet_weights:
        return fsnet_cost(args)
    sizes = [int(s) for s in args.sizes.split(",")]
    outliers = [float(s) for s in args.outliers.split(",")]
    peers = [s for s in args.peers.split(",") if s]
    common = {k: v for k, v in (("max_iterations", args.max_iterations),
                                ("stopping_inliers", args.stopping_inliers)) if v is not None}
    ours = {f"ours_{v}": dict(common, local_optimization=v) for v in args.ours.split(",") if v}
    for spec in args.variant:
        name, _, kv = spec.partition(":")
        ours[f"ours_{name}"] = dict(common, **_parse_options(kv))
    methods = list(ours) + peers
    only = _parse_regimes(p, args.regimes)
    reused = [s for s in args.reuse_peers.split(",") if s]
    previous = {}
    if reused:
        if not args.reuse_from:
            p.error("--reuse-peers needs --reuse-from")
        for r in json.loads(Path(args.reuse_from).read_text())["records"]:
            previous[(r["kind"], r["num"], r["outliers"], r["case"])] = r
        missing = [m for m in reused if m not in peers]
        if missing:
            p.error(f"--reuse-peers: {missing} are not in --peers")

    # Compilation: our first call for each padded number of correspondences.
    t0 = time.perf_counter()
    warm = np.random.default_rng(12345)
    for n in sizes:
        for kind in ("E", "F") if args.f_cases else ("E",):
            run_ours(synthetic_pair(warm, n, 0.5, calibrated=kind == "E"), kind,
                     max_iterations=600, min_iterations=50)
    compile_s = time.perf_counter() - t0
    print(f"warm-up (compilation) {compile_s:.1f} s", file=sys.stderr, flush=True)

    records = []
    for kind, cases in (("E", args.cases), ("F", args.f_cases)):
        if cases <= 0:
            continue
        for n in sizes:
            for o in outliers:
                if only and (kind, n, o) not in only:
                    continue
                for c in range(args.first_case, args.first_case + cases):
                    seq = [args.seed, int(kind == "F"), n, int(round(o * 100)), c]
                    pair = synthetic_pair(np.random.default_rng(seq), n, o,
                                          calibrated=kind == "E")
                    row = {"kind": kind, "num": n, "outliers": o, "case": c}
                    for name in methods:
                        t = time.perf_counter()
                        key = (kind, n, o, c)
                        if name in reused:
                            if key not in previous or name not in previous[key]:
                                sys.exit(f"--reuse-from {args.reuse_from}: no {name} record for "
                                         f"{kind} {n}/{o}/{c}")
                            row[name] = previous[key][name]
                            continue
                        if name in ours:
                            out = run_ours(pair, kind, **ours[name])
                        else:
                            try:
                                out = RUNNERS[name](pair, kind)
                            except Exception as err:  # a peer failing on a pair is its failure
                                print(f"{name} failed on {kind} {n}/{o}/{c}: {err}",
                                      file=sys.stderr)
                                out = None
                        dt = time.perf_counter() - t
                        row[name] = {"error": pair_error(pair, kind, out), "time": dt}
                    records.append(row)
                if args.out:  # partial records after every regime: a killed run keeps them
                    partial = Path(args.out).with_suffix(".partial.json")
                    partial.parent.mkdir(parents=True, exist_ok=True)
                    partial.write_text(json.dumps({"records": records}))
                print(f"{kind} {n}/{o:.2f} done: " + ", ".join(
                    f"{m} {np.median([r[m]['error'] for r in records[-cases:]]):.2f}"
                    for m in methods), file=sys.stderr, flush=True)

    records = _merge_records(records, [f for f in args.merge_records.split(",") if f], methods)
    rng = np.random.default_rng(0)
    report = {"compile_s": compile_s, "methods": methods, "regimes": [], "overall": {}}
    for kind in ("E", "F"):
        rows = [r for r in records if r["kind"] == kind]
        if not rows:
            continue
        groups = [((n, o), [r for r in rows if r["num"] == n and r["outliers"] == o])
                  for n in sizes for o in outliers] + [(("all", "all"), rows)]
        groups = [(key, rs) for key, rs in groups if rs]  # regimes left out by --regimes
        for (n, o), rs in groups:
            entry = {"kind": kind, "num": n, "outliers": o}
            for m in methods:
                entry[m] = summarise(np.array([r[m]["error"] for r in rs]),
                                     np.array([r[m]["time"] for r in rs]))
            if peers:
                best = max(peers, key=lambda m: entry[m]["auc10"])
                for m in ours:
                    lo, hi = paired_bootstrap(np.array([r[m]["error"] for r in rs]),
                                              np.array([r[best]["error"] for r in rs]), rng)
                    entry[m]["vs_best_peer"] = {"peer": best,
                                                "auc10_diff": entry[m]["auc10"]
                                                - entry[best]["auc10"], "ci95": [lo, hi]}
            if n == "all":
                report["overall"][kind] = entry
            else:
                report["regimes"].append(entry)
    print(markdown(report))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"report": report, "records": records}, indent=1))
        Path(args.out).with_suffix(".partial.json").unlink(missing_ok=True)  # complete now
    return 0


def _parse_regimes(parser, spec: str) -> set:
    """'E:25/0.5,F:200/0.5' -> {('E', 25, 0.5), ('F', 200, 0.5)} (empty: every regime)."""
    out = set()
    for item in filter(None, (x.strip() for x in spec.split(","))):
        kind, _, rest = item.partition(":")
        n, _, o = rest.partition("/")
        try:
            key = (kind.strip().upper(), int(n), float(o))
        except ValueError:
            parser.error(f"--regimes: expected KIND:N/OUTLIERS like E:25/0.5, got {item!r}")
        if key[0] not in ("E", "F"):
            parser.error(f"--regimes: KIND must be E or F, got {item!r}")
        out.add(key)
    return out


def _merge_records(records: list, files: list[str], methods: list[str]) -> list:
    """This run's records and those of earlier --out files, each pair once."""
    seen = {(r["kind"], r["num"], r["outliers"], r["case"]) for r in records}
    out = list(records)
    for f in files:
        for r in json.loads(Path(f).read_text())["records"]:
            key = (r["kind"], r["num"], r["outliers"], r["case"])
            if key in seen:
                sys.exit(f"--merge-records {f}: pair {key} is in two runs")
            missing = [m for m in methods if m not in r]
            if missing:
                sys.exit(f"--merge-records {f}: no {missing} records for pair {key}")
            seen.add(key)
            out.append({k: r[k] for k in ("kind", "num", "outliers", "case", *methods)})
    return out


def fsnet_cost(args) -> int:
    """Cost of FSNet in the loop: magsac vs fsnet_candidate_filter on the same pairs and images."""
    import cv2

    import fsnet_jax

    config, variables = fsnet_jax.load_checkpoint(args.fsnet_weights)
    scorer = fsnet_jax.FSNetScorer(config, variables)
    rng = np.random.default_rng(args.seed)
    images = [cv2.resize(rng.integers(0, 256, (HEIGHT // 8, WIDTH // 8, 3)).astype(np.uint8),
                         (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC) for _ in range(2)]
    fs = dict(method="fsnet_candidate_filter", scorer=scorer, image0=images[0], image1=images[1])
    t0 = time.perf_counter()
    run_ours(synthetic_pair(rng, 60, 0.5), "E", **fs)
    print(f"FSNet warm-up (compilation) {time.perf_counter() - t0:.1f} s")
    print("| regime | magsac error | fsnet_candidate_filter error | magsac ms "
          "| fsnet_candidate_filter ms |")
    print("| --- | --- | --- | --- | --- |")
    for n in [int(s) for s in args.sizes.split(",")]:
        for o in [float(s) for s in args.outliers.split(",")]:
            for c in range(args.fsnet_cases):
                pair = synthetic_pair(np.random.default_rng([args.seed, 0, n, int(o * 100), c]),
                                      n, o)
                row = []
                for kw in ({}, fs):
                    t = time.perf_counter()
                    out = run_ours(pair, "E", **kw)
                    row.append((pair_error(pair, "E", out), time.perf_counter() - t))
                print(f"| {n}/{int(o * 100)}% #{c} | {row[0][0]:.2f} | {row[1][0]:.2f} | "
                      f"{row[0][1] * 1e3:.0f} | {row[1][1] * 1e3:.0f} |", flush=True)
    return 0


def markdown(report) -> str:
    lines = []
    methods = report["methods"]
    for kind in ("E", "F"):
        entries = [e for e in report["regimes"] if e["kind"] == kind]
        if not entries:
            continue
        entries = entries + [report["overall"][kind]]
        head = [f"{e['num']}/{int(e['outliers'] * 100)}%" if e["num"] != "all" else "all"
                for e in entries]
        lines.append(f"\n{kind}: AUC@10 of max(e_R, e_t) per regime (correspondences/outliers)")
        lines.append("| method | " + " | ".join(head) + " | AUC@5 | AUC@20 | mAA@10 | median ms "
                     "| p90 ms |")
        lines.append("|" + " --- |" * (len(head) + 6))
        for m in methods:
            o = entries[-1][m]
            lines.append(f"| {m} | " + " | ".join(f"{e[m]['auc10']:.3f}" for e in entries)
                         + f" | {o['auc5']:.3f} | {o['auc20']:.3f} | {o['maa10']:.3f} | "
                         f"{o['median_ms']:.0f} | {o['p90_ms']:.0f} |")
        for m in methods:
            if "vs_best_peer" in entries[-1][m]:
                cells = []
                for e in entries:
                    v = e[m]["vs_best_peer"]
                    cells.append(f"{v['auc10_diff']:+.3f} [{v['ci95'][0]:+.2f}, "
                                 f"{v['ci95'][1]:+.2f}] vs {v['peer']}")
                lines.append(f"| {m} - best peer | " + " | ".join(cells) + " |" + " |" * 6)
    lines.append(f"\nour compilation (warm-up, excluded above): {report['compile_s']:.1f} s")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())

"""CPU time per minimal sample of the estimator's batched solvers, against an earlier commit's.

Times `geometry.minimal_solvers.five_point_batch` / `seven_point_batch` of this tree and of the
solvers at --against (`fsnet_jax/estimation/solvers.py` of that commit, read with `git show`,
e.g. def678e: the stacked-LAPACK Groebner / eig solvers; it must import on its own), and poselib's
`essential_matrix_5pt` called once per sample from Python (the peer's solver as we could use it;
the call overhead included), on the same random samples of one 200-correspondence 50 % outlier
pair, in batches of --batch (median over --repeats batches, process CPU time, so that other
processes' load matters less than in wall time).

    nice -n 5 python benchmarks/estimator_solver_speed.py --against def678e
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fsnet_jax.data.synthetic_matches import synthetic_pair
from fsnet_jax.geometry import minimal_solvers as solvers
from fsnet_jax.geometry.two_view import normalize_points


def _module_at(commit: str):
    source = subprocess.run(["git", "show", f"{commit}:fsnet_jax/estimation/solvers.py"],
                            check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "solvers_at_commit.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("solvers_at_commit", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--against", default="def678e", help="git commit of the solvers to compare")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--repeats", type=int, default=10)
    args = p.parse_args(argv)
    old = _module_at(args.against)
    rng = np.random.default_rng(0)
    pair = synthetic_pair(rng, 200, 0.5)
    x0n = normalize_points(pair["kpts0"], pair["K0"])
    x1n = normalize_points(pair["kpts1"], pair["K1"])
    x0h, x1h = np.c_[x0n, np.ones(200)], np.c_[x1n, np.ones(200)]
    solvers.five_point_batch(x0n[None, :5], x1n[None, :5])  # numba: load or compile first
    solvers.seven_point_batch(pair["kpts0"][None, :7], pair["kpts1"][None, :7])
    runs = {"5-point, this tree": lambda i: solvers.five_point_batch(x0n[i[:, :5]], x1n[i[:, :5]]),
            f"5-point, {args.against}": lambda i: old.five_point_batch(x0n[i[:, :5]],
                                                                       x1n[i[:, :5]]),
            "7-point, this tree": lambda i: solvers.seven_point_batch(pair["kpts0"][i],
                                                                      pair["kpts1"][i]),
            f"7-point, {args.against}": lambda i: old.seven_point_batch(pair["kpts0"][i],
                                                                        pair["kpts1"][i])}
    try:
        import poselib

        runs["5-point, poselib.essential_matrix_5pt per call"] = lambda i: [
            poselib.essential_matrix_5pt(list(x0h[j[:5]]), list(x1h[j[:5]])) for j in i]
    except ImportError:
        print("poselib not installed: its row is skipped", file=sys.stderr)
    times = {name: [] for name in runs}
    for _ in range(args.repeats):
        idx = rng.integers(0, 200, (args.batch, 7))
        for name, run in runs.items():
            t = time.process_time()
            run(idx)
            times[name].append((time.process_time() - t) / args.batch * 1e6)
    print("| solver | median us CPU per sample | min |")
    print("| --- | --- | --- |")
    for name, v in times.items():
        print(f"| {name} | {np.median(v):.1f} | {np.min(v):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

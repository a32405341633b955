"""MAGSAC++ scoring speed: 500 hypotheses x 2000 correspondences.

Compares the compiled scorer (`geometry.magsac.magsac_scores`, and `BatchScorer.score` on a
scorer built once), a NumPy/SciPy implementation of the same formula (the exact incomplete gamma
functions per residual), and the whole of OpenCV's `cv2.findFundamentalMat(..., cv2.USAC_MAGSAC)`
(sampling, scoring, local optimisation) on the same matches (`data.synthetic_matches`, 40 %
outliers, 1 px noise). Prints one JSON object; times are medians in milliseconds.

    .venv/bin/python benchmarks/magsac_speed.py [--hypotheses 500] [--matches 2000] [--repeats 20]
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def numpy_magsac(F, x0, x1, tau_max, k=3.64, n=4):
    """The same MAGSAC++ quality in float64 NumPy (SciPy for the incomplete gamma functions)."""
    import scipy.special as sp

    ones = np.ones((len(x0), 1))
    x0h, x1h = np.hstack([x0, ones]), np.hstack([x1, ones])
    l1 = np.einsum("hij,mj->hmi", F, x0h)
    l0 = np.einsum("hji,mj->hmi", F, x1h)
    c = np.sum(l1 * x1h[None], axis=-1)
    den = l1[..., 0] ** 2 + l1[..., 1] ** 2 + l0[..., 0] ** 2 + l0[..., 1] ** 2
    r = np.abs(c) / np.sqrt(den)
    sigma = tau_max / k
    a_lo, a_up = (n + 1) / 2, (n - 1) / 2
    up_k = sp.gammaincc(a_up, k**2 / 2) * sp.gamma(a_up)

    def loss(x):
        u = x**2 / (2 * sigma**2)
        return 2 ** a_lo / sigma * (sigma**2 / 2 * sp.gammainc(a_lo, u) * sp.gamma(a_lo)
                                    + x**2 / 4 * (sp.gammaincc(a_up, u) * sp.gamma(a_up) - up_k))

    inside = r < tau_max
    q = np.where(inside, 1.0 - loss(np.minimum(r, tau_max)) / loss(tau_max), 0.0)
    return q.sum(axis=1)


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hypotheses", type=int, default=500)
    parser.add_argument("--matches", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--tau-max", type=float, default=3.0)
    args = parser.parse_args()

    import cv2
    import numba

    from fsnet_jax.data.synthetic_matches import synthetic_pair
    from fsnet_jax.geometry.magsac import BatchScorer, magsac_scores
    from fsnet_jax.hypotheses import generate_pool

    pair = synthetic_pair(np.random.default_rng(0), args.matches, 0.4, calibrated=False)
    k0, k1 = pair["kpts0"], pair["kpts1"]
    t0 = time.perf_counter()
    pool = generate_pool(k0, k1, kind="fundamental", num=args.hypotheses, seed=0)
    pool_ms = (time.perf_counter() - t0) * 1e3
    F = pool["fundamentals"]

    t0 = time.perf_counter()
    scores = magsac_scores(F, k0, k1, tau_max=args.tau_max)
    first_call_ms = (time.perf_counter() - t0) * 1e3
    magsac_ms = median_ms(lambda: magsac_scores(F, k0, k1, tau_max=args.tau_max), args.repeats)
    scorer = BatchScorer(k0, k1, args.tau_max)
    kernel_ms = median_ms(lambda: scorer.score(F), args.repeats)

    np_scores = numpy_magsac(F, k0, k1, args.tau_max)
    numpy_ms = median_ms(lambda: numpy_magsac(F, k0, k1, args.tau_max), max(3, args.repeats // 4))

    def opencv(max_iters):
        return cv2.findFundamentalMat(
            k0, k1, cv2.USAC_MAGSAC, ransacReprojThreshold=args.tau_max, confidence=0.999,
            maxIters=max_iters,
        )

    opencv(10000)
    cv_ms = median_ms(lambda: opencv(10000), max(3, args.repeats // 4))
    cv_500_ms = median_ms(lambda: opencv(args.hypotheses), max(3, args.repeats // 4))

    result = {
        "benchmark": "magsac_speed",
        "hypotheses": int(len(F)),
        "correspondences": int(len(k0)),
        "tau_max_px": args.tau_max,
        "magsac_ms": round(magsac_ms, 3),
        "magsac_scorer_built_once_ms": round(kernel_ms, 3),
        "magsac_first_call_incl_load_ms": round(first_call_ms, 1),
        "numpy_magsac_ms": round(numpy_ms, 3),
        "opencv_usac_magsac_full_ms": round(cv_ms, 3),
        "opencv_usac_magsac_full_maxiters_500_ms": round(cv_500_ms, 3),
        "pool_generation_ms": round(pool_ms, 1),
        "max_abs_diff_table_vs_exact": float(np.abs(scores - np_scores).max()),
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "numba": numba.__version__,
            "opencv": cv2.__version__,
        },
        "repeats": args.repeats,
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()

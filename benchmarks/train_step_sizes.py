"""Train step time of candidate model sizes for the synthetic recipe, as ratios in one invocation.

    python benchmarks/train_step_sizes.py [--cases 64 96_q3] [--batch 12] [--steps 5]

Each case is one `training.steps.make_train_step` (the paper's soft-L1 plus the
`dual_softmax_matching` term, 4 hypotheses per pair) on random inputs of the case's size, run in
its own process one after the other; it prints one JSON line per case with the compile time and
the best and median of `--steps` timed steps. Only the ratios between cases of one invocation
mean something on a machine whose speed varies. Cases: `config.small_model_config` at 64 px (16 x 16
maps, query step 2, D = 16), 96 px with query step 3 (the recipe: 8 x 8 queries, D = 24) and 96
px with query step 2 (12 x 12 queries).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from fsnet_jax.runtime.worker_pools import run_command

CASES = {
    "64": dict(image_size=64, num_samples=16, sample_spacing=24.0, regressor_dim=64),
    "96_q3": dict(image_size=96, query_step=3, num_samples=24, sample_spacing=16.0,
                  regressor_dim=64),
    "96_q2": dict(image_size=96, num_samples=24, sample_spacing=16.0, regressor_dim=64),
    # 32 x 32 maps, 8 x 8 queries; 32 samples 12 official px apart = 1.5 map px, as at 96 px.
    "128_q4": dict(image_size=128, query_step=4, num_samples=32, sample_spacing=12.0,
                   regressor_dim=64),
}


def _run_case(name: str, batch: int, steps: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    from fsnet_jax.config import small_model_config
    from fsnet_jax.models.fsnet import FSNet
    from fsnet_jax.training.loss_terms import resolve_loss_terms
    from fsnet_jax.training.losses import soft_l1
    from fsnet_jax.training.steps import make_train_step
    from fsnet_jax.training.train_state import create_train_state

    config = small_model_config(**CASES[name])
    model = FSNet.from_config(config, score_maps=False)
    s, k, side = config.image_size, 4, config.image_size // 4
    rng = np.random.default_rng(0)
    fundamentals = rng.normal(size=(batch, k, 3, 3))
    batch_data = {
        "image_a": jnp.asarray(rng.normal(size=(batch, s, s, 3)), jnp.float32),
        "image_b": jnp.asarray(rng.normal(size=(batch, s, s, 3)), jnp.float32),
        "fundamental": jnp.asarray(fundamentals / np.linalg.norm(fundamentals, axis=(2, 3),
                                                                 keepdims=True), jnp.float32),
        "disp_a": jnp.zeros((batch, 2)), "disp_b": jnp.zeros((batch, 2)),
        "scale_a": jnp.full((batch, 2), s / 256), "scale_b": jnp.full((batch, 2), s / 256),
        "err_t": jnp.full((batch, k), 10.0), "err_R": jnp.full((batch, k), 5.0),
        "re1": jnp.zeros((batch, k)),
        "match_ab": jnp.asarray(rng.integers(-1, side * side, (batch, side * side)), jnp.int32),
        "match_ba": jnp.asarray(rng.integers(-1, side * side, (batch, side * side)), jnp.int32),
    }
    terms = resolve_loss_terms({"loss_terms": {"dual_softmax_matching": 1.0}})
    step = jax.jit(make_train_step(model, optax.adam,
                                   lambda p, b: soft_l1(p, b["err_t"], b["err_R"]), terms),
                   donate_argnums=0)
    state = create_train_state(model, optax.adam(1e-3), 0)
    lr = jnp.float32(1e-3)
    start = time.perf_counter()
    state, metrics = step(state, batch_data, lr)
    jax.block_until_ready(metrics)
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        state, metrics = step(state, batch_data, lr)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - start)
    return {"case": name, "batch_pairs": batch, "hypotheses_per_pair": k,
            "compile_s": round(compile_s, 1), "best_step_s": round(min(times), 3),
            "median_step_s": round(float(np.median(times)), 3)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", nargs="+", default=["64", "96_q3"], choices=sorted(CASES))
    p.add_argument("--batch", type=int, default=12, help="pairs per step")
    p.add_argument("--steps", type=int, default=5, help="timed steps after compilation")
    p.add_argument("--case", help=argparse.SUPPRESS)  # one case, in its own process
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(_run_case(args.case, args.batch, args.steps)), flush=True)
        return 0
    for name in args.cases:
        code = run_command([sys.executable, __file__, "--case", name, "--batch",
                            str(args.batch), "--steps", str(args.steps)]).returncode
        if code:
            return code
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

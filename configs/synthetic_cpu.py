"""A small FSNet trained on generated synthetic scenes, on 2 CPU cores.

    python train.py --config configs/synthetic_cpu.py --workdir runs/synthetic_cpu

Expected duration on a 2-core CPU: ~15 minutes to render 440 scenes and build their pools
(cached in WORKDIR/data, done once), then ~35 minutes of training (5000 steps of 16 pairs x 4
hypotheses, 64x64 input, validation every 500 steps included): about 50 minutes in all. The log
reports the held-out mAA@10 of the model's selection next to random and oracle selection from
the same pools; the final validation adds RANSAC and MAGSAC++ and the gain over random with a
bootstrap interval. Measured result: BENCHMARKS.md ("Learning evidence").

A smoke run of the same pipeline (about 3 minutes): add `--config.total_steps=200
--config.data.synthetic.train_scenes=20 --config.data.synthetic.val_scenes=4`.

`configs/synthetic_cpu.py:ablation` is the variant the loss ablation sweep runs (BENCHMARKS.md,
"Loss ablation"): 46 scenes and 100 steps. Measured on 2 cores shared with other jobs (load
average ~25): ~20 min to generate the data, then under 2 hours for 4 losses x 2 seeds (1 h 50
min including a relaunch; start-up and compilation are a large part of it), then 2-9 min per
run to score the held-out pairs:

    python -m fsnet_jax.training.sweep --config configs/synthetic_cpu.py:ablation \
        --workdir runs/loss_ablation --sweep loss=soft_l1,l1,ce,re1 --seeds 0,1 --parallel 4
"""

import ml_collections

from fsnet_jax.training.defaults import base_config


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
    """`arg`: None (the full run) or 'ablation' (the loss ablation's smaller variant)."""
    if arg not in (None, "", "ablation"):
        raise ValueError(f"configs/synthetic_cpu.py: unknown variant {arg!r} (expected "
                         "'ablation' or none)")
    c = base_config()
    c.total_steps = 5000
    c.batch_size = 16
    c.learning_rate = 3e-4
    c.lr_schedule = "cosine"
    c.lr_final_fraction = 0.05
    c.warmup_steps = 100
    c.log_every = 25
    c.checkpoint_every = 500
    c.eval_every = 500
    c.keep_checkpoints = 2

    m = c.model
    m.image_size = 64  # 16x16 feature maps, 8x8 epipolar queries
    m.initial_dim = 16
    m.block_dims = (16, 24, 32, 32)
    m.d_model = 32
    m.num_heads = 4
    m.layer_names = ("self", "cross", "cross-epi")
    m.num_samples = 15
    m.regressor_dim = 64

    d = c.data
    d.workers = 1
    d.hypotheses_per_pair = 4  # each pair encoded once for 4 hypotheses from distinct bins
    d.prefetch = 4
    d.max_val_pairs = 400
    d.val_loss_batches = 4
    d.val_chunk_size = 100
    s = d.synthetic
    s.enabled = True
    s.seed = 0
    s.train_scenes = 400
    s.val_scenes = 40
    s.pairs_per_scene = 5
    s.image_size = (320, 240)  # rendered size (SIFT needs the detail; the network sees 64x64)
    s.overlap_range = (0.35, 0.75)
    s.rotation_range = (5.0, 40.0)
    # Baselines long enough for parallax: with short ones every line through the
    # infinite-homography point passes near the match, and translation errors are invisible.
    s.baseline_range = (0.5, 2.0)  # metres
    s.untextured_prob = 0.2
    s.noise = 2.0
    s.kinds = ("essential",)  # 5-point pools hold far more good hypotheses than 7-point F
    s.num_hypotheses = 128
    s.workers = 2
    if arg == "ablation":
        # Sized for a 2-core machine shared with other jobs (BENCHMARKS.md, "Loss ablation"):
        # a short run at a higher constant rate, validation on 40 pairs for the curves (the
        # sweep's report scores every held-out pair).
        c.total_steps = 100
        c.learning_rate = 1e-3
        c.lr_schedule = "constant"
        c.warmup_steps = 10
        c.log_every = 25
        c.checkpoint_every = 50
        c.eval_every = 50
        c.evals.validation.final_methods = ()  # RANSAC / MAGSAC++ do not depend on the loss
        d.max_val_pairs = 40
        d.val_loss_batches = 1
        # Batches built in the trainer's process: with runs side by side (--parallel) an idle
        # grain worker per run holds ~0.9 GB and imports JAX at start-up for little gain at
        # this batch size (the batches do not depend on the number of workers).
        d.workers = 0
        s.train_scenes = 30
        s.val_scenes = 16
        s.num_hypotheses = 64
    return c

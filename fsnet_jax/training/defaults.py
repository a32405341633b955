"""The training configuration every `configs/*.py` starts from (the paper's settings)."""

from __future__ import annotations

import ml_collections

from fsnet_jax.config import official_model_config
from fsnet_jax.training.bin_sampler import DEFAULT_BIN_EDGES


def base_config() -> ml_collections.ConfigDict:
    """Paper defaults: Adam, lr 1e-4, batch 56 pairs, soft-L1 with t_s = 25, official model."""
    c = ml_collections.ConfigDict()
    c.seed = 0  # model init and training RNG
    c.total_steps = 300_000
    c.batch_size = 56  # pairs per global batch (one hypothesis each), all devices together
    c.learning_rate = 1e-4
    c.lr_schedule = "constant"  # the paper; or 'cosine' (decay to lr * lr_final_fraction)
    c.lr_final_fraction = 0.0
    c.warmup_steps = 0
    c.grad_clip_norm = 0.0  # 0 = no clipping (the paper does not mention any)
    c.adam_b1, c.adam_b2, c.adam_eps = 0.9, 0.999, 1e-8

    c.loss = "soft_l1"  # 'soft_l1' (paper), 'l1', 'ce', 're1'
    c.soft_l1_scale = 25.0  # t_s, degrees
    c.ce_threshold = 10.0  # label: max(e_R, e_t) < this, degrees
    c.ce_weight_power = 2.0  # w in (1 + f)^w
    c.re1_scale = 10.0  # soft clamp of RE1, pixels

    c.log_every = 50
    c.checkpoint_every = 2000
    c.keep_checkpoints = 3
    c.eval_every = 5000
    c.init_from = ""  # '' | official .pth | converted checkpoint dir | earlier training workdir
    c.tensorboard = True
    c.progress = True

    c.model = official_model_config()

    c.data = ml_collections.ConfigDict()
    c.data.seed = 0  # pair order and hypothesis draws
    c.data.train_pools = ()  # pool folders with pools.json (e.g. OUT/fundamental)
    c.data.val_pools = ()
    c.data.image_root = ""  # folder relative image paths in the pools are read from
    c.data.min_hypotheses = 2  # pairs with smaller pools are left out of training
    c.data.bin_edges = DEFAULT_BIN_EDGES  # degrees
    # Hypotheses per pair and step, from distinct error bins; the paper uses 1. With k > 1 each
    # pair is encoded once for k hypotheses, k times the supervision for little more compute.
    c.data.hypotheses_per_pair = 1
    # Share of the drawn training hypotheses replaced by the ground truth perturbed by up to
    # these angles (degrees); 0 = the paper (see fsnet_jax/training/perturbed_hypotheses.py).
    c.data.perturbed_fraction = 0.0
    c.data.perturbed_max_rotation = 15.0
    c.data.perturbed_max_translation = 30.0
    c.data.workers = 4  # input worker processes (0 = in the training process)
    c.data.prefetch = 4  # batches in flight
    c.data.max_val_pairs = 1000  # validation pairs (the first ones of the val pools' indices)
    c.data.val_loss_batches = 4  # batches of held-out examples for the validation loss
    c.data.val_chunk_size = 50  # hypotheses per scoring call in validation
    c.data.synthetic = ml_collections.ConfigDict()
    c.data.synthetic.enabled = False  # generate and cache data in WORKDIR/data if absent

    c.final_baselines = ("ransac", "magsac")  # also reported at the end of training
    return c


def paper_config(task: str, kind: str) -> ml_collections.ConfigDict:
    """One of the paper's models: `task` 'indoor' | 'outdoor', `kind` 'fundamental' |
    'essential' | 'both' (F+E). Pools are expected under data/<task>/{train,val}/<kind>."""
    c = base_config()
    kinds = ("fundamental", "essential") if kind == "both" else (kind,)
    c.data.train_pools = tuple(f"data/{task}/train/{k}" for k in kinds)
    c.data.val_pools = tuple(f"data/{task}/val/{k}" for k in kinds)
    return c

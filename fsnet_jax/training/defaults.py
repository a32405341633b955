"""The training configuration every `configs/*.py` starts from (the paper's settings)."""

from __future__ import annotations

import ml_collections

from fsnet_jax.config import official_model_config
from fsnet_jax.training.bin_sampler import DEFAULT_BIN_EDGES

# Validation's evaluator (`fsnet_jax.training.validation`): methods of `evaluation.methods`.
DEFAULT_VALIDATION_METHODS = ("fsnet", "random", "oracle")
DEFAULT_FINAL_METHODS = ("ransac", "magsac")


def evals_config() -> ml_collections.ConfigDict:
    """The default `config.evals` (big_vision style): {'validation': {methods (every
    validation), final_methods (added at the end of training), refine (False: selection
    alone)}, 'report': {refine}}: the held-out report at the end of training
    (`training.report`) refines every method's pick on its inliers, the paper's protocol
    (False: the picks' own pool errors)."""
    evals = ml_collections.ConfigDict()
    evals.validation = ml_collections.ConfigDict()
    evals.validation.methods = DEFAULT_VALIDATION_METHODS
    evals.validation.final_methods = DEFAULT_FINAL_METHODS
    evals.validation.refine = False
    evals.report = ml_collections.ConfigDict()
    evals.report.refine = True
    return evals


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
    c.weight_decay = 0.0  # decoupled (AdamW), on kernels only; 0 = Adam, the paper
    # Moving average of the parameters, validated and exported instead of them; 0 = none (paper).
    c.ema_decay = 0.0

    # 'soft_l1' (paper), 'l1', 'ce', 're1', or a user loss 'module.path:function'
    # (fsnet_jax/training/losses.py says what it receives).
    c.loss = "soft_l1"
    c.loss_selection = ""  # '' = the loss's own; else a built-in name or 'module.path:function'
    c.loss_params = ml_collections.ConfigDict()  # keyword arguments of a user loss
    # Auxiliary terms added to the loss, name -> weight (fsnet_jax/training/loss_terms.py);
    # none in the paper.
    c.loss_terms = ml_collections.ConfigDict()
    # Steps at the start that train on the loss terms alone (a matching-only warm-up of the
    # extractor; needs a term); 0 = none.
    c.matching_warmup_steps = 0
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
    # CPU only: compile the training and evaluation steps with `xla_options`' fast-compile
    # options (no LLVM optimisation passes, the older loop emitters). The tiny test model's
    # gradient compiled 5x faster (47.5 -> 8.9 CPU s) and ran 3x slower (0.18 -> 0.55 s): for
    # smoke runs and tests of a few steps, not for real training.
    c.cpu_fast_compile = False

    c.model = official_model_config()

    c.data = ml_collections.ConfigDict()
    c.data.seed = 0  # pair order and hypothesis draws
    c.data.train_pools = ()  # pool folders with pools.json (e.g. OUT/fundamental)
    c.data.val_pools = ()
    # Pools of the test split, reported on at the end of training (`training.report`); the
    # validation pools choose checkpoints and thresholds.
    c.data.test_pools = ()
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
    # Probability that a training example's two images are mirrored left to right, its
    # hypotheses with them and its labels kept (fsnet_jax/training/augmentation.py); 0 = the paper.
    c.data.flip_prob = 0.0
    c.data.workers = 4  # input worker processes (0 = in the training process; ~1 core each)
    c.data.prefetch = 4  # batches ahead, spread over the workers (see input_pipeline.BatchIterator)
    c.data.max_val_pairs = 1000  # validation pairs (the first ones of the val pools' indices)
    c.data.val_loss_batches = 4  # batches of held-out examples for the validation loss
    c.data.val_chunk_size = 50  # hypotheses per scoring call in validation
    c.data.synthetic = ml_collections.ConfigDict()
    c.data.synthetic.enabled = False  # generate and cache data in WORKDIR/data if absent
    c.data.synthetic.data_dir = ""  # '' = WORKDIR/data; shared: generated once, same settings
    c.data.synthetic.test_scenes = 0  # scenes of the test split (0 = none)
    c.data.synthetic.inlier_fraction = 0.0  # training pools: share from ground-truth inliers
    # Training pools: pairs with fewer SIFT matches than this are built from matches drawn from
    # their depth maps (`data.build_pools.depth_matches`) instead of being left out for an empty
    # pool; 0 = off. Validation and test pools never.
    c.data.synthetic.depth_matches_below = 0
    c.data.synthetic.depth_matches_num = 30  # matches per such pair
    c.data.synthetic.depth_matches_noise_px = 1.0  # their Gaussian noise, render pixels
    c.data.synthetic.depth_matches_outlier_share = 0.3  # share replaced by uniform outliers

    # The evaluators of validation (big_vision's config.evals; fsnet_jax.training.validation):
    # methods of every validation, those added at the end of training, refinement or not.
    c.evals = evals_config()
    return c


def paper_config(task: str, kind: str) -> ml_collections.ConfigDict:
    """One of the paper's models: `task` 'indoor' | 'outdoor', `kind` 'fundamental' |
    'essential' | 'both' (F+E). Pools are expected under data/<task>/{train,val}/<kind>."""
    c = base_config()
    kinds = ("fundamental", "essential") if kind == "both" else (kind,)
    c.data.train_pools = tuple(f"data/{task}/train/{k}" for k in kinds)
    c.data.val_pools = tuple(f"data/{task}/val/{k}" for k in kinds)
    return c

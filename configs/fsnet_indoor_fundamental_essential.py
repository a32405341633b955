"""FSNet (F+E) indoor model: trained on fundamental and essential hypothesis pools together.

    python train.py --config configs/fsnet_indoor_fundamental_essential.py --workdir runs/indoor_FE

The paper's F+E variant (Table 1): the training pairs are the union of the F and E pools of the
ScanNet training split (each pool is one training pair, so every image pair is seen with both
kinds of hypotheses); validation on both. Otherwise the paper's settings (Adam, lr 1e-4, batch 56,
soft-L1 with t_s = 25, D = 45, official architecture). Expected duration: as the single-kind
models (~72 h on 4 V100 GPUs in the paper). For outdoor, override the pool folders:
`--config.data.train_pools='("data/outdoor/train/fundamental","data/outdoor/train/essential")'`.
"""

import ml_collections

from fsnet_jax.training.defaults import paper_config


def get_config() -> ml_collections.ConfigDict:
    return paper_config("indoor", "both")

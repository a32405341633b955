"""FSNet outdoor (MegaDepth) model for fundamental matrices, as in the paper.

    python train.py --config configs/fsnet_outdoor_fundamental.py --workdir runs/outdoor_F \
        --config.data.train_pools=data/outdoor/train/fundamental \
        --config.data.val_pools=data/outdoor/val/fundamental

Adam, lr 1e-4, batch 56 pairs, soft-L1 (t_s = 25), D = 45, official architecture, 300k steps.
Expected duration: the paper reports ~72 h on 4 V100 GPUs; plan several days on one GPU.
Pools: `fsnet-jax build-pools --dataset megadepth --kind fundamental --add-gt ...` on the LoFTR
training split (pairs with 10-40 % overlap, 500 hypotheses each).
"""

import ml_collections

from fsnet_jax.training.defaults import paper_config


def get_config() -> ml_collections.ConfigDict:
    return paper_config("outdoor", "fundamental")

"""FSNet indoor (ScanNet) model for essential matrices, as in the paper.

    python train.py --config configs/fsnet_indoor_essential.py --workdir runs/indoor_E \
        --config.data.train_pools=data/indoor/train/essential \
        --config.data.val_pools=data/indoor/val/essential

Adam, lr 1e-4, batch 56 pairs, soft-L1 (t_s = 25), D = 45, official architecture, 300k steps.
Expected duration: the paper reports ~72 h on 4 V100 GPUs; plan several days on one GPU.
Pools: `fsnet-jax build-pools --dataset scannet --kind essential --add-gt ...` on the LoFTR
training split (pairs with 10-40 % overlap, 500 hypotheses each).
FSNet scores E hypotheses through their fundamental matrices (pools store both).
"""

import ml_collections

from fsnet_jax.training.defaults import paper_config


def get_config() -> ml_collections.ConfigDict:
    return paper_config("indoor", "essential")

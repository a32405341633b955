"""FSNet as in the paper, one config for every variant: `TASK,KIND`.

    python train.py --config configs/fsnet_paper.py:indoor,fundamental --workdir runs/indoor_F

TASK: `indoor` (ScanNet) | `outdoor` (MegaDepth). KIND: `fundamental` (F pools), `essential`
(E pools; FSNet scores E through its fundamental matrix, pools store both) or
`fundamental_essential` (the paper's F+E variant of Table 1: the union of the F and E pools, each
pool one training pair, validation on both). Pools are read from data/TASK/{train,val}/<kind>
(`fsnet-jax build-pools --dataset scannet|megadepth --kind fundamental|essential|both --add-gt`
on the LoFTR training split: pairs with 10-40 % overlap, 500 hypotheses each); override with
`--config.data.train_pools=... --config.data.val_pools=...`.

Adam, lr 1e-4, batch 56 pairs, soft-L1 (t_s = 25), D = 45, official architecture, 300k steps.
Expected duration: the paper reports ~72 h on 4 V100 GPUs; plan several days on one GPU.
"""

import ml_collections

from fsnet_jax.training.defaults import paper_config

TASKS = ("indoor", "outdoor")
# The variant names of the argument -> the pool kinds of `paper_config`.
KINDS = {"fundamental": "fundamental", "essential": "essential",
         "fundamental_essential": "both"}


def get_config(arg: str = "indoor,fundamental") -> ml_collections.ConfigDict:
    """The paper's config for `arg` = "TASK,KIND" (see the module docstring)."""
    parts = [p.strip() for p in (arg or "").split(",")]
    if len(parts) != 2 or parts[0] not in TASKS or parts[1] not in KINDS:
        raise ValueError(f"configs/fsnet_paper.py: expected TASK,KIND with TASK in {TASKS} and "
                         f"KIND in {tuple(KINDS)}, got {arg!r}")
    return paper_config(parts[0], KINDS[parts[1]])

"""fsnet-jax: FSNet (Two-view Geometry Scoring Without Correspondences, CVPR 2023) in JAX/Flax.

    config, variables = fsnet_jax.load_checkpoint("indoor_fundamentals.pth")
    scorer = fsnet_jax.FSNetScorer(config, variables)
    errors = scorer.score_images(image0, image1, fundamentals)  # [N, 2] (e_t, e_R) degrees
    best = scorer.best(errors)
    pose = fsnet_jax.estimate_relative_pose(kpts0, kpts1, K0, K1)  # a TwoViewEstimate

The public names are imported lazily, so that importing a submodule (a data worker, the CLI's
`--help`) does not pay for JAX.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "BestHypothesis": "fsnet_jax.ranking",
    "FSNetScorer": "fsnet_jax.scoring",
    "load_checkpoint": "fsnet_jax.checkpoint.io",
    "save_checkpoint": "fsnet_jax.checkpoint.io",
    "TwoViewEstimate": "fsnet_jax.estimation",
    "RansacOptions": "fsnet_jax.estimation",
    "RefineOptions": "fsnet_jax.estimation",
    "FSNetOptions": "fsnet_jax.estimation",
    "estimate_fundamental": "fsnet_jax.estimation",
    "estimate_relative_pose": "fsnet_jax.estimation",
    "official_model_config": "fsnet_jax.config",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'fsnet_jax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)

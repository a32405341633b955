"""fsnet-jax: FSNet (Two-view Geometry Scoring Without Correspondences, CVPR 2023) in JAX/Flax.

    config, variables = fsnet_jax.load_checkpoint("indoor_fundamentals.pth")
    scorer = fsnet_jax.FSNetScorer(config, variables)
    errors = scorer.score_images(image_a, image_b, fundamentals)  # [N, 2] (e_t, e_R) degrees
    best = scorer.best(errors)
"""

from fsnet_jax.checkpoint.io import load_checkpoint, save_checkpoint
from fsnet_jax.config import official_model_config
from fsnet_jax.scoring import BestHypothesis, FSNetScorer

__all__ = [
    "BestHypothesis",
    "FSNetScorer",
    "load_checkpoint",
    "official_model_config",
    "save_checkpoint",
]
__version__ = "0.1.0"

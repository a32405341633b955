"""User-defined losses for the registry tests (imported by path, as a researcher's would be)."""

import jax.numpy as jnp
import numpy as np


def pose_l2(pred, batch, weight=1.0):
    """Squared error on both pose errors: [B, 2] prediction (e_t, e_R), degrees -> [B]."""
    return weight * ((pred[:, 0] - batch["err_t"]) ** 2 + (pred[:, 1] - batch["err_R"]) ** 2)


def first_hypothesis_cost(pred):
    """Always prefers the pool's first hypothesis (in the test pools, the ground truth)."""
    return np.arange(len(pred), dtype=np.float64)


def wrong_shape(pred, batch):
    return jnp.zeros((pred.shape[0], 2))


def raises(pred, batch):
    raise RuntimeError("boom")


NOT_A_FUNCTION = 3

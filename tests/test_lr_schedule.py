"""The learning-rate schedules of `train_state.learning_rate_schedule`, by hand."""

import ml_collections
import numpy as np
import pytest

from fsnet_jax.training.train_state import learning_rate_schedule


def _config(**kw) -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict(dict(learning_rate=1e-3, total_steps=110, warmup_steps=0,
                                       lr_schedule="constant", lr_final_fraction=0.0))
    c.update(kw)
    return c


def test_constant_is_the_paper_default():
    lr = learning_rate_schedule(_config())
    assert [float(lr(s)) for s in (0, 50, 10_000)] == pytest.approx([1e-3] * 3)


def test_warmup_then_cosine_by_hand():
    lr = learning_rate_schedule(_config(lr_schedule="cosine", warmup_steps=10,
                                        lr_final_fraction=0.1))
    # Linear warm-up over 10 steps, then cosine over the remaining 100 from 1e-3 to 1e-4.
    assert float(lr(0)) == pytest.approx(0.0)
    assert float(lr(5)) == pytest.approx(5e-4)
    assert float(lr(10)) == pytest.approx(1e-3)
    half = 1e-4 + 0.5 * (1e-3 - 1e-4) * (1 + np.cos(np.pi * 0.5))
    assert float(lr(60)) == pytest.approx(half, rel=1e-5)
    assert float(lr(110)) == pytest.approx(1e-4, rel=1e-5)
    assert float(lr(500)) == pytest.approx(1e-4, rel=1e-5)


def test_unknown_schedule_is_named():
    with pytest.raises(ValueError, match="config.lr_schedule"):
        learning_rate_schedule(_config(lr_schedule="step"))

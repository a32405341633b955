"""The learning-rate schedules of `train_state.learning_rate_schedule`, by hand, the optimizer
with its learning rate as a runtime argument, and the moving average of the parameters."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from fsnet_jax.models.fsnet import FSNet
from fsnet_jax.training.train_state import (
    TrainState,
    create_train_state,
    ema_update,
    learning_rate_schedule,
    make_optimizer,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fsnet_testing import tiny_config  # noqa: E402


def _config(**kw) -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict(dict(learning_rate=1e-3, total_steps=110, warmup_steps=0,
                                       lr_schedule="constant", lr_final_fraction=0.0,
                                       grad_clip_norm=0.0, adam_b1=0.9, adam_b2=0.999,
                                       adam_eps=1e-8))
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


@pytest.mark.parametrize("schedule", [dict(), dict(lr_schedule="cosine", warmup_steps=3,
                                                    lr_final_fraction=0.1, total_steps=8)])
def test_learning_rate_as_an_argument_equals_the_constant_and_is_applied(schedule):
    """The train step takes the learning rate as an argument (one program for every rate):
    its updates are those of the optimizer with the rate as a constant (to float32 rounding:
    one side is jitted, the other op by op), and another rate through the same compiled
    function scales them by the ratio (Adam's update is linear in the rate)."""
    config = _config(**schedule)
    params = {"w": jnp.linspace(-1.0, 1.0, 12).reshape(3, 4), "b": jnp.ones(4)}
    grads = [jax.tree.map(lambda x, i=i: jnp.sin(x * (i + 1.0)) + 0.1 * i, params)
             for i in range(8)]

    @jax.jit
    def run(lr):  # the runtime rate, traced
        tx = make_optimizer(config, lr)
        state, out = tx.init(params), []
        for g in grads:
            updates, state = tx.update(g, state, params)
            out.append(updates)
        return out

    tx, constant = make_optimizer(config), []
    state = tx.init(params)
    for g in grads:
        updates, state = tx.update(g, state, params)
        constant.append(updates)
    assert jax.tree.structure(tx.init(params)) == jax.tree.structure(
        make_optimizer(config, jnp.float32(0.5)).init(params))  # checkpoints stay compatible
    for got, want in zip(run(jnp.float32(1e-3)), constant, strict=True):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=0)
    for got, want in zip(run(jnp.float32(4e-3)), constant, strict=True):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(np.asarray(a), 4 * np.asarray(b), rtol=1e-5, atol=0)


def test_weight_decay_shrinks_kernels_only_by_hand():
    """With zero gradients Adam's update is 0, so one AdamW step is the decay alone:
    -lr * weight_decay * w on the kernel, nothing on the bias."""
    params = {"kernel": jnp.linspace(-1.0, 1.0, 12).reshape(3, 4), "bias": jnp.ones(4)}
    zeros = jax.tree.map(jnp.zeros_like, params)
    tx = make_optimizer(_config(weight_decay=0.1, grad_clip_norm=1.0))
    updates, _ = tx.update(zeros, tx.init(params), params)
    np.testing.assert_allclose(np.asarray(updates["kernel"]),
                               -1e-3 * 0.1 * np.asarray(params["kernel"]), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(updates["bias"]), 0.0)


def test_no_weight_decay_keeps_the_adam_state():
    """weight_decay 0 (or absent, a config from before the option) is plain Adam: the same
    optimizer state, so older checkpoints resume."""
    params = {"kernel": jnp.ones((2, 3)), "bias": jnp.ones(3)}
    old = _config()
    structure = jax.tree.structure(make_optimizer(old).init(params))
    assert jax.tree.structure(make_optimizer(_config(weight_decay=0.0)).init(params)) == structure
    assert jax.tree.structure(make_optimizer(_config(weight_decay=0.1)).init(params)) != structure
    with pytest.raises(ValueError, match="config.weight_decay"):
        make_optimizer(_config(weight_decay=-1.0))


def test_moving_average_by_hand():
    """ema_update: d * ema + (1 - d) * params with d = min(decay, (1 + t) / (10 + t)): 0.1 at
    the first step (the average leaves the initialisation at once), `decay` once the ramp
    passes it (t >= 89 for 0.9)."""
    ema, params = {"w": jnp.full((2, 2), 4.0)}, {"w": jnp.full((2, 2), 2.0)}
    np.testing.assert_allclose(ema_update(ema, params, jnp.int32(0), 0.9)["w"],
                               0.1 * 4.0 + 0.9 * 2.0, rtol=1e-6)
    np.testing.assert_allclose(ema_update(ema, params, jnp.int32(10), 0.9)["w"],
                               11 / 20 * 4.0 + 9 / 20 * 2.0, rtol=1e-6)
    np.testing.assert_allclose(ema_update(ema, params, jnp.int32(500), 0.9)["w"],
                               0.9 * 4.0 + 0.1 * 2.0, rtol=1e-6)


def test_state_evaluates_its_moving_average_and_holds_no_leaf_without_one():
    """`TrainState.variables()` (what validation and the exports read) is the moving average
    when the state keeps one; without one the state has the leaves it had before the option,
    so earlier checkpoints restore into it."""
    model = FSNet.from_config(tiny_config(), score_maps=False)
    tx = make_optimizer(_config())
    plain = create_train_state(model, tx, seed=0)
    assert plain.ema_params is None
    fields = ("step", "params", "batch_stats", "opt_state", "rng")
    assert len(jax.tree.leaves(plain)) == len(jax.tree.leaves([getattr(plain, f)
                                                               for f in fields]))
    assert plain.variables()["params"] is plain.params
    averaged = create_train_state(model, tx, seed=0, ema=True)
    for a, b in zip(jax.tree.leaves(averaged.ema_params), jax.tree.leaves(plain.params),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    moved = averaged.replace(ema_params=jax.tree.map(lambda x: x + 1.0, averaged.ema_params))
    assert isinstance(moved, TrainState)
    for a, b in zip(jax.tree.leaves(moved.variables()["params"]),
                    jax.tree.leaves(averaged.params), strict=True):
        np.testing.assert_allclose(a, b + 1.0)

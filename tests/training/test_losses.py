"""Every loss on values computed by hand, and the per-loss selection cost."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from fsnet_jax import ranking
from fsnet_jax.training import losses


def test_soft_l1_by_hand():
    pred = jnp.array([[25.0, 0.0], [10.0, 50.0]])
    err_t = jnp.array([0.0, 10.0])
    err_R = jnp.array([25.0, 0.0])
    # Pair 0: |tanh(0) - tanh(25/25)| + |tanh(25/25) - tanh(0)| = 2 tanh(1).
    # Pair 1: exact translation, |tanh(0) - tanh(50/25)| = tanh(2).
    np.testing.assert_allclose(losses.soft_l1(pred, err_t, err_R),
                               [2 * math.tanh(1.0), math.tanh(2.0)], rtol=1e-6)
    # Soft clamp: predicting 170 instead of 180 costs little, 10 instead of 20 a lot.
    far = losses.soft_l1(jnp.array([[170.0, 0.0]]), jnp.array([180.0]), jnp.array([0.0]))
    near = losses.soft_l1(jnp.array([[10.0, 0.0]]), jnp.array([20.0]), jnp.array([0.0]))
    assert float(far[0]) < 1e-4 < float(near[0])


def test_l1_by_hand():
    np.testing.assert_allclose(
        losses.l1(jnp.array([[3.0, 4.0]]), jnp.array([1.0]), jnp.array([10.0])), [8.0])


def test_ce_by_hand():
    # Logit 0 -> f = 0.5, weight 1.5^2 = 2.25, nll = log 2 for either label.
    # Logit log 3 -> f = 0.75, weight 1.75^2 = 3.0625; nll = -log 0.75 (y=1), -log 0.25 (y=0).
    z = jnp.array([[0.0, 99.0], [0.0, 99.0], [math.log(3.0), 0.0], [math.log(3.0), 0.0]])
    err_t = jnp.array([5.0, 12.0, 9.9, 10.0])  # labels: 1, 0, 1, 0 (10 is not < 10)
    err_R = jnp.array([5.0, 3.0, 0.0, 0.0])
    expected = [2.25 * math.log(2), 2.25 * math.log(2), 3.0625 * -math.log(0.75),
                3.0625 * -math.log(0.25)]
    np.testing.assert_allclose(losses.ce(z, err_t, err_R), expected, rtol=1e-6)
    # Extreme logits stay finite (log-sigmoid, not log of a rounded probability).
    big = losses.ce(jnp.array([[200.0, 0.0]]), jnp.array([50.0]), jnp.array([0.0]))
    assert np.isfinite(big).all() and float(big[0]) == pytest.approx(4 * 200.0, rel=1e-4)


def test_re1_by_hand():
    out = losses.re1(jnp.array([[10.0, 123.0], [2.0, 0.0]]), jnp.array([0.0, 2.0]), scale=10.0)
    np.testing.assert_allclose(out, [math.tanh(1.0), 0.0], atol=1e-7)


def test_make_loss_dispatch_and_errors():
    cfg = {"loss": "soft_l1", "soft_l1_scale": 25.0, "ce_threshold": 10.0,
           "ce_weight_power": 2.0, "re1_scale": 10.0}
    batch = {"err_t": jnp.array([0.0]), "err_R": jnp.array([25.0]), "re1": jnp.array([0.0])}
    pred = jnp.array([[25.0, 0.0]])
    assert float(losses.make_loss(cfg)(pred, batch)[0]) == pytest.approx(2 * math.tanh(1.0))
    assert float(losses.make_loss({**cfg, "loss": "l1"})(pred, batch)[0]) == pytest.approx(50.0)
    assert float(losses.make_loss({**cfg, "loss": "re1"})(pred, batch)[0]) == pytest.approx(
        math.tanh(2.5))
    with pytest.raises(ValueError, match="config.loss"):
        losses.make_loss({**cfg, "loss": "l2"})


# ----------------------------------------------------------------------------------------------
# The registry: user losses by import path.

_BASE = {"loss": "soft_l1", "soft_l1_scale": 25.0, "ce_threshold": 10.0, "ce_weight_power": 2.0,
         "re1_scale": 10.0, "loss_selection": "", "loss_params": {}}


def test_user_loss_by_import_path_with_params_and_selection():
    spec = losses.resolve_loss({**_BASE, "loss": "user_losses:pose_l2",
                                "loss_params": {"weight": 0.5},
                                "loss_selection": "user_losses:first_hypothesis_cost"})
    batch = {"err_t": jnp.array([1.0]), "err_R": jnp.array([2.0]), "re1": jnp.array([0.0])}
    np.testing.assert_allclose(spec.fn(jnp.array([[4.0, 6.0]]), batch), [0.5 * (9 + 16)])
    assert spec.selection_name == "user_losses:first_hypothesis_cost"
    np.testing.assert_array_equal(ranking.selection_cost(np.ones((3, 2)), spec), [0, 1, 2])
    # Default selection of a user loss: the smallest max of the two outputs.
    default = losses.resolve_loss({**_BASE, "loss": "user_losses:pose_l2"})
    np.testing.assert_array_equal(ranking.selection_cost(np.array([[1.0, 5.0], [3.0, 2.0]]),
                                                        default), [5.0, 3.0])
    # A built-in selection by name, for a user loss trained like CE.
    ce_sel = losses.resolve_loss({**_BASE, "loss": "user_losses:pose_l2", "loss_selection": "ce"})
    np.testing.assert_array_equal(ranking.selection_cost(np.array([[2.0, 0.0]]), ce_sel), [-2.0])


@pytest.mark.parametrize("key,path,message", [
    ("loss", "no_such_module_xyz:fn", "config.loss: cannot import module 'no_such_module_xyz'"),
    ("loss", "user_losses:missing", "config.loss: module 'user_losses' has no attribute"),
    ("loss", "user_losses:NOT_A_FUNCTION", "is a int, not a function"),
    ("loss", "user_losses:wrong_shape", r"returns shape \(3, 2\) on a dummy batch"),
    ("loss", "user_losses:raises", "'user_losses:raises' fails on a dummy batch.*boom"),
    ("loss", "l2", "neither a built-in loss"),
    ("loss_selection", "user_losses:nope", "config.loss_selection: module 'user_losses' has no"),
    ("loss_params", {"weight": 2.0}, "config.loss_params"),
])
def test_bad_loss_config_is_a_named_input_error(key, path, message):
    from fsnet_jax.errors import InputError

    with pytest.raises(InputError, match=message):
        losses.resolve_loss({**_BASE, key: path})


def test_user_loss_trains_and_its_selection_is_used(tmp_path):
    """A user loss by import path trains a few steps through `train`; validation ranks the
    hypotheses with the user's selection cost (always the first = the exact one here, so the
    held-out mAA@10 is exactly 1, which a random-weight model's own ranking would not give)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_trainer import make_pools, train_config

    from fsnet_jax.training.metrics_log import read_metrics
    from fsnet_jax.training.trainer import train

    pools = make_pools(tmp_path / "pools", num_pairs=4, hypotheses=6)
    config = train_config(pools, total_steps=3, eval_every=3, loss="user_losses:pose_l2",
                          loss_selection="user_losses:first_hypothesis_cost",
                          **{"data.val_pools": (str(pools),)})
    config.loss_params = {"weight": 1e-3}
    summary = train(config, tmp_path / "run")
    assert summary["step"] == 3
    rows = read_metrics(tmp_path / "run")
    train_losses = [r["loss"] for r in rows if "loss" in r]
    assert len(train_losses) == 3 and np.isfinite(train_losses).all()
    assert summary["final_validation"]["val_maa"] == pytest.approx(1.0)
    assert summary["final_validation"]["val_maa_random"] < 0.9


def test_bad_loss_path_fails_before_any_data_is_generated(tmp_path):
    from fsnet_jax.errors import InputError
    from fsnet_jax.training.defaults import base_config
    from fsnet_jax.training.trainer import train

    config = base_config()
    config.loss = "no_such_module_xyz.losses:pose_l2"
    config.data.synthetic.enabled = True  # would render scenes into WORKDIR/data
    with pytest.raises(InputError, match="config.loss: cannot import module "
                                         "'no_such_module_xyz.losses'"):
        train(config, tmp_path / "run")
    assert not (tmp_path / "run" / "data").exists()

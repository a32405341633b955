"""Pure training and evaluation steps (jit them with the shardings of `trainer`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import optax

from fsnet_jax.models.fsnet import FSNet, Geometry
from fsnet_jax.training.loss_terms import LossTerm, needs_attention, total_terms
from fsnet_jax.training.train_state import TrainState, ema_update

Batch = Mapping[str, jnp.ndarray]
LossFn = Callable[[jnp.ndarray, Batch], jnp.ndarray]


HYPOTHESIS_KEYS = ("fundamental", "err_t", "err_R", "re1")


def flatten_hypotheses(batch: Batch) -> Batch:
    """A batch with k hypotheses per pair ([B, k, 3, 3] fundamentals, [B, k] errors) as B * k
    pair-major examples, the per-pair geometry repeated to match; images stay [B, S, S, 3].
    A batch with one hypothesis per pair is returned as is."""
    if batch["fundamental"].ndim != 4:
        return batch
    k = batch["fundamental"].shape[1]
    out = dict(batch)
    for key in HYPOTHESIS_KEYS:
        if key in batch:
            out[key] = batch[key].reshape((-1, *batch[key].shape[2:]))
    for key in ("disp_a", "scale_a", "disp_b", "scale_b"):
        out[key] = jnp.repeat(batch[key], k, axis=0)
    return out


def batch_geometry(batch: Batch) -> Geometry:
    """The crop/resize geometry of a (flattened) batch: [N, 2] entries."""
    return Geometry(batch["disp_a"], batch["scale_a"], batch["disp_b"], batch["scale_b"])


def make_train_step(model: FSNet,
                    optimizer: Callable[[jnp.ndarray], optax.GradientTransformation],
                    loss_fn: LossFn, loss_terms: tuple[LossTerm, ...] = (),
                    pose_loss_after: int = 0, ema_decay: float = 0.0
                    ) -> Callable[[TrainState, Batch, jnp.ndarray],
                                  tuple[TrainState, dict[str, jnp.ndarray]]]:
    """`train_step(state, batch, learning_rate) -> (state, metrics)`: one Adam step on the
    batch's mean loss.

    `optimizer(learning_rate)` makes the optax transformation (`train_state.make_optimizer`
    with the run's config); `learning_rate` ([] float32, the schedule's peak value) is an
    argument of the step rather than a constant of its program, so that runs differing only in
    the learning rate (a sweep, a rerun with another rate) share one compiled program.

    The batch holds B pairs (`input_pipeline.EXAMPLE_KEYS`, leading axis B) with one or k
    hypotheses each (`flatten_hypotheses`); the loss is the mean over all B * k hypotheses.
    BatchNorm statistics are over the whole (global) batch, so the step does not depend on how
    the batch is split over devices. `loss_terms` (`training.loss_terms`) are added to the
    mean loss with their weights; before step `pose_loss_after` the pose-error loss is left out
    of the objective (a matching-only warm-up of the extractor, `config.matching_warmup_steps`;
    still computed and logged). With `ema_decay` > 0 the state's `ema_params` follow the
    parameters (`train_state.ema_update`; the state must have been made with `ema=True`).
    Metrics: loss (the whole objective), pose_loss (the pose-error loss alone), one entry per
    auxiliary term (`term_<name>`, unweighted), grad_norm (before clipping), pred_t / pred_R
    (batch means, degrees), finite (1.0 when loss and gradients are finite).
    """
    attention = needs_attention(loss_terms)

    def train_step(state: TrainState, batch: Batch, learning_rate: jnp.ndarray):
        tx = optimizer(learning_rate)
        pair_geometry = batch_geometry(batch)  # [B, 2] entries, before the hypotheses repeat them
        batch = flatten_hypotheses(batch)

        def objective(params):
            (pred, pair), updates = model.apply(
                {"params": params, "batch_stats": state.batch_stats},
                batch["image_a"], batch["image_b"], batch["fundamental"], batch_geometry(batch),
                train=True, return_pair=True, mutable=["batch_stats"])
            pred = pred.astype(jnp.float32)
            pose_loss = loss_fn(pred, batch).mean()
            outputs = {"pred": pred, "feat_a": pair.feat_a, "feat_b": pair.feat_b}
            if attention:  # the layer on each pair's ground truth, on the same encoding
                outputs.update(model.apply(
                    {"params": params, "batch_stats": state.batch_stats}, pair,
                    batch["fundamental_gt"], pair_geometry, 0,
                    method=FSNet.epipolar_attention))
            extra, values = total_terms(loss_terms, outputs, batch)
            pose_weight = (state.step >= pose_loss_after).astype(jnp.float32)
            return (pose_weight * pose_loss + extra,
                    (updates["batch_stats"], pred, pose_loss, values))

        (loss, (batch_stats, pred, pose_loss, values)), grads = jax.value_and_grad(
            objective, has_aux=True)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        grad_norm = optax.tree.norm(grads)
        ema_params = state.ema_params
        if ema_decay > 0:
            if ema_params is None:
                raise ValueError("ema_decay > 0 needs a state made with "
                                 "create_train_state(..., ema=True)")
            ema_params = ema_update(ema_params, params, state.step, ema_decay)
        new_state = state.replace(step=state.step + 1, params=params, batch_stats=batch_stats,
                                  opt_state=opt_state, ema_params=ema_params)
        metrics = {"loss": loss, "pose_loss": pose_loss,
                   **{f"term_{name}": v for name, v in values.items()},
                   "grad_norm": grad_norm, "pred_t": pred[:, 0].mean(),
                   "pred_R": pred[:, 1].mean(),
                   "finite": (jnp.isfinite(loss) & jnp.isfinite(grad_norm)).astype(jnp.float32)}
        return new_state, metrics

    return train_step


def make_eval_step(model: FSNet, loss_fn: LossFn
                   ) -> Callable[[TrainState, Batch], dict[str, jnp.ndarray]]:
    """`eval_step(state, batch) -> {'loss': [N], 'pred': [N, 2]}` in inference mode (running
    BatchNorm statistics), on a batch shaped like a training batch (N = B * k hypotheses)."""
    def eval_step(state: TrainState, batch: Batch):
        batch = flatten_hypotheses(batch)
        pred = model.apply(state.variables(), batch["image_a"], batch["image_b"],
                           batch["fundamental"], batch_geometry(batch), train=False)
        pred = pred.astype(jnp.float32)
        return {"loss": loss_fn(pred, batch), "pred": pred}

    return eval_step

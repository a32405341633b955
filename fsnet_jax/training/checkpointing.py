"""Checkpoints of a run: orbax managers for the last k steps and for the best validation score.

Layout under the workdir: `checkpoints/<step>/{state,data}` (the last `keep` steps) and
`best/<step>/{state,data}` (the one with the best validation mAA). `state` is the whole
`TrainState`; `data` is the input pipeline's state (JSON), so a resumed run continues with the
same batches and RNG as an uninterrupted one. Orbax writes each step to a temporary folder and
renames it when complete, so a kill at any moment leaves only whole checkpoints.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from fsnet_jax.training.train_state import TrainState


class Checkpointer:
    """Saves and restores `(TrainState, data state)` under `workdir`.

    Args:
      workdir: the run's folder.
      keep: how many of the latest checkpoints to keep.
      best_metric: the validation metric (higher is better) that picks the best checkpoint.
    """

    def __init__(self, workdir: str | Path, keep: int = 3, best_metric: str = "val_maa"):
        root = Path(workdir).absolute()
        self.best_metric = best_metric
        self.latest = ocp.CheckpointManager(
            root / "checkpoints",
            options=ocp.CheckpointManagerOptions(max_to_keep=max(int(keep), 1), create=True,
                                                 enable_async_checkpointing=False),
            item_names=("state", "data"))
        self.best = ocp.CheckpointManager(
            root / "best",
            options=ocp.CheckpointManagerOptions(
                max_to_keep=1, create=True, enable_async_checkpointing=False,
                best_fn=lambda m: float(m[best_metric]), best_mode="max"),
            item_names=("state", "data"))

    @staticmethod
    def _args(state: TrainState, data_state: dict[str, Any]):
        return ocp.args.Composite(state=ocp.args.StandardSave(state),
                                  data=ocp.args.JsonSave(data_state))

    def save(self, state: TrainState, data_state: dict[str, Any]) -> None:
        """Saves a checkpoint at `state.step` (replacing one of the same step)."""
        step = int(jax.device_get(state.step))
        if step in self.latest.all_steps():
            return
        self.latest.save(step, args=self._args(state, data_state), force=True)
        self.latest.wait_until_finished()

    def save_best(self, state: TrainState, data_state: dict[str, Any], value: float) -> bool:
        """Offers `state` as the best checkpoint with metric `value`; True when it became it."""
        step = int(jax.device_get(state.step))
        previous = self.best_value()
        if previous is not None and not value > previous:
            return False
        if step in self.best.all_steps():
            return False
        self.best.save(step, args=self._args(state, data_state),
                       metrics={self.best_metric: float(value)}, force=True)
        self.best.wait_until_finished()
        return True

    def best_value(self) -> float | None:
        """The metric of the best checkpoint so far, None before the first."""
        step = self.best.best_step()
        if step is None:
            return None
        metrics = self.best.metrics(step)
        return None if metrics is None else float(metrics[self.best_metric])

    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step, None when there is none."""
        return self.latest.latest_step()

    def restore(self, abstract_state: TrainState, step: int | None = None, best: bool = False
                ) -> tuple[TrainState, dict[str, Any]]:
        """Restores (state, data state) at `step` (default: the latest, or the best with
        `best=True`) into the shapes and shardings of `abstract_state`."""
        manager = self.best if best else self.latest
        if step is None:
            step = manager.best_step() if best else manager.latest_step()
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {manager.directory}")
        out = manager.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract_state), data=ocp.args.JsonRestore()))
        return out["state"], dict(out["data"])

    def close(self) -> None:
        """Waits for pending writes and releases the managers."""
        self.latest.close()
        self.best.close()

"""What a run writes about itself: `metrics.jsonl`, TensorBoard event files, a PNG of the curves.

`metrics.jsonl` holds one JSON object per logged step (at least `step`; training records have
`loss`, validation records `val_maa` etc.). It is rewritten atomically on every flush, so a kill
never leaves half a line; when a run resumes from step s, records after s (from steps that will be
repeated) are dropped. TensorBoard files come from `tensorboardX` when it is installed (no
TensorFlow needed); `purge_step` makes TensorBoard discard the events a resumed run repeats.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

from fsnet_jax.atomic_io import atomic_path, json_dumps, json_safe

log = logging.getLogger(__name__)
# The JSON policy of every file the package writes (NaN / inf as null); the name trainer.py uses.
jsonable = json_safe
METRICS_NAME = "metrics.jsonl"
PLOT_NAME = "curves.png"


def read_metrics(workdir: str | Path) -> list[dict[str, Any]]:
    """The records of `workdir/metrics.jsonl` (empty when absent)."""
    path = Path(workdir) / METRICS_NAME
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class MetricsWriter:
    """Appends metric records to the run's logs.

    Args:
      workdir: the run's folder.
      resume_step: records with a larger step are dropped (they will be recomputed).
      tensorboard: also write TensorBoard event files (if tensorboardX is importable).
      enabled: False on non-zero processes of a multi-host run (only process 0 writes).
    """

    def __init__(self, workdir: str | Path, resume_step: int = 0, tensorboard: bool = True,
                 enabled: bool = True):
        self.path = Path(workdir) / METRICS_NAME
        self.enabled = enabled
        self.records = [r for r in read_metrics(workdir) if r.get("step", 0) <= resume_step]
        self._dirty = False
        self.tb = None
        self.tensorboard_backend = None
        if enabled and tensorboard:
            try:
                from tensorboardX import SummaryWriter

                self.tb = SummaryWriter(str(Path(workdir) / "tensorboard"),
                                        purge_step=resume_step + 1 if resume_step else None)
                self.tensorboard_backend = "tensorboardX"
            except ImportError:
                log.warning("tensorboardX is not installed: no TensorBoard event files")
        if enabled:
            self.flush()

    def write(self, step: int, **values: Any) -> None:
        """Adds one record {'step': step, **values} (floats; non-finite ones as null)."""
        record = {"step": int(step), **{k: jsonable(v) for k, v in values.items()}}
        self.records.append(record)
        self._dirty = True
        if self.tb is not None:
            for k, v in values.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self.tb.add_scalar(k, v, int(step))

    def flush(self) -> None:
        """Rewrites metrics.jsonl atomically; flushes TensorBoard."""
        if not self.enabled:
            return
        with atomic_path(self.path) as tmp:
            tmp.write_text("".join(json_dumps(r) + "\n" for r in self.records))
        self._dirty = False
        if self.tb is not None:
            self.tb.flush()

    def close(self) -> None:
        """Flushes and closes the TensorBoard writer."""
        self.flush()
        if self.tb is not None:
            self.tb.close()
            self.tb = None


def plot_curves(workdir: str | Path, out: str | Path | None = None) -> Path | None:
    """Plots training loss and validation mAA@10 / loss from metrics.jsonl to a PNG.

    Returns:
      the PNG path (default `workdir/curves.png`), None when there is nothing to plot.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = read_metrics(workdir)
    train = [(r["step"], r["loss"]) for r in records
             if isinstance(r.get("loss"), (int, float))]
    val = [r for r in records if isinstance(r.get("val_maa"), (int, float))]
    if not train and not val:
        return None
    out = Path(out) if out is not None else Path(workdir) / PLOT_NAME
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    if train:
        axes[0].plot(*zip(*train, strict=True), lw=1, label="train loss")
    val_loss = [(r["step"], r["val_loss"]) for r in val
                if isinstance(r.get("val_loss"), (int, float))]
    if val_loss:
        axes[0].plot(*zip(*val_loss, strict=True), "o-", label="val loss")
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("loss")
    axes[0].legend()
    axes[0].grid(alpha=0.3)
    if val:
        steps = [r["step"] for r in val]
        axes[1].plot(steps, [100 * r["val_maa"] for r in val], "o-", label="FSNet (this model)")
        for key, label in (("val_maa_random", "random"), ("val_maa_oracle", "oracle (best in "
                                                                             "pool)")):
            if all(isinstance(r.get(key), (int, float)) for r in val):
                axes[1].plot(steps, [100 * r[key] for r in val], "--", label=label)
        axes[1].set_ylabel("val mAA@10 (%)")
        axes[1].set_xlabel("step")
        axes[1].legend()
        axes[1].grid(alpha=0.3)
    else:
        axes[1].set_visible(False)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return out

"""One JSON policy for every file the package writes: NaN and inf are null, never "nan"."""

import json
import math

import numpy as np

from fsnet_jax.atomic_io import json_safe, write_json
from fsnet_jax.training.metrics_log import MetricsWriter, jsonable, read_metrics


def test_json_safe_turns_non_finite_into_null_and_numpy_into_python():
    assert json_safe({"a": float("nan"), "b": np.float32(2), "c": [np.inf], "d": np.int64(3),
                      "e": np.array([1.0, np.nan]), "f": np.bool_(True)}) == {
        "a": None, "b": 2.0, "c": [None], "d": 3, "e": [1.0, None], "f": True}
    # The training summary goes through the same function as results.json.
    assert jsonable is json_safe


def test_train_summary_metrics_and_results_write_nan_as_null(tmp_path):
    summary = {"final_loss": float("nan"), "best": {"val_maa": np.float64("inf")}}
    write_json(tmp_path / "train_summary.json", jsonable(summary))
    text = (tmp_path / "train_summary.json").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    assert json.loads(text) == {"final_loss": None, "best": {"val_maa": None}}
    # write_json applies the policy itself, so a caller cannot forget it.
    write_json(tmp_path / "results.json", {"mAA": math.nan})
    assert json.loads((tmp_path / "results.json").read_text()) == {"mAA": None}
    writer = MetricsWriter(tmp_path, tensorboard=False)
    writer.write(1, loss=float("nan"), lr=1e-3)
    writer.flush()
    assert read_metrics(tmp_path) == [{"step": 1, "loss": None, "lr": 1e-3}]

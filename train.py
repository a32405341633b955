"""Train FSNet.

    python train.py --config configs/synthetic_cpu.py --workdir runs/synth [--config.key=value ...]

`--config` is a Python file whose `get_config()` returns an `ml_collections.ConfigDict`; any field
can be overridden on the command line (`--config.batch_size=8 --config.model.dtype=bfloat16`).
Resuming is the default: the same command on the same workdir continues from its newest
checkpoint with the same data order and RNG. See `fsnet_jax.training.trainer` for what is written.
SIGTERM or SIGINT (a preempted job, Ctrl-C) finishes the current step, saves a checkpoint at a
step every process agrees on and exits 0 ("preempted at step N; rerun the same command to
resume"); a second signal stops at once.
Multi-host: set JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID (or
FSNET_DISTRIBUTED=1 where JAX can detect the cluster) and run the same command on every host.
"""

from __future__ import annotations

import json
import logging
import sys

from absl import app, flags
from ml_collections import config_flags

FLAGS = flags.FLAGS
config_flags.DEFINE_config_file("config", None, "training config file (configs/*.py)",
                                lock_config=True)
flags.DEFINE_string("workdir", None, "run folder: checkpoints, logs, metrics.jsonl, exports")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv: list[str]) -> int:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    from absl import logging as absl_logging

    # Orbax logs every save at INFO through absl; keep the console for the progress bar.
    absl_logging.set_verbosity(absl_logging.WARNING)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("fsnet_jax").setLevel(logging.INFO)
    from fsnet_jax.errors import InputError
    from fsnet_jax.runtime.worker_pools import Terminated
    from fsnet_jax.training.trainer import TrainingDiverged, train

    try:
        summary = train(FLAGS.config, FLAGS.workdir)
    except (InputError, ValueError) as err:  # CheckpointError is an InputError
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    except TrainingDiverged as err:
        print(f"train.py: training diverged: {err}", file=sys.stderr)
        return 1
    except (Terminated, KeyboardInterrupt) as err:  # outside the loop, or a second signal
        print(f"train.py: interrupted ({err or 'SIGINT'}); rerun the same command to resume",
              file=sys.stderr)
        return 130
    summary.pop("final_validation", None)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    app.run(main)

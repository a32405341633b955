"""`fsnet-jax train` (and `train.py`): train FSNet from a config file.

    fsnet-jax train --config configs/synthetic_cpu.py --workdir runs/synth [--config.key=value ...]

`--config` is a Python file whose `get_config()` returns an `ml_collections.ConfigDict`; any field
can be overridden on the command line (`--config.batch_size=8 --config.model.dtype=bfloat16`).
Resuming is the default: the same command on the same workdir continues from its newest
checkpoint with the same data order and RNG. See `fsnet_jax.training.trainer` for what is written.
SIGTERM or SIGINT (a preempted job, Ctrl-C) finishes the current step, saves a checkpoint at a
step every process agrees on and exits 0 ("preempted at step N; rerun the same command to
resume"); a second signal stops at once (exit 130).
Multi-host: set JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID (or
FSNET_DISTRIBUTED=1 where JAX can detect the cluster) and run the same command on every host.
Exit status: 0 done (or preempted and saved), 1 training diverged, 2 bad input (config, data,
an unwritable --workdir: checked before anything is built), 130 interrupted.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Sequence

from fsnet_jax.errors import (
    EXIT_BAD_INPUT,
    EXIT_INTERRUPTED,
    EXIT_NO_ANSWER,
    EXIT_OK,
    InputError,
    Terminated,
    describe_os_error,
)

_FLAGS_DEFINED = False


def _flags():
    """absl's flags of this command, defined once per process (absl's registry is global)."""
    global _FLAGS_DEFINED
    from absl import flags
    from ml_collections import config_flags

    if not _FLAGS_DEFINED:
        config_flags.DEFINE_config_file("config", None, "training config file (configs/*.py)",
                                        lock_config=True)
        flags.DEFINE_string("workdir", None,
                            "run folder: checkpoints, logs, metrics.jsonl, exports")
        _FLAGS_DEFINED = True
    return flags.FLAGS


def main(argv: Sequence[str] | None = None, prog: str = "train.py") -> int:
    """Parses `argv` (absl flags), trains, prints the summary; returns the exit code."""
    from absl import flags

    FLAGS = _flags()
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    if any(a in ("-h", "--help", "-help") for a in argv):
        print(__doc__.split("\n\n", 1)[1].replace("fsnet-jax train", prog, 1))
        print(FLAGS.module_help(__name__))
        return EXIT_OK
    try:
        rest = FLAGS([prog, *argv])
        for name in ("config", "workdir"):
            if FLAGS[name].value is None:
                raise flags.Error(f"--{name} is required")
        if len(rest) > 1:
            raise flags.Error(f"unexpected arguments: {rest[1:]}")
    except flags.Error as err:
        print(f"{prog}: error: {err} (see {prog} --help)", file=sys.stderr)
        return EXIT_BAD_INPUT
    from absl import logging as absl_logging

    # Orbax logs every save at INFO through absl; keep the console for the progress bar.
    absl_logging.set_verbosity(absl_logging.WARNING)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("fsnet_jax").setLevel(logging.INFO)
    from fsnet_jax.atomic_io import check_output_dir
    from fsnet_jax.training.trainer import TrainingDiverged, train

    try:
        check_output_dir(FLAGS.workdir, "--workdir")
        summary = train(FLAGS.config, FLAGS.workdir)
    except (InputError, ValueError) as err:  # CheckpointError is an InputError
        print(f"{prog}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:
        print(f"{prog}: error: {describe_os_error(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except TrainingDiverged as err:
        print(f"{prog}: training diverged: {err}", file=sys.stderr)
        return EXIT_NO_ANSWER
    except (Terminated, KeyboardInterrupt) as err:  # outside the loop, or a second signal
        print(f"{prog}: interrupted ({str(err) or 'SIGINT'}); rerun the same command to resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    summary.pop("final_validation", None)
    print(json.dumps(summary, indent=2))
    return EXIT_OK

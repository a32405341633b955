"""Train FSNet: `python train.py --config configs/synthetic_cpu.py --workdir runs/synth`.

The same command as `fsnet-jax train` (see `fsnet_jax/commands/train.py` for the flags, resuming,
preemption and multi-host runs).
"""

import sys

from fsnet_jax.commands.train import main

if __name__ == "__main__":
    sys.exit(main())

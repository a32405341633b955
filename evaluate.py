#!/usr/bin/env python
"""Evaluate hypothesis scoring (RANSAC, MAGSAC++, FSNet and its combinations): the paper's tables.

`python evaluate.py` runs the embedded synthetic benchmark; `python evaluate.py --help` lists the
data sources (pairs file, ScanNet, MegaDepth, pools), methods, analyses and outputs. The logic lives
in `fsnet_jax.evaluation` (see `fsnet_jax/evaluation/cli.py`).
"""

import sys

from fsnet_jax.evaluation.cli import main

if __name__ == "__main__":
    sys.exit(main())

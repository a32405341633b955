"""`python -m fsnet_jax.training.sweep`: see `fsnet_jax.training.sweep.cli`."""

from fsnet_jax.training.sweep.cli import main

raise SystemExit(main())

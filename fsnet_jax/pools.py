"""The hypothesis-pool API under its first name: everything lives in `fsnet_jax.hypotheses`
(generation, labels, the on-disk format); this module re-exports it for existing callers."""

from fsnet_jax.hypotheses import *  # noqa: F403
from fsnet_jax.hypotheses import __all__  # noqa: F401

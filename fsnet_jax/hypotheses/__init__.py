"""Hypothesis pools: generation from random minimal samples (`generation`), their ground-truth
labels (`labels`), the on-disk format with its index and one lazy reader (`storage`). The pool
builder over whole datasets is `fsnet_jax.data.build_pools`."""

from fsnet_jax.hypotheses.generation import SAMPLE_SIZE, generate_pool
from fsnet_jax.hypotheses.labels import dense_sampson_errors
from fsnet_jax.hypotheses.storage import (
    FORMAT_VERSION,
    KINDS,
    POOL_INDEX_NAME,
    REQUIRED_KEYS,
    add_to_pool_index,
    load_pool,
    pool_index_entry,
    read_pool_arrays,
    read_pool_index,
    save_pool,
    validate_pool,
    write_pool_index,
)

__all__ = [
    "FORMAT_VERSION", "KINDS", "POOL_INDEX_NAME", "REQUIRED_KEYS", "SAMPLE_SIZE",
    "add_to_pool_index", "dense_sampson_errors", "generate_pool", "load_pool", "pool_index_entry",
    "read_pool_arrays", "read_pool_index", "save_pool", "validate_pool", "write_pool_index",
]

"""Pool sources (`evaluation.sources`): a pool folder's kind comes from its index."""

import pytest
from evaluation_testing import (
    save_indexed_pool,
)

from fsnet_jax.errors import InputError
from fsnet_jax.evaluation.sources import from_pools_dir
from fsnet_jax.hypotheses import write_pool_index


def test_pool_folder_kind_comes_from_its_index(pools, tmp_path):
    folder = tmp_path / "fundamental"
    write_pool_index(folder, [save_indexed_pool(folder, f"p{i}", pools[i]) for i in range(2)])
    assert from_pools_dir(folder, None).description["kind"] == "fundamental"
    assert from_pools_dir(tmp_path, None).description["kind"] == "fundamental"
    with pytest.raises(InputError, match="not --kind essential"):
        from_pools_dir(folder, "essential")

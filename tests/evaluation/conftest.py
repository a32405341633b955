"""The evaluation tests' shared pools (synthetic, module scope)."""

import pytest
from evaluation_testing import (
    synthetic_pool,
)


@pytest.fixture(scope="module")
def pools():
    return [synthetic_pool(seed) for seed in range(8)]

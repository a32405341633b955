"""`runtime.scoring_backend`: the scorer's backend policy from backend, dtype and environment."""

import jax
import pytest

from fsnet_jax.errors import InputError
from fsnet_jax.runtime import epipolar_kernel
from fsnet_jax.runtime.scoring_backend import WINOGRAD_ENV, ScoringBackend, scoring_backend

CPU = jax.default_backend() == "cpu"


def test_choices_follow_the_backend_and_the_environment():
    auto = scoring_backend("float32", environ={WINOGRAD_ENV: "off"})
    host = CPU and epipolar_kernel.available()
    assert auto == ScoringBackend(cpu=CPU, epipolar_kernel="host" if host else "xla",
                                  winograd=False)
    assert scoring_backend("float32", False, environ={}).epipolar_kernel == "xla"
    assert scoring_backend("float32", True, "xla", environ={}).epipolar_kernel == "xla"
    assert scoring_backend("float32", environ={WINOGRAD_ENV: "on"}).winograd is CPU
    assert scoring_backend("bfloat16", environ={WINOGRAD_ENV: "on"}).winograd is False


def test_bad_choices_name_what_is_wrong():
    with pytest.raises(InputError, match="epipolar_kernel"):
        scoring_backend("float32", True, "gpu", environ={})
    with pytest.raises(InputError, match="score_maps=True"):
        scoring_backend("float32", False, "host", environ={})
    with pytest.raises(InputError, match=WINOGRAD_ENV):
        scoring_backend("float32", environ={WINOGRAD_ENV: "sometimes"})

"""`runtime.scoring_backend`: the scorer's backend policy from backend, dtype and environment."""

import jax
import pytest

from fsnet_jax.errors import InputError
from fsnet_jax.runtime import epipolar_kernel
from fsnet_jax.runtime.scoring_backend import (
    WINOGRAD_ENV,
    ScoringBackend,
    cpu_winograd,
    scoring_backend,
)
from fsnet_jax.runtime.xla_options import CPU_WITHOUT_YNNPACK, YNNPACK_OPTION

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


def test_the_choice_follows_the_library_dtype_and_setting():
    assert cpu_winograd(CPU_WITHOUT_YNNPACK, "float32") is True
    assert cpu_winograd({}, "float32") is False  # with YNNPACK: not measured faster
    # YNNPACK turned off in XLA_FLAGS (the scorer then adds no option of its own).
    assert cpu_winograd({}, "float32", xla_flags=f"--{YNNPACK_OPTION}=") is True
    assert cpu_winograd({}, "float32", "on") is True
    assert cpu_winograd(CPU_WITHOUT_YNNPACK, "float32", "off") is False
    assert cpu_winograd(CPU_WITHOUT_YNNPACK, "bfloat16", "on") is False
    with pytest.raises(InputError, match="FSNET_JAX_WINOGRAD"):
        cpu_winograd({}, "float32", "yes")


"""XLA options: the fast-compile options as XLA_FLAGS (the same settings, appended once, the
caller's first), and the CPU library choice of the scoring programs."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fsnet_testing import random_variables, tiny_config

from fsnet_jax import scoring
from fsnet_jax.models.fsnet import FSNet
from fsnet_jax.runtime import scoring_backend
from fsnet_jax.runtime.xla_options import (
    CPU_FAST_COMPILE_OPTIONS,
    CPU_WITHOUT_YNNPACK,
    YNNPACK_OPTION,
    as_xla_flags,
    cpu_flags,
    cpu_library_options,
    scoring_cpu_options,
    uses_xla_own_kernels,
    with_xla_flags,
)


def test_flags_spell_the_options():
    assert as_xla_flags({"xla_backend_optimization_level": 0,
                         "xla_cpu_use_fusion_emitters": False}) == [
        "--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false"]
    assert len(as_xla_flags(CPU_FAST_COMPILE_OPTIONS)) == len(CPU_FAST_COMPILE_OPTIONS)


def test_appending_is_idempotent_and_keeps_the_callers_setting():
    once = with_xla_flags("--xla_force_host_platform_device_count=4", CPU_FAST_COMPILE_OPTIONS)
    assert once.startswith("--xla_force_host_platform_device_count=4 ")
    assert with_xla_flags(once, CPU_FAST_COMPILE_OPTIONS) == once
    mine = with_xla_flags("--xla_backend_optimization_level=2", CPU_FAST_COMPILE_OPTIONS)
    assert "--xla_backend_optimization_level=2" in mine.split()
    assert "--xla_backend_optimization_level=0" not in mine.split()
    assert with_xla_flags("", {}) == ""


def test_the_suite_compiles_with_them():
    """conftest put the options into this worker's XLA_FLAGS (inherited by its subprocesses)."""
    if os.environ.get("FSNET_TESTS_XLA_DEFAULTS"):
        return
    flags = os.environ["XLA_FLAGS"].split()
    assert all(flag in flags for flag in as_xla_flags(CPU_FAST_COMPILE_OPTIONS)), flags


def test_cpu_library_choice_follows_the_cpu_and_respects_the_caller(tmp_path):
    avx2 = {"fma", "avx2"}
    assert cpu_library_options(avx2) == CPU_WITHOUT_YNNPACK  # measured faster without it
    assert cpu_library_options(avx2 | {"avx512f"}) == {}  # XLA's default kept
    assert cpu_library_options(None) == {}  # unknown CPU: XLA's default
    assert cpu_library_options(avx2 | {"avx512f"}, choice="off") == CPU_WITHOUT_YNNPACK
    assert cpu_library_options(avx2, choice="on") == {}
    # The caller's own XLA_FLAGS setting stands, whatever it is; other flags change nothing.
    assert cpu_library_options(avx2, "--xla_cpu_experimental_ynn_fusion_type=x --other=1") == {}
    assert cpu_library_options(avx2, "--other=1 --xla_cpu_experimental_ynn_fusion") == (
        CPU_WITHOUT_YNNPACK)
    with pytest.raises(ValueError, match="FSNET_JAX_YNNPACK"):
        cpu_library_options(avx2, choice="yes")
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 fma\nbugs\t\t: none\n")
    assert cpu_flags(str(info)) == frozenset({"fpu", "sse", "avx2", "fma"})
    info.write_text("processor\t: 0\n")
    assert cpu_flags(str(info)) is None
    assert cpu_flags(str(tmp_path / "missing")) is None


def test_the_environment_sets_the_choice(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv("FSNET_JAX_YNNPACK", "off")
    assert scoring_cpu_options() == CPU_WITHOUT_YNNPACK
    monkeypatch.setenv("FSNET_JAX_YNNPACK", "on")
    assert scoring_cpu_options() == {}
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_experimental_ynn_fusion_type=")
    monkeypatch.setenv("FSNET_JAX_YNNPACK", "off")
    assert scoring_cpu_options() == {}  # XLA_FLAGS already says it


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the options apply on the CPU only")
def test_the_scorer_compiles_with_the_chosen_options(monkeypatch):
    """The scoring programs get `scoring_cpu_options()`: an option XLA does not know fails
    their compilation, and XLA knows the YNNPACK option's name. Without YNNPACK the CPU head's
    update runs on 1024-row tiles."""
    assert float(jax.jit(lambda x: x + 1, compiler_options=dict(CPU_WITHOUT_YNNPACK))(
        jnp.zeros(()))) == 1.0
    config = tiny_config()
    image = np.zeros((1, config.image_size, config.image_size, 3), np.float32)
    model = FSNet.from_config(config, score_maps=False)
    # The uncached builder, so that the process' cached programs stay as they are.
    build = scoring._compiled_functions.__wrapped__
    monkeypatch.setattr(scoring, "scoring_cpu_options", lambda: {"xla_no_such_option": 1})
    encode = build(model)[0]
    with pytest.raises(Exception, match="xla_no_such_option"):
        encode(random_variables(config, seed=0), image, image)
    assert scoring_backend.cpu_update_rows({}) == 512
    assert scoring_backend.cpu_update_rows(CPU_WITHOUT_YNNPACK) == 1024
    # A choice made in XLA_FLAGS counts as well (there the scorer adds no option).
    assert scoring_backend.cpu_update_rows({}, f"--{YNNPACK_OPTION}=") == 1024
    assert scoring_backend.cpu_update_rows({}, f"--{YNNPACK_OPTION}=dot,conv") == 512


def test_which_kernels_the_programs_use():
    assert uses_xla_own_kernels(CPU_WITHOUT_YNNPACK)
    assert not uses_xla_own_kernels({})
    assert uses_xla_own_kernels({}, f"--xla_cpu_enable_fast_math=false --{YNNPACK_OPTION}=")
    assert uses_xla_own_kernels({}, f"--{YNNPACK_OPTION}=''")
    assert not uses_xla_own_kernels(CPU_WITHOUT_YNNPACK, f"--{YNNPACK_OPTION}=dot")
    # The last setting counts.
    assert uses_xla_own_kernels({}, f"--{YNNPACK_OPTION}=dot --{YNNPACK_OPTION}=")

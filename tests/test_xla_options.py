"""The fast-compile options as XLA_FLAGS: the same settings, appended once, the caller's first."""

from __future__ import annotations

import os

from fsnet_jax.xla_options import CPU_FAST_COMPILE_OPTIONS, as_xla_flags, with_xla_flags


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

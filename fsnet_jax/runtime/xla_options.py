"""XLA compiler options for CPU programs that run only a few times: compiled fast, run slower.

Plain data (no JAX import), so that the test suite's conftest can put the same options into
`XLA_FLAGS` before any test starts JAX.

Measured on the tests' tiny model (2-core CPU, one process, no compilation cache, CPU seconds;
`value_and_grad` of the training forward pass at batch 4, and `FSNet.init`):

| options | gradient: compile | gradient: one run | init: compile |
| --- | --- | --- | --- |
| XLA's defaults | 47.5 s | 0.18 s | |
| `xla_backend_optimization_level=0` (no LLVM optimisation passes) | 27.4 s | 0.44 s | 17.0 s |
| + `xla_cpu_use_fusion_emitters=False` (XLA's older loop emitters) | 8.9 s | 0.55 s | 14.0 s |

Both change only how the same operations are compiled; outputs move by float32 ulps (the
gradient's loss above: 0.041341737 against 0.041341733).

`cpu_library_options` chooses the library for the scoring programs' dots and convolutions:
YNNPACK (XLA's default in jax 0.10) or XLA's own Eigen kernels, by the CPU (BENCHMARKS.md,
"CPU scoring speed against 3483a9b").
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping

from fsnet_jax.errors import InputError

CPU_FAST_COMPILE_OPTIONS: dict[str, int | bool] = {
    "xla_backend_optimization_level": 0,
    "xla_cpu_use_fusion_emitters": False,
}


def as_xla_flags(options: Mapping[str, int | bool]) -> list[str]:
    """Compiler options (as `jax.jit(..., compiler_options=...)` takes them) -> the equivalent
    `XLA_FLAGS` entries, e.g. ['--xla_backend_optimization_level=0', ...] (booleans as
    true / false)."""
    def text(value: int | bool) -> str:
        return str(value).lower() if isinstance(value, bool) else str(value)
    return [f"--{name}={text(value)}" for name, value in options.items()]


def with_xla_flags(current: str, options: Mapping[str, int | bool]) -> str:
    """`current` (an XLA_FLAGS value) with each of `options` appended unless `current` already
    sets that flag (the caller's choice wins; applying it twice changes nothing)."""
    present = {entry.split("=", 1)[0] for entry in current.split()}
    extra = [flag for flag in as_xla_flags(options) if flag.split("=", 1)[0] not in present]
    return " ".join([*current.split(), *extra])


# XLA's CPU dots and convolutions go to YNNPACK by default (jax 0.10); with this option they are
# XLA's own (Eigen) kernels. The same operations, summed in another order: FSNet's outputs move
# by about 6e-5 degrees. Measured on FSNet's scoring programs, alternated in one process
# (BENCHMARKS.md, "CPU scoring speed against 3483a9b"): on a 2-core AMD EPYC (Zen 3, AVX2, no
# AVX-512) the pair's encode 1.23x and the per-hypothesis head 1.38x faster without YNNPACK; on
# a 2-core Intel Xeon (Skylake-SP, AVX-512) no consistent difference for the encode (0.97-1.10x
# over three runs) and the head's update slower without it.
YNNPACK_OPTION = "xla_cpu_experimental_ynn_fusion_type"
CPU_WITHOUT_YNNPACK: dict[str, int | bool | str] = {YNNPACK_OPTION: ""}

YNNPACK_ENV = "FSNET_JAX_YNNPACK"


def cpu_flags(cpuinfo: str = "/proc/cpuinfo") -> frozenset[str] | None:
    """The CPU's feature flags ('avx2', 'avx512f', ...) from Linux's cpuinfo; None where that
    file is absent or has no flags line (another OS, a restricted container)."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        return None
    return None


def check_choice(variable: str, choice: str) -> str:
    """`choice` if it is 'auto', 'on' or 'off' (the settings of FSNET_JAX_YNNPACK and
    FSNET_JAX_WINOGRAD); otherwise an InputError naming `variable`."""
    if choice not in ("auto", "on", "off"):
        raise InputError(f"{variable} must be 'auto', 'on' or 'off', got {choice!r}")
    return choice


def _flag_value(xla_flags: str, option: str) -> str | None:
    """The value that `xla_flags` (an XLA_FLAGS string) gives `--option` (the last one counts,
    quotes stripped; '' for an empty value); None where it does not set it."""
    value = None
    for entry in xla_flags.split():
        name, _, setting = entry.partition("=")
        if name == f"--{option}":
            value = setting.strip("'\"")
    return value


def cpu_library_options(flags: Iterable[str] | None, xla_flags: str = "",
                        choice: str = "auto") -> dict[str, int | bool | str]:
    """Per-program compiler options for the CPU scoring programs: {} (YNNPACK, XLA's default)
    or `CPU_WITHOUT_YNNPACK`.

    Args:
      flags: the CPU's feature flags (`cpu_flags()`); None if unknown.
      xla_flags: the process' XLA_FLAGS; if it already sets the YNNPACK option, that choice
        stands and nothing is added.
      choice: 'auto' (without YNNPACK on x86 CPUs with AVX2 but no AVX-512, where it measured
        slower; XLA's default elsewhere), 'on' (XLA's default) or 'off'. `FSNET_JAX_YNNPACK`
        sets it for `FSNetScorer`.
    """
    check_choice(YNNPACK_ENV, choice)
    if _flag_value(xla_flags, YNNPACK_OPTION) is not None:
        return {}
    if choice == "auto":
        flags = frozenset(flags or ())
        choice = "off" if "avx2" in flags and "avx512f" not in flags else "on"
    return dict(CPU_WITHOUT_YNNPACK) if choice == "off" else {}


def uses_xla_own_kernels(options: Mapping[str, int | bool | str], xla_flags: str = "") -> bool:
    """Whether CPU programs compiled with `options` run XLA's own (Eigen) dots and convolutions
    rather than YNNPACK's: a YNNPACK option in `xla_flags` (the process' XLA_FLAGS; the last one
    counts) decides, an empty value meaning XLA's own; otherwise `options` do
    (`CPU_WITHOUT_YNNPACK`)."""
    setting = _flag_value(xla_flags, YNNPACK_OPTION)
    if setting is not None:
        return setting == ""
    return dict(options) == CPU_WITHOUT_YNNPACK


def scoring_cpu_options() -> dict[str, int | bool | str]:
    """`cpu_library_options` for this machine and process (CPU flags, XLA_FLAGS and
    FSNET_JAX_YNNPACK)."""
    return cpu_library_options(cpu_flags(), os.environ.get("XLA_FLAGS", ""),
                               os.environ.get(YNNPACK_ENV, "auto"))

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
"""

from __future__ import annotations

from collections.abc import Mapping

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

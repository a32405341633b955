"""How FSNetScorer's programs run on this process' backend: the scoring backend policy.

Chosen once per scorer from the backend JAX runs on, the model's dtype and the process'
environment: `FSNET_JAX_WINOGRAD=on|off|auto` (`WINOGRAD_ENV`) and the XLA_FLAGS the compiler
options defer to (`xla_options.uses_xla_own_kernels`).
- `scoring_backend`: the epipolar kernel (the fused host kernel on the CPU, else the pure-JAX
  path) and whether the extractor's 3x3 convolutions use Winograd's algorithm.
- `cpu_update_rows`: query rows per step of the CPU head's epipolar update.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import jax

from fsnet_jax.errors import InputError
from fsnet_jax.runtime import epipolar_kernel
from fsnet_jax.runtime.xla_options import check_choice, scoring_cpu_options, uses_xla_own_kernels

EPIPOLAR_KERNELS = ("auto", "host", "xla")

# Query rows per step of the CPU head's epipolar update (`FSNet.head`'s update_rows): with the
# update's intermediates in cache, the head is faster in one batched regressor than in groups
# of 8 hypotheses (BENCHMARKS.md, issue 13). 512 with YNNPACK's matmuls (AVX-512 Xeon); with
# XLA's own (`xla_options.uses_xla_own_kernels`: the scorer's choice or one made in XLA_FLAGS),
# a whole direction of a hypothesis at the official size (1.04x, AMD EPYC).
_CPU_UPDATE_ROWS = 512
_CPU_UPDATE_ROWS_WITHOUT_YNNPACK = 1024


def cpu_update_rows(options: dict[str, Any], xla_flags: str = "") -> int:
    """Query rows per step of the CPU head's epipolar update for the scoring programs'
    compiler `options` (`xla_options.scoring_cpu_options`) under the process' `xla_flags`."""
    return (_CPU_UPDATE_ROWS_WITHOUT_YNNPACK if uses_xla_own_kernels(options, xla_flags)
            else _CPU_UPDATE_ROWS)


WINOGRAD_ENV = "FSNET_JAX_WINOGRAD"


def cpu_winograd(options: dict[str, Any], dtype: str, choice: str = "auto",
                 xla_flags: str = "") -> bool:
    """Whether the CPU scorer computes the extractor's 3x3 stride-1 convolutions with
    Winograd's algorithm (`FSNet.winograd`).

    Args:
      options: the scoring programs' compiler options (`xla_options.scoring_cpu_options`).
      dtype: the model config's dtype; Winograd is float32 only.
      choice: 'auto' (on where the programs use XLA's own convolutions,
        `xla_options.uses_xla_own_kernels` under `xla_flags`: there the encode's XLA program
        measured 1.33x faster, BENCHMARKS.md, "CPU scoring speed against 3483a9b"; with YNNPACK not
        measured,
        so off), 'on' or 'off'. `FSNET_JAX_WINOGRAD` sets it.
      xla_flags: the process' XLA_FLAGS.
    """
    if check_choice(WINOGRAD_ENV, choice) == "off" or dtype != "float32":
        return False
    return choice == "on" or uses_xla_own_kernels(options, xla_flags)


@dataclasses.dataclass(frozen=True)
class ScoringBackend:
    """A scorer's backend choices.

    Attributes:
      cpu: JAX runs on the CPU.
      epipolar_kernel: "host" (`runtime.epipolar_kernel`, with host score maps) or "xla" (the
        pure-JAX path).
      winograd: the extractor's 3x3 stride-1 convolutions use Winograd's algorithm
        (`cpu_winograd`; CPU only).
    """

    cpu: bool
    epipolar_kernel: str
    winograd: bool


def scoring_backend(dtype: str, score_maps: bool = True, epipolar_kernel_choice: str = "auto",
                    environ: Mapping[str, str] | None = None) -> ScoringBackend:
    """The backend of a scorer of a model in `dtype`.

    Args:
      dtype: the model config's dtype.
      score_maps: whether the model computes per-pair score maps (the host kernel needs them).
      epipolar_kernel_choice: 'auto' (the host kernel where JAX runs on the CPU and numba is
        importable, else 'xla'), 'host' or 'xla'.
      environ: where `FSNET_JAX_WINOGRAD` and `XLA_FLAGS` are read (default `os.environ`); the
        Winograd setting is checked on every backend, used on the CPU only.

    Raises:
      InputError: an unknown choice, 'host' without score maps, or a bad FSNET_JAX_WINOGRAD.
    """
    if epipolar_kernel_choice not in EPIPOLAR_KERNELS:
        raise InputError(f"epipolar_kernel must be 'auto', 'host' or 'xla', got "
                         f"{epipolar_kernel_choice!r}")
    environ = os.environ if environ is None else environ
    cpu = jax.default_backend() == "cpu"
    winograd = cpu_winograd(scoring_cpu_options(), str(dtype),
                            environ.get(WINOGRAD_ENV, "auto"), environ.get("XLA_FLAGS", ""))
    kernel = epipolar_kernel_choice
    if kernel == "auto":
        kernel = "host" if cpu and score_maps and epipolar_kernel.available() else "xla"
    if kernel == "host" and not score_maps:
        raise InputError("epipolar_kernel='host' needs score_maps=True")
    return ScoringBackend(cpu=cpu, epipolar_kernel=kernel, winograd=winograd and cpu)

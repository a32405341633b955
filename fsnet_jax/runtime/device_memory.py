"""The accelerator memory a process has used, where the backend reports it."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def peak_device_memory_mib(devices: Sequence[Any]) -> float | None:
    """The largest `peak_bytes_in_use` among `devices` (jax devices), MiB; None where no device
    reports it (the CPU backend keeps no such count)."""
    peaks = []
    for device in devices:
        try:
            stats = device.memory_stats() if hasattr(device, "memory_stats") else None
        except Exception:  # some backends raise instead of returning None; a summary is kept
            stats = None
        if stats and "peak_bytes_in_use" in stats:
            peaks.append(stats["peak_bytes_in_use"])
    return round(max(peaks) / 2**20, 1) if peaks else None

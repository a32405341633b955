"""`peak_device_memory_mib` reads the devices that report a peak and ignores the others."""

from __future__ import annotations

import jax

from fsnet_jax.runtime.device_memory import peak_device_memory_mib


class _Device:
    def __init__(self, stats):
        self._stats = stats

    def memory_stats(self):
        return self._stats


def test_the_largest_reported_peak_in_mib():
    devices = [_Device({"peak_bytes_in_use": 3 * 2**20}), _Device(None),
               _Device({"bytes_in_use": 10}), _Device({"peak_bytes_in_use": 5 * 2**20 + 2**19})]
    assert peak_device_memory_mib(devices) == 5.5


class _Refusing:
    def memory_stats(self):
        raise RuntimeError("not supported on this backend")


def test_none_where_no_device_reports_it():
    assert peak_device_memory_mib([_Device(None), object(), _Refusing()]) is None
    # The CPU backend keeps no peak: the trainer's summary says None there, not 0.
    if jax.default_backend() == "cpu":
        assert peak_device_memory_mib(jax.local_devices()) is None

"""The PyTorch-free `.pth` reader: zip and legacy formats, and refusal of code-running pickles."""

from __future__ import annotations

import collections
import io
import os
import pickle
import sys
import types
import zipfile

import numpy as np
import pytest

from fsnet_jax.checkpoint.torch_pickle import load_torch_state_dict
from fsnet_jax.errors import CheckpointError


@pytest.fixture()
def fake_torch(monkeypatch):
    """Stand-in `torch` modules so the test can WRITE checkpoints the way torch.save does."""
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")

    class FloatStorage:
        pass

    class LongStorage:
        pass

    FloatStorage.__module__ = LongStorage.__module__ = "torch"
    FloatStorage.__qualname__, LongStorage.__qualname__ = "FloatStorage", "LongStorage"

    def _rebuild_tensor_v2(*args):
        raise AssertionError("never called when writing")

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    torch.FloatStorage, torch.LongStorage, torch._utils = FloatStorage, LongStorage, utils
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    monkeypatch.setitem(sys.modules, "torch", torch)
    monkeypatch.setitem(sys.modules, "torch._utils", utils)
    return torch


class _Tensor:
    """Pickles like a torch tensor: _rebuild_tensor_v2(storage, offset, size, stride, ...)."""

    def __init__(self, key, array, storage_type):
        self.key, self.array, self.storage_type = key, array, storage_type

    def __reduce__(self):
        rebuild = sys.modules["torch._utils"]._rebuild_tensor_v2
        stride = tuple(s // self.array.itemsize for s in self.array.strides)
        return (rebuild, (_StorageRef(self), 0, self.array.shape, stride, False,
                          collections.OrderedDict()))


class _StorageRef:
    def __init__(self, tensor):
        self.tensor = tensor


class _Pickler(pickle.Pickler):
    def __init__(self, f, legacy=False):
        super().__init__(f, protocol=2)
        self.legacy = legacy

    def persistent_id(self, obj):
        if isinstance(obj, _StorageRef):
            t = obj.tensor
            pid = ("storage", t.storage_type, t.key, "cpu", t.array.size)
            return pid + (None,) if self.legacy else pid
        return None


def _tensors(torch, state):
    out = collections.OrderedDict()
    for i, (name, arr) in enumerate(state.items()):
        st = torch.LongStorage if arr.dtype == np.int64 else torch.FloatStorage
        out[name] = _Tensor(str(i), arr, st)
    return out


def write_zip_checkpoint(path, torch, state, prefix="archive"):
    buf = io.BytesIO()
    tensors = _tensors(torch, state)
    _Pickler(buf).dump(tensors)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(f"{prefix}/data.pkl", buf.getvalue())
        zf.writestr(f"{prefix}/byteorder", "little")
        for t in tensors.values():
            zf.writestr(f"{prefix}/data/{t.key}", np.ascontiguousarray(t.array).tobytes())


def write_legacy_checkpoint(path, torch, state):
    tensors = _tensors(torch, state)
    with open(path, "wb") as f:
        for header in (0x1950A86A20F9469CFC6C, 1001,
                       {"protocol_version": 1001, "little_endian": True}):
            pickle.dump(header, f, protocol=2)
        _Pickler(f, legacy=True).dump(tensors)
        pickle.dump([t.key for t in tensors.values()], f, protocol=2)
        for t in tensors.values():
            f.write(np.int64(t.array.size).tobytes())
            f.write(np.ascontiguousarray(t.array).tobytes())


STATE = collections.OrderedDict(
    w=np.arange(24, dtype=np.float32).reshape(2, 3, 4),
    b=np.array([1.5, -2.0], np.float32),
    n=np.array(7, np.int64),
)


@pytest.mark.parametrize("writer", [write_zip_checkpoint, write_legacy_checkpoint])
def test_reads_both_formats(tmp_path, fake_torch, writer):
    path = tmp_path / "ckpt.pth"
    writer(path, fake_torch, STATE)
    sd = load_torch_state_dict(path)
    assert list(sd) == list(STATE)
    for k, v in STATE.items():
        np.testing.assert_array_equal(sd[k], v)
        assert sd[k].dtype == v.dtype


def test_zip_prefix_is_not_assumed(tmp_path, fake_torch):
    path = tmp_path / "any_name.pth"
    write_zip_checkpoint(path, fake_torch, STATE, prefix="some_other_stem")
    np.testing.assert_array_equal(load_torch_state_dict(path)["w"], STATE["w"])


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("container", ["zip", "legacy", "raw"])
def test_refuses_code_execution(tmp_path, container):
    marker = tmp_path / "pwned"
    payload = pickle.dumps(collections.OrderedDict(w=_Evil(marker)), protocol=2)
    path = tmp_path / "evil.pth"
    if container == "zip":
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("evil/data.pkl", payload)
    elif container == "legacy":
        with open(path, "wb") as f:
            pickle.dump(0x1950A86A20F9469CFC6C, f, protocol=2)
            pickle.dump(1001, f, protocol=2)
            pickle.dump({}, f, protocol=2)
            f.write(payload)
    else:
        path.write_bytes(payload)
    with pytest.raises(CheckpointError, match="refusing to load global"):
        load_torch_state_dict(path)
    assert not marker.exists(), "the crafted pickle ran code"


def test_not_a_checkpoint(tmp_path):
    path = tmp_path / "junk.pth"
    path.write_bytes(b"definitely not a pickle")
    with pytest.raises(CheckpointError, match="junk.pth"):
        load_torch_state_dict(path)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_torch_state_dict(tmp_path / "missing.pth")


def test_truncated_storage(tmp_path, fake_torch):
    path = tmp_path / "ckpt.pth"
    write_zip_checkpoint(path, fake_torch, STATE)
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    members["archive/data/0"] = members["archive/data/0"][:10]
    with zipfile.ZipFile(path, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    with pytest.raises(CheckpointError, match="truncated"):
        load_torch_state_dict(path)

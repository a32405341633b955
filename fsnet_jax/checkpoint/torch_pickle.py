"""A safe reader for PyTorch `.pth` state dicts that needs no PyTorch.

A `.pth` file is a pickle that rebuilds tensors from raw storages: in the zip format (PyTorch >=
1.6) the pickle is `<prefix>/data.pkl` and storage `k` is `<prefix>/data/k`; in the older format
the file is a sequence of pickles followed by the raw storages. A pickle can call any importable
function, so loading an untrusted checkpoint with `pickle` can run arbitrary code. The unpickler
here resolves only the globals a state dict needs (the tensor rebuild functions, storage types and
OrderedDict) to functions of its own, and refuses every other global before anything is called.
"""

from __future__ import annotations

import collections
import io
import os
import pickle
import struct
import zipfile
from typing import Any

import numpy as np

from fsnet_jax.errors import CheckpointError

# Storage classes a state dict may reference, and the dtypes of their elements.
_STORAGE_DTYPES = {
    "FloatStorage": np.float32,
    "DoubleStorage": np.float64,
    "HalfStorage": np.float16,
    "BFloat16Storage": "bfloat16",
    "LongStorage": np.int64,
    "IntStorage": np.int32,
    "ShortStorage": np.int16,
    "CharStorage": np.int8,
    "ByteStorage": np.uint8,
    "BoolStorage": np.bool_,
}
_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C


class _StorageType:
    """Stand-in for a torch storage class: only carries the element dtype."""

    def __init__(self, name: str):
        self.name = name
        dtype = _STORAGE_DTYPES[name]
        if dtype == "bfloat16":
            import ml_dtypes

            dtype = ml_dtypes.bfloat16
        self.dtype = np.dtype(dtype)


class _Storage:
    """A flat typed buffer; filled lazily in the legacy format, where data follows the pickle."""

    def __init__(self, dtype: np.dtype, numel: int):
        self.dtype, self.numel = dtype, numel
        self.array: np.ndarray | None = None


class _LazyTensor:
    """A tensor to be materialised once its storage holds data."""

    def __init__(self, storage: _Storage, offset: int, size: tuple, stride: tuple):
        self.storage, self.offset, self.size, self.stride = storage, offset, tuple(size), stride

    def materialise(self) -> np.ndarray:
        flat = self.storage.array
        if flat is None:
            raise CheckpointError("a tensor references a storage that the file does not contain")
        if not self.size:
            return np.array(flat[self.offset])
        needed = self.offset + sum((s - 1) * st for s, st in zip(self.size, self.stride,
                                                                 strict=True)) + 1
        if min(self.size) > 0 and needed > flat.size:
            raise CheckpointError(f"a tensor of shape {self.size} needs {needed} elements, its "
                                  f"storage has {flat.size}")
        view = np.lib.stride_tricks.as_strided(
            flat[self.offset:], shape=self.size,
            strides=tuple(st * flat.itemsize for st in self.stride))
        return np.ascontiguousarray(view)


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False,
                       backward_hooks=None, metadata=None):
    del requires_grad, backward_hooks, metadata
    if not isinstance(storage, _Storage):
        raise CheckpointError("malformed checkpoint: a tensor is built from a non-storage")
    return _LazyTensor(storage, int(storage_offset), tuple(size), tuple(stride))


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None):
    del requires_grad, backward_hooks
    return data


_ALLOWED_GLOBALS = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
}


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, storage_loader):
        super().__init__(file)
        self._storage_loader = storage_loader

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED_GLOBALS:
            return _ALLOWED_GLOBALS[(module, name)]
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(name)
        raise CheckpointError(
            f"refusing to load global {module}.{name}: a state-dict checkpoint only needs tensor "
            "rebuild functions, storage types and OrderedDict (this file may try to run code)")

    def persistent_load(self, pid: Any) -> Any:
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            raise CheckpointError(f"unsupported persistent id in checkpoint: {pid!r:.100}")
        storage_type, key, _location, numel = pid[1:5]
        if not isinstance(storage_type, _StorageType):
            raise CheckpointError(f"unsupported storage type in checkpoint: {storage_type!r:.100}")
        return self._storage_loader(str(key), storage_type.dtype, int(numel))


def _restricted_load(file, storage_loader=None) -> Any:
    def refuse(key, dtype, numel):
        raise CheckpointError("unexpected storage reference in a checkpoint header")

    return _RestrictedUnpickler(file, storage_loader or refuse).load()


def _materialise(obj: Any) -> Any:
    if isinstance(obj, _LazyTensor):
        return obj.materialise()
    if isinstance(obj, dict):
        return collections.OrderedDict((k, _materialise(v)) for k, v in obj.items())
    if isinstance(obj, (list, tuple)):
        return type(obj)(_materialise(v) for v in obj)
    return obj


def _load_zip(path: str) -> Any:
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        pkl = [n for n in names if n.endswith("data.pkl") and n.count("/") == 1]
        if len(pkl) != 1:
            raise CheckpointError(f"{path}: not a PyTorch zip checkpoint (no single */data.pkl)")
        prefix = pkl[0][: -len("data.pkl")]
        byteorder = "little"
        if f"{prefix}byteorder" in names:
            byteorder = zf.read(f"{prefix}byteorder").decode().strip()
        storages: dict[str, _Storage] = {}

        def load_storage(key: str, dtype: np.dtype, numel: int) -> _Storage:
            if key not in storages:
                member = f"{prefix}data/{key}"
                if member not in names:
                    raise CheckpointError(f"{path}: storage {member} is missing")
                raw = zf.read(member)
                dt = dtype.newbyteorder("<" if byteorder == "little" else ">")
                if len(raw) < numel * dt.itemsize:
                    raise CheckpointError(f"{path}: storage {member} is truncated")
                st = _Storage(dtype, numel)
                st.array = np.frombuffer(raw, dtype=dt, count=numel).astype(dtype)
                storages[key] = st
            return storages[key]

        with zf.open(pkl[0]) as f:
            obj = _restricted_load(io.BytesIO(f.read()), load_storage)
    return _materialise(obj)


def _load_legacy(path: str) -> Any:
    with open(path, "rb") as f:
        if _restricted_load(f) != _LEGACY_MAGIC:
            raise CheckpointError(f"{path}: not a PyTorch checkpoint (bad magic number)")
        _restricted_load(f)  # protocol version
        sys_info = _restricted_load(f)
        little = not isinstance(sys_info, dict) or sys_info.get("little_endian", True)
        storages: dict[str, _Storage] = {}

        def declare(key: str, dtype: np.dtype, numel: int) -> _Storage:
            return storages.setdefault(key, _Storage(dtype, numel))

        obj = _restricted_load(f, declare)
        keys = _restricted_load(f)
        for key in keys:
            st = storages.get(str(key))
            if st is None:
                raise CheckpointError(f"{path}: storage {key} has data but no tensor")
            (numel,) = struct.unpack("<q", f.read(8))
            dt = st.dtype.newbyteorder("<" if little else ">")
            raw = f.read(numel * dt.itemsize)
            if len(raw) < numel * dt.itemsize:
                raise CheckpointError(f"{path}: storage {key} is truncated")
            st.array = np.frombuffer(raw, dtype=dt).astype(st.dtype)
    return _materialise(obj)


def load_torch_state_dict(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Reads a PyTorch state dict saved with `torch.save`, without PyTorch and without running code.

    Args:
      path: a `.pth`/`.pt` file, zip format or the legacy format.
    Returns:
      An ordered dict from parameter name to a NumPy array (0-d for scalars such as
      `num_batches_tracked`). A checkpoint that wraps its state dict (e.g. {'state_dict': ...} or
      {'model': ...}) is unwrapped.
    Raises:
      CheckpointError: the file is not a readable PyTorch checkpoint, or it references any global
        beyond what a state dict needs (it is then refused before anything in it is called).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CheckpointError(f"checkpoint {path} does not exist or is not a file")
    try:
        if zipfile.is_zipfile(path):
            obj = _load_zip(path)
        else:
            obj = _load_legacy(path)
    except CheckpointError:
        raise
    except (pickle.UnpicklingError, EOFError, zipfile.BadZipFile, struct.error, ValueError,
            TypeError, AttributeError, IndexError, KeyError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint ({err})") from err
    for wrapper in ("state_dict", "model", "model_state_dict"):
        if isinstance(obj, dict) and wrapper in obj and isinstance(obj[wrapper], dict):
            obj = obj[wrapper]
    if not isinstance(obj, dict) or not all(isinstance(v, np.ndarray) for v in obj.values()):
        raise CheckpointError(f"{path}: expected a state dict (name -> tensor), got {type(obj)}")
    return obj

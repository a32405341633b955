"""Atomic file writes: write to a temporary name in the destination folder, then rename.

A crash or a kill at any moment leaves either the old file or the new one, never half of one.
Files get the modes a plain `open` would give them (0666 & ~umask; folders 0777 & ~umask), not
the private 0600 of a temporary file. JSON has one policy for what it cannot hold: NaN and inf
are written as null (`json_safe`), in every file the package writes (results.json,
train_summary.json, metrics.jsonl, ...).

Commands check where they will write before they work (`check_output_file`,
`check_output_dir`): an output that cannot be written is an `InputError` naming the user's path
at the start, not a traceback after an hour of evaluation.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fsnet_jax.errors import InputError


def current_umask() -> int:
    """The process' umask (read from /proc where it can be, so no thread sees it change)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode `open(path, "w")` gives a new file: 0666 & ~umask."""
    return 0o666 & ~current_umask()


def folder_mode() -> int:
    """The mode `mkdir` gives a new folder: 0777 & ~umask."""
    return 0o777 & ~current_umask()


def _why(err: OSError) -> str:
    return err.strerror or type(err).__name__


def _check_can_create_in(path: Path, where: str) -> None:
    """InputError naming `where` unless `path` (a file or a folder, absent or not) can be
    created: its nearest existing ancestor is a folder in which this process can create entries
    (tried for real: permissions alone miss read-only file systems, /proc, and root's
    exemptions)."""
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InputError(f"{where}: cannot be created, {ancestor} is a file, not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".fsnet_jax_write_check.", dir=ancestor))
    except OSError as err:
        raise InputError(f"{where}: cannot write in {ancestor} ({_why(err)})") from err


def check_output_file(path: str | os.PathLike, flag: str = "") -> Path:
    """Checks, before any work, that a file can be written at `path` (its folder may not exist
    yet): not an existing folder, not under a file, in a writable place. Creates nothing.

    Raises:
      InputError naming `flag` and `path`.
    """
    path = Path(path)
    where = f"{flag} {path}" if flag else str(path)
    if path.is_dir():
        raise InputError(f"{where}: is a folder; expected a file name")
    _check_can_create_in(path, where)
    return path


def check_output_dir(path: str | os.PathLike, flag: str = "") -> Path:
    """Checks, before any work, that `path` is (or can be created as) a folder this process can
    write in. Creates nothing.

    Raises:
      InputError naming `flag` and `path`.
    """
    path = Path(path)
    where = f"{flag} {path}" if flag else str(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{where}: is a file; expected a folder")
    # In an existing folder, what must be creatable is an entry of it.
    _check_can_create_in(path / "x" if path.is_dir() else path, where)
    return path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yields a temporary path next to `path`; renames it onto `path` if the block succeeds.

    `suffix` defaults to the destination's own suffix, so writers that choose a format from the
    file name (OpenCV, NumPy) still do. The temporary file is removed when the block raises.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; expected a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.name}.", suffix=(path.suffix if suffix is None else suffix) + ".tmp",
            dir=path.parent,
        )
    except OSError as err:  # name the user's path, not the temporary one
        raise InputError(f"{path}: cannot be written ({_why(err)})") from err
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp's 0600 would make every result private, whatever the umask says.
        os.chmod(tmp_path, file_mode())
        try:
            os.replace(tmp_path, path)
        except OSError as err:
            raise InputError(f"{path}: cannot be written ({_why(err)})") from err
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def json_safe(obj: Any) -> Any:
    """NaN / inf -> None and NumPy scalars / arrays -> Python, recursively (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def json_dumps(obj: Any, indent: int | None = None) -> str:
    """`obj` as strict JSON text (through `json_safe`: NaN / inf as null)."""
    return json.dumps(json_safe(obj), indent=indent, sort_keys=False, allow_nan=False)


def write_json(path: str | os.PathLike, obj: Any, indent: int = 2) -> None:
    """Writes `obj` as strict JSON to `path` atomically (NaN / inf as null, see `json_safe`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json_dumps(obj, indent=indent) + "\n")


def write_npz(path: str | os.PathLike, **arrays: Any) -> None:
    """Writes arrays to an uncompressed `.npz` at `path` atomically."""
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def read_npz(path: str | os.PathLike, what: str) -> dict[str, np.ndarray]:
    """The arrays of an `.npz` file (the reading side of `write_npz`; no pickles).

    Raises:
      InputError naming the file and the real cause: missing, a folder, not an archive at all
      (a text file, a `.npy`), a damaged archive, or arrays of Python objects.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; expected a {what} .npz file")
    if not path.is_file():
        raise InputError(f"{path}: no such {what} file")
    with open(path, "rb") as f:
        head = f.read(64)
    if not head.startswith(b"PK"):
        if head.startswith(b"\x93NUMPY"):
            found = "a single .npy array"
        elif not head:
            found = "empty"
        elif all(32 <= b < 127 or b in b"\t\r\n" for b in head):
            found = "text"
        else:
            found = "not a zip archive"
        raise InputError(f"{path}: not an .npz archive (the file is {found}); expected a {what} "
                         "written by numpy.savez")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except ValueError as err:
        if "allow_pickle" in str(err):
            raise InputError(f"{path}: holds arrays of Python objects, which are not read "
                             f"(unsafe); expected numeric arrays in a {what}") from err
        raise InputError(f"{path}: not a readable .npz {what} ({err})") from err
    except (OSError, EOFError, zipfile.BadZipFile) as err:
        raise InputError(f"{path}: not a readable .npz {what} (damaged archive: {err})") from err


def write_image(path: str | os.PathLike, image_bgr: np.ndarray) -> None:
    """Writes a BGR (or grayscale, or uint16) image atomically; the format follows `path`."""
    with atomic_path(path) as tmp:
        # OpenCV picks the encoder from the extension, which must therefore be the real one.
        ok, buf = cv2.imencode(Path(path).suffix or ".png", image_bgr)
        if not ok:
            raise OSError(f"could not encode image for {path}")
        tmp.write_bytes(buf.tobytes())

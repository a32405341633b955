"""Atomic file writes: write to a temporary name in the destination folder, then rename.

A crash or a kill at any moment leaves either the old file or the new one, never half of one.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yields a temporary path next to `path`; renames it onto `path` if the block succeeds.

    `suffix` defaults to the destination's own suffix, so writers that choose a format from the
    file name (OpenCV, NumPy) still do. The temporary file is removed when the block raises.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=(path.suffix if suffix is None else suffix) + ".tmp",
        dir=path.parent,
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_json(path: str | os.PathLike, obj: Any, indent: int = 2) -> None:
    """Writes `obj` as JSON to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=indent, sort_keys=False) + "\n")


def write_npz(path: str | os.PathLike, **arrays: Any) -> None:
    """Writes arrays to an uncompressed `.npz` at `path` atomically."""
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def write_image(path: str | os.PathLike, image_bgr: np.ndarray) -> None:
    """Writes a BGR (or grayscale, or uint16) image atomically; the format follows `path`."""
    import cv2

    with atomic_path(path) as tmp:
        # OpenCV picks the encoder from the extension, which must therefore be the real one.
        ok, buf = cv2.imencode(Path(path).suffix or ".png", image_bgr)
        if not ok:
            raise OSError(f"could not encode image for {path}")
        tmp.write_bytes(buf.tobytes())

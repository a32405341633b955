"""Atomic file writes: write to a temporary name in the destination folder, then rename.

A crash or a kill at any moment leaves either the old file or the new one, never half of one.
JSON has one policy for what it cannot hold: NaN and inf are written as null (`json_safe`), in
every file the package writes (results.json, train_summary.json, metrics.jsonl, ...).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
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


def write_image(path: str | os.PathLike, image_bgr: np.ndarray) -> None:
    """Writes a BGR (or grayscale, or uint16) image atomically; the format follows `path`."""
    with atomic_path(path) as tmp:
        # OpenCV picks the encoder from the extension, which must therefore be the real one.
        ok, buf = cv2.imencode(Path(path).suffix or ".png", image_bgr)
        if not ok:
            raise OSError(f"could not encode image for {path}")
        tmp.write_bytes(buf.tobytes())

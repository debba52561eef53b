"""File output shared by every command: atomic writes and JSON-ready conversion.

Every file the package writes goes through :func:`atomic_write_bytes`: a reader (or a resume
after a crash) sees the old or the new complete file, never a partial one.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file, fsync and rename.

    The file gets the usual permissions of a new file (``0o666`` less the umask), not the
    private mode of the temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def jsonable(x: Any) -> Any:
    """A JSON-ready copy, recursively.

    Numpy scalars and arrays go to Python, tuples to lists, keys to strings, and non-finite
    floats to ``None`` (JSON has no NaN; ``None`` reads back as NaN where a number is expected).
    """
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def write_json(path: str | os.PathLike, data: Any, indent: int | None = 2) -> None:
    """``jsonable(data)`` as JSON, written atomically."""
    atomic_write_text(path, json.dumps(jsonable(data), indent=indent))


def read_json_file(path: Path, what: str) -> Any:
    """A JSON file's content, or ``ValueError`` naming the file and what is wrong."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{what} {path} is missing") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {path} is not valid JSON ({exc})") from None

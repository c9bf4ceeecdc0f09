"""File I/O written once for the whole project: atomic writes and JSON (stdlib and NumPy only).

Every file the project writes (results tables, JSON records, checkpoints, run directories) goes
through :func:`write_atomic`: a temporary sibling in the same folder, then ``os.replace``, so a
reader never sees half a file and a failed write leaves neither a partial file nor a ``.tmp``.

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> _ = write_json_atomic(d / "a.json", {"x": np.float64(1.5), "y": (1, 2), "z": float("nan")})
>>> read_json(d / "a.json")
{'x': 1.5, 'y': [1, 2], 'z': None}
>>> sorted(p.name for p in d.iterdir())
['a.json']
"""

from __future__ import annotations

import json
import math
import os
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["to_jsonable", "write_atomic", "write_json_atomic", "read_json", "json_bytes"]


def to_jsonable(x: Any, nonfinite: str = "null") -> Any:
    """NumPy scalars/arrays, tuples and paths -> plain Python, recursively.

    ``nonfinite="null"`` writes non-finite floats as ``None`` (strict JSON); ``"keep"`` leaves them
    (for settings that are compared, not published).
    """
    if isinstance(x, dict):
        return {str(k): to_jsonable(v, nonfinite) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v, nonfinite) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist(), nonfinite)
    if isinstance(x, np.generic):
        return to_jsonable(x.item(), nonfinite)
    if isinstance(x, float) and nonfinite == "null" and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


def json_bytes(data: Any) -> bytes:
    """Canonical JSON of ``data`` (sorted keys, no spaces, strict): the bytes hashed for identities."""
    return json.dumps(to_jsonable(data), sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def write_atomic(path: str | os.PathLike, data: str | bytes | Callable[[Path], Any]) -> Path:
    """Write ``data`` (text, bytes, or a function writing to the path it is given) to ``path`` atomically.

    The temporary sibling is removed on any failure (disk full, interrupt), and the error re-raised; an
    ``OSError`` of the write (disk full, read-only folder) is re-raised naming ``path``, not the
    temporary file (same errno, same ``OSError`` subclass), e.g. ``[Errno 28] No space left on device:
    'results/x/table.md'``.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        if isinstance(data, str):
            tmp.write_text(data, encoding="utf-8")
        elif isinstance(data, (bytes, bytearray)):
            tmp.write_bytes(bytes(data))
        else:
            data(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass  # (e.g. a read-only folder, where the temporary file could not be made either)
        if isinstance(exc, OSError) and exc.errno is not None and exc.filename in (None, str(tmp), tmp):
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    return path


def write_json_atomic(path: str | os.PathLike, data: Any, indent: int = 1) -> Path:
    """Write ``data`` as indented strict JSON (:func:`to_jsonable`) to ``path`` atomically."""
    return write_atomic(path, json.dumps(to_jsonable(data), indent=indent, allow_nan=False) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file; an unreadable or corrupt file raises ``ValueError`` naming it (missing: ``FileNotFoundError``)."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable JSON file ({exc})") from exc

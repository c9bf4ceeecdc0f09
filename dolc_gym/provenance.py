"""Provenance and JSON I/O, written once for every result of the project.

Every results folder (``dolc-bench``, the paper reproduction, ``train`` run directories, the
comparison of ``train.evaluate --compare``) records :func:`provenance`: library versions, the git
commit (and whether the work tree was dirty), machine and time. JSON is written atomically by
:func:`write_json_atomic` (temporary file in the same folder, then ``os.replace``), so a reader
never sees half a file.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["versions", "git_commit", "provenance", "to_jsonable", "write_json_atomic", "read_json", "usable_cpus"]

_REPO = Path(__file__).resolve().parent.parent
#: Distributions whose installed versions are recorded (when installed).
_LIBRARIES = ("numpy", "scipy", "gymnasium", "numba", "pandas", "rliable", "arch", "plotly", "stable-baselines3",
              "sb3-contrib", "torch", "ray")


def versions() -> dict[str, str]:
    """Versions of Python, dolc_gym and the installed libraries (read from package metadata, no import)."""
    from importlib import metadata

    from . import __version__

    out = {"python": platform.python_version(), "dolc_gym": __version__}
    for name in _LIBRARIES:
        try:
            out[name.replace("-", "_")] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def git_commit(repo: Path = _REPO) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the source tree."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                                capture_output=True, text=True, timeout=10, check=True).stdout
        return {"commit": sha or None, "dirty": bool(status.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def usable_cpus() -> int:
    """CPUs this process may run on (``os.sched_getaffinity`` where available)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def provenance() -> dict[str, Any]:
    """Versions, git commit, machine, usable CPUs and the current time (local, ISO format)."""
    return {"versions": versions(), "git": git_commit(), "platform": platform.platform(),
            "machine": platform.machine(), "cpus": usable_cpus(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def to_jsonable(x: Any) -> Any:
    """NumPy scalars/arrays, tuples and paths -> plain Python, recursively; non-finite floats -> None."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, np.generic):
        return to_jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


def write_json_atomic(path: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as indented JSON to ``path`` via a temporary file and an atomic rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(to_jsonable(data), indent=1, allow_nan=False) + "\n")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file; a missing, unreadable or corrupt file raises ``ValueError`` naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable JSON file ({exc})") from exc

"""Provenance, written once for every result of the project.

Every results folder (``dolc-bench``, the paper reproduction, ``train`` run directories, the
comparison of ``train.evaluate --compare``) records :func:`provenance`: library versions, the git
commit (and whether the work tree was dirty), machine and time. Files are written by
:mod:`dolc_gym.io`.
"""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

__all__ = ["versions", "git_commit", "provenance", "usable_cpus"]

_REPO = Path(__file__).resolve().parents[2]
#: Distributions whose installed versions are recorded (when installed).
_LIBRARIES = ("numpy", "scipy", "gymnasium", "numba", "pandas", "rliable", "arch", "plotly", "stable-baselines3",
              "sb3-contrib", "torch", "ray")


def versions() -> dict[str, str]:
    """Versions of Python, dolc_gym and the installed libraries (read from package metadata, no import)."""
    from importlib import metadata

    from dolc_gym import __version__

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

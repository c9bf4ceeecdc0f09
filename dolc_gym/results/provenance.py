"""Provenance, written once for every result of the project.

Every results folder (``dolc-bench``, the paper reproduction, ``train`` run directories, the
comparison of ``train.evaluate --compare``) records :func:`provenance`: library versions, the git
commit (and whether the work tree was dirty), machine, CPU (:func:`cpu`: its model, its LLVM name, the
target numba compiles the kernels for and the vector features that decide their floating-point code)
and time. Files are written by :mod:`dolc_gym.io`.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["versions", "git_commit", "cpu", "provenance", "usable_cpus"]

_REPO = Path(__file__).resolve().parents[2]
#: Distributions whose installed versions are recorded (when installed).
_LIBRARIES = ("numpy", "scipy", "gymnasium", "numba", "pandas", "stable-baselines3", "sb3-contrib", "torch", "ray")
#: The ISA features :func:`cpu` reports when the host has them: those that change what LLVM may emit
#: for floating point (wider vectors, fused multiply-add).
CPU_FEATURES = ("sse4.2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512vl", "neon", "sve")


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


def _cpu_model() -> str | None:
    """The CPU's model string: ``model name`` of ``/proc/cpuinfo`` (Linux), else :func:`platform.processor`."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, sep, value = line.partition(":")
                if sep and key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    try:
        return platform.processor().strip() or None
    except Exception:  # noqa: BLE001 - provenance never raises
        return None


def _numba_target(host: str | None) -> str | None:
    """The CPU numba compiles for: ``NUMBA_CPU_NAME`` (numba's ``config.CPU_NAME``) or else the host's LLVM
    name, followed by ``NUMBA_CPU_FEATURES`` (``config.CPU_FEATURES``) when that is set and not empty. Read
    from numba's config when numba is already imported, from the environment otherwise (no import)."""
    config = getattr(sys.modules.get("numba"), "config", None)
    if config is not None and hasattr(config, "CPU_NAME"):
        name, features = config.CPU_NAME, getattr(config, "CPU_FEATURES", None)
    else:
        name, features = os.environ.get("NUMBA_CPU_NAME") or None, os.environ.get("NUMBA_CPU_FEATURES") or None
    target = name or host
    if target is not None and features:
        target = f"{target} {features}"
    return target


def cpu() -> dict[str, Any]:
    """``{"model", "llvm_name", "target", "features"}`` of the CPU this process runs on; ``None`` where unknown.

    ``llvm_name`` is the host CPU as LLVM names it (``llvmlite.binding.get_host_cpu_name()``), ``target`` the
    CPU numba compiles the kernels for (:func:`_numba_target`: ``"generic"`` under ``NUMBA_CPU_NAME=generic``,
    else the host), ``features`` the host's enabled features among :data:`CPU_FEATURES`, sorted. Cheap (no
    compilation) and never raises."""
    out: dict[str, Any] = {"model": None, "llvm_name": None, "target": None, "features": None}
    try:
        out["model"] = _cpu_model()
    except Exception:  # noqa: BLE001 - provenance never raises
        pass
    try:
        import llvmlite.binding as llvm

        out["llvm_name"] = str(llvm.get_host_cpu_name()) or None
        have = llvm.get_host_cpu_features()
        out["features"] = sorted(f for f in CPU_FEATURES if have.get(f, False))
    except Exception:  # noqa: BLE001 - llvmlite missing or unable to query the host
        pass
    try:
        out["target"] = _numba_target(out["llvm_name"])
    except Exception:  # noqa: BLE001
        pass
    return out


def provenance() -> dict[str, Any]:
    """Versions, git commit, machine, usable CPUs, the CPU (:func:`cpu`) and the current time (local, ISO format)."""
    return {"versions": versions(), "git": git_commit(), "platform": platform.platform(),
            "machine": platform.machine(), "cpus": usable_cpus(), "cpu": cpu(),
            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}

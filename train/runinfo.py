"""Provenance written next to every result: library versions, git commit, machine."""

from __future__ import annotations

import importlib.util
import json
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = ["versions", "git_commit", "has_tensorboard", "write_json", "write_yaml", "to_jsonable"]

_REPO = Path(__file__).resolve().parent.parent


def git_commit(repo: Path = _REPO) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` from ``git rev-parse HEAD`` / ``git status``."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                                capture_output=True, text=True, timeout=10, check=True).stdout
        return {"commit": sha, "dirty": bool(status.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def has_tensorboard() -> bool:
    """Whether the ``tensorboard`` package is importable (SB3 logs to it only then)."""
    return importlib.util.find_spec("tensorboard") is not None


def versions() -> dict[str, Any]:
    """Python, NumPy, torch, SB3, Gymnasium and dolc_gym versions, git commit, machine."""
    import gymnasium
    import stable_baselines3
    import torch

    import dolc_gym

    return {
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gymnasium.__version__,
        "dolc_gym": dolc_gym.__version__,
        "git": git_commit(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "tensorboard": has_tensorboard(),
    }


def to_jsonable(x: Any) -> Any:
    """NumPy scalars/arrays and tuples -> plain Python, recursively."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON."""
    Path(path).write_text(json.dumps(to_jsonable(data), indent=2) + "\n")


def write_yaml(path: Path, data: Any) -> None:
    """Write ``data`` as block-style YAML (keys in insertion order)."""
    Path(path).write_text(yaml.safe_dump(to_jsonable(data), sort_keys=False, default_flow_style=None))

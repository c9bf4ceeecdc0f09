"""Provenance of a training run (:mod:`dolc_gym.results.provenance` plus torch threads) and YAML output."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import yaml

from dolc_gym.io import to_jsonable, write_atomic, write_json_atomic
from dolc_gym.results.provenance import git_commit, provenance

__all__ = ["versions", "git_commit", "has_tensorboard", "write_json", "write_yaml", "to_jsonable"]


def has_tensorboard() -> bool:
    """Whether the ``tensorboard`` package is importable (SB3 logs to it only then)."""
    return importlib.util.find_spec("tensorboard") is not None


def versions() -> dict[str, Any]:
    """:func:`dolc_gym.results.provenance.provenance` flattened as a training run records it: library
    versions, ``git``, machine, plus torch's thread count and whether tensorboard is installed."""
    import torch

    p = provenance()
    return {**p["versions"], "git": p["git"], "platform": p["platform"], "machine": p["machine"],
            "cpu_count": p["cpus"], "torch_threads": torch.get_num_threads(), "tensorboard": has_tensorboard()}


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically (:func:`dolc_gym.io.write_json_atomic`)."""
    write_json_atomic(path, data)


def write_yaml(path: Path, data: Any) -> None:
    """Write ``data`` as block-style YAML (keys in insertion order), atomically (:func:`dolc_gym.io.write_atomic`)."""
    write_atomic(path, yaml.safe_dump(to_jsonable(data), sort_keys=False, default_flow_style=None))

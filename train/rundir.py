"""A run directory of ``dolc-train``: its file names, the manifest that binds them, its identity.

======================  ===================================================================
``config.yaml``         the resolved run: arguments, hyperparameters, env settings, timing
``versions.json``       library versions (provenance)
``agent.json``          the deployed agent: algorithm, base spec, residual settings, the policy's description
``policy.pt``           the policy's weights, tensors only (read with ``torch.load(weights_only=True)``)
``base.npz``            the base controller's checkpoint (:meth:`baselines.agent.Agent.save`)
``manifest.json``       SHA-256 of the files an agent is loaded from (:data:`AGENT_FILES`), checked on load
``train_metrics.csv``   per training trial: executed and greedy metrics
``summary.json``        wall time, steps, the learning curve
======================  ===================================================================

Earlier versions wrote ``model.zip`` (SB3's archive, read only with ``trust_pickle``) and
``base_rlc.npz``. The manifest binds every file that decides what a loaded agent does
(:data:`AGENT_FILES`): an edited, swapped or grafted file is refused with its name. It is an
unkeyed hash: it catches corruption and mix-ups, not a forger who rewrites the manifest too.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from dolc_gym.io import read_json, write_json_atomic

__all__ = ["CONFIG_FILE", "VERSIONS_FILE", "AGENT_FILE", "POLICY_FILE", "BASE_FILE", "MANIFEST_FILE", "METRICS_FILE",
           "SUMMARY_FILE", "MODEL_FILE", "LEGACY_BASE_FILE", "AGENT_FILES", "IDENTITY_FILES", "ManifestError", "write_manifest",
           "verify_manifest", "identity_hash"]

CONFIG_FILE = "config.yaml"
VERSIONS_FILE = "versions.json"
AGENT_FILE = "agent.json"
POLICY_FILE = "policy.pt"
BASE_FILE = "base.npz"
MANIFEST_FILE = "manifest.json"
METRICS_FILE = "train_metrics.csv"
SUMMARY_FILE = "summary.json"
#: SB3 archive of earlier run directories (pickle inside): read only with ``trust_pickle=True``.
MODEL_FILE = "model.zip"
#: The hybrid's base checkpoint in run directories of earlier versions (``base: "rlc"``).
LEGACY_BASE_FILE = "base_rlc.npz"
#: The files that decide what a loaded agent does: bound by the manifest (``model.zip`` is never read
#: once ``agent.json`` describes the policy, which every directory with a manifest does).
AGENT_FILES = (CONFIG_FILE, AGENT_FILE, POLICY_FILE, BASE_FILE, LEGACY_BASE_FILE)
#: What a benchmark unit deploying the run is computed from (:func:`identity_hash`).
IDENTITY_FILES = (*AGENT_FILES, MODEL_FILE)
MANIFEST_FORMAT = 1


class ManifestError(ValueError):
    """A run directory's files do not match its manifest (the message names the file)."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_manifest(run_dir: str | os.PathLike) -> Path:
    """Write ``manifest.json``: the SHA-256 of every :data:`AGENT_FILES` entry present in ``run_dir``."""
    run_dir = Path(run_dir)
    files = {name: _sha256(run_dir / name) for name in AGENT_FILES if (run_dir / name).is_file()}
    return write_json_atomic(run_dir / MANIFEST_FILE, {"format": MANIFEST_FORMAT, "files": files})


def verify_manifest(run_dir: str | os.PathLike, required: bool = True) -> dict[str, str] | None:
    """Check ``run_dir`` against its manifest; returns ``{file: sha256}`` (``None``: no manifest, not required).

    Every file the manifest lists must exist with its hash, and every :data:`AGENT_FILES` entry
    present must be listed (a file added afterwards, e.g. another run's ``base.npz``, is refused).

    Raises:
        ManifestError: a missing (when ``required``) or corrupt manifest, a missing, changed or unlisted file.
    """
    run_dir = Path(run_dir)
    path = run_dir / MANIFEST_FILE
    if not path.is_file():
        if required:
            raise ManifestError(f"{run_dir}: no {MANIFEST_FILE}; the run directory's files are not bound together")
        return None
    try:
        doc: Any = read_json(path)
    except ValueError as exc:
        raise ManifestError(str(exc)) from None
    files = doc.get("files") if isinstance(doc, dict) else None
    if (not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT or not isinstance(files, dict)
            or not all(isinstance(k, str) and k in AGENT_FILES and isinstance(v, str) for k, v in files.items())):
        raise ManifestError(f"{path}: not a manifest of format {MANIFEST_FORMAT} over {list(AGENT_FILES)}")
    for name, sha in files.items():
        if not (run_dir / name).is_file():
            raise ManifestError(f"{run_dir / name}: listed in {MANIFEST_FILE} but missing")
        if _sha256(run_dir / name) != sha:
            raise ManifestError(f"{run_dir / name}: changed since the run wrote it (SHA-256 differs from "
                                f"{MANIFEST_FILE}); retrain, or restore the file")
    extra = [n for n in AGENT_FILES if n not in files and (run_dir / n).is_file()]
    if extra:
        raise ManifestError(f"{run_dir}: {extra} not in {MANIFEST_FILE} (added after the run)")
    return dict(files)


def identity_hash(run_dir: str | os.PathLike | None) -> str | None:
    """A short hash of the :data:`AGENT_FILES` present in ``run_dir`` (names and bytes): what a
    benchmark unit that deploys this run is computed from."""
    if run_dir is None:
        return None
    h = hashlib.sha256()
    for name in IDENTITY_FILES:
        path = Path(run_dir) / name
        if path.is_file():
            h.update(name.encode())
            h.update(_sha256(path).encode())
    return h.hexdigest()[:16]

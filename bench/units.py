"""Units of work and the results folder: identity, checksums, verification, lock and marker.

A **unit** is the result of one method (at one control rate) on one scenario and one seed: its
``n_trials`` per-trial metric dicts. It is stored as ``units/<method>__<scenario>__seed<s>.json``::

    {"format": "dolc-bench-unit/1",
     "identity": {"method": "rlc@1kHz", "scenario": "nominal", "seed": 0, "n_trials": 20,
                  "settings": <hash of the env settings of this method>, "code": <hash of the source>,
                  "versions": {...}},
     "wall_s": 0.41, "trials": [...], "checksum": <sha256 of the three entries above>}

:func:`load_unit` accepts a file only if it parses, carries the expected identity (method,
scenario, seed, trial count, settings, code and library versions) and its checksum matches;
anything else is *invalid* and named, never mixed into a table. The checksum is an unkeyed
SHA-256: it catches corruption and edits, not a forger who recomputes it after an edit (a results
folder is as trustworthy as whoever could write to it). A results folder holds a marker (:data:`MARKER`) that says
dolc-bench made it (``--overwrite`` deletes nothing else) and, while a run writes to it, a lock
(:class:`FolderLock`, an OS file lock released when the process ends, even by SIGKILL).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
from pathlib import Path
from typing import Any

from dolc_gym.io import json_bytes, read_json, to_jsonable, write_json_atomic
from dolc_gym.results.provenance import versions

__all__ = ["UNIT_FORMAT", "MARKER", "DEFAULT_TASK", "track_key", "split_track", "unit_path", "unit_record", "load_unit", "settings_hash", "code_hash",
           "FolderLock", "FolderError", "prepare_folder", "check_name"]

UNIT_FORMAT = "dolc-bench-unit/1"
#: File that marks a folder as made by dolc-bench.
MARKER = ".dolc-bench-results"
LOCK = ".dolc-bench.lock"  # suffix of the sibling lock file ``.<name>.dolc-bench.lock``
_ROOT = Path(__file__).resolve().parent.parent
_SOURCES = ("dolc_gym", "baselines", "train", "bench")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class FolderError(RuntimeError):
    """The results folder cannot be used as asked (exists, foreign, locked, other settings)."""


def settings_hash(settings: dict[str, Any]) -> str:
    """A short hash of JSON-serialisable settings (key order does not matter)."""
    return hashlib.sha256(json_bytes(settings)).hexdigest()[:16]


def code_hash() -> str:
    """A hash of the project's source (every ``.py`` and ``.yml`` of its packages): any code change shows."""
    h = hashlib.sha256()
    for pkg in _SOURCES:
        for path in sorted((_ROOT / pkg).rglob("*")):
            if path.suffix in (".py", ".yml") and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(_ROOT)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()[:16]


#: The task of a track named by its scenario alone: the paper's circle with its defaults.
DEFAULT_TASK = "circle"
_TRACK_SEP = "|"


def track_key(task: str, scenario: str) -> str:
    """The name of one task (its label) under one scenario in units and items: the scenario alone for
    the paper's circle (so units from before tasks had names keep their identity), else ``task|scenario``."""
    return scenario if task == DEFAULT_TASK else f"{task}{_TRACK_SEP}{scenario}"


def split_track(track: str) -> tuple[str, str]:
    """``(task label, scenario)`` of a :func:`track_key`."""
    task, sep, scenario = track.rpartition(_TRACK_SEP)
    return (task, scenario) if sep else (DEFAULT_TASK, track)


def unit_path(units: Path, method: str, scenario: str, seed: int) -> Path:
    """The file of one unit."""
    safe = lambda s: re.sub(r"[^A-Za-z0-9._-]", "_", s.replace("+", "_").replace("@", "_at_"))  # noqa: E731
    return Path(units) / f"{safe(method)}__{safe(scenario)}__seed{int(seed)}.json"


def unit_record(identity: dict[str, Any], trials: list[dict[str, Any]], wall_s: float) -> dict[str, Any]:
    """The stored form of a unit, with its checksum."""
    body = {"format": UNIT_FORMAT, "identity": identity, "wall_s": float(wall_s), "trials": to_jsonable(trials)}
    return {**body, "checksum": hashlib.sha256(json_bytes(body)).hexdigest()}


def load_unit(path: Path, expected: dict[str, Any]) -> tuple[dict[str, Any] | None, str | None]:
    """``(record, None)`` if ``path`` is a valid unit with the ``expected`` identity entries, else
    ``(None, reason)``; a missing file is ``(None, "missing")``."""
    if not path.exists():
        return None, "missing"
    try:
        rec = read_json(path)
    except ValueError as exc:
        return None, f"unreadable ({exc})"
    if not isinstance(rec, dict) or rec.get("format") != UNIT_FORMAT:
        return None, f"not a {UNIT_FORMAT} file"
    body = {k: rec.get(k) for k in ("format", "identity", "wall_s", "trials")}
    try:
        ok = hashlib.sha256(json_bytes(body)).hexdigest() == rec.get("checksum")
    except (TypeError, ValueError):
        ok = False
    if not ok:
        return None, "checksum mismatch (edited or corrupt)"
    ident = rec["identity"] if isinstance(rec["identity"], dict) else {}
    for key, want in expected.items():
        if ident.get(key) != want:
            return None, f"{key} is {ident.get(key)!r}, expected {want!r}"
    trials = rec["trials"]
    if not isinstance(trials, list) or len(trials) != expected.get("n_trials", len(trials or [])):
        return None, f"holds {len(trials) if isinstance(trials, list) else 'no'} trials"
    return rec, None


def check_name(name: str) -> str:
    """A results-folder name: one path component of letters, digits, ``.``, ``_``, ``-``."""
    if not isinstance(name, str) or not _NAME.fullmatch(name) or name in (".", ".."):
        raise FolderError(f"--name must be a plain folder name (letters, digits, '.', '_', '-'), got {name!r}")
    return name


class FolderLock:
    """An exclusive OS lock (:mod:`filelock`) for the lifetime of a run on the results folder ``parent/name``.

    The lock file is the sibling ``parent/.name.dolc-bench.lock``, outside the folder, so it
    exists before the folder is made and survives ``--overwrite`` deleting it: take the lock
    *before* :func:`prepare_folder`.
    """

    def __init__(self, folder: Path) -> None:
        folder = Path(folder).resolve()  # one lock per folder, however it is spelt (symlinks, "..")
        self.folder = folder
        self.path = folder.parent / f".{folder.name}{LOCK}"
        self._lock: Any = None

    def acquire(self) -> "FolderLock":
        """Take the lock or raise :class:`FolderError` if another run holds it."""
        import filelock

        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            lock = filelock.FileLock(self.path, timeout=0)
            lock.acquire()
        except filelock.Timeout:
            raise FolderError(f"{self.folder} is in use by another dolc-bench run (lock {self.path})") from None
        except OSError as exc:  # e.g. --results-dir is a file, or not writable
            raise FolderError(f"cannot make the results folder {self.folder} (lock file {self.path}): "
                              f"{exc.strerror or exc}") from None
        self._lock = lock
        with contextlib.suppress(OSError):  # who holds it, for a person looking (not needed by the lock)
            self.path.write_text(f"{os.getpid()}\n")
        return self

    def release(self) -> None:
        """Release the lock (the file stays; it is harmless)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


def prepare_folder(out: Path, resume: bool, overwrite: bool) -> str:
    """Make ``out`` ready for a run; returns ``"new"``, ``"resume"`` or ``"overwrite"``.

    An existing non-empty folder needs ``resume`` or ``overwrite``; ``overwrite`` deletes it only
    if it carries dolc-bench's marker (a folder dolc-bench did not make is never deleted). The
    caller holds the folder's :class:`FolderLock`.
    """
    out = Path(out).resolve()  # through a symlink: the folder it names (which --overwrite may replace)
    mode = "new"
    if out.exists() and not out.is_dir():
        raise FolderError(f"{out} exists and is not a folder")
    if out.exists() and any(out.iterdir()):
        marked = (out / MARKER).is_file()
        if overwrite:
            if not marked:
                raise FolderError(f"{out} was not made by dolc-bench (no {MARKER} marker): refusing to delete it; "
                                  "choose another --name or --results-dir")
            shutil.rmtree(out)
            mode = "overwrite"
        elif resume:
            if not marked:
                raise FolderError(f"{out} was not made by dolc-bench (no {MARKER} marker): cannot resume into it")
            mode = "resume"
        else:
            raise FolderError(f"{out} already exists; pass --resume to continue it or --overwrite to replace it")
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not (out / MARKER).exists():
            write_json_atomic(out / MARKER, {"made_by": "dolc-bench", "versions": versions()})
    except OSError as exc:  # e.g. --results-dir is a file, or not writable
        raise FolderError(f"cannot make the results folder {out}: {exc.strerror or exc}") from None
    return mode

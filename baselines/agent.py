"""The agent protocol every controller of the project implements, with pickle-free checkpoints.

A trial, as the runner drives it::

    obs, info = env.reset(...)
    agent.begin_trial(info)                 # reset info: steps_per_trial, control_dt_s, period_s, ...
    while not done:
        tau_ff = agent.act(obs, info)       # feed-forward torque (N m), shape (2,)
        obs, reward, terminated, truncated, info = env.step(tau_ff)
    agent.end_trial(obs, info)              # info["trial_metrics"] of the finished trial

Learning memory lives in the agent and persists across trials; the environment stays resettable
and deterministic.

Each controller class declares once what the rest of the project needs to know of it (class
attributes :attr:`Agent.key`, :attr:`~Agent.label`, :attr:`~Agent.learns`, :attr:`~Agent.needs_env`,
:attr:`~Agent.privileged`, :attr:`~Agent.variants`) and is added to :data:`CONTROLLERS` by the
:func:`register` decorator: that one registry serves the benchmark's methods, the residual's bases
and the checkpoint loader. Adding a controller is its file plus one import line in
``baselines/__init__.py``. Checkpoints are one ``.npz`` file holding the agent's arrays and a JSON
metadata entry (class, format version, constructor settings, scalars), read with
``allow_pickle=False`` and validated on load.
"""

from __future__ import annotations

import json
import math
import os
import re
import zipfile
import zlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from dataclasses import field as _field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np

from dolc_gym.io import to_jsonable, write_atomic

__all__ = ["Agent", "FusedPlan", "CheckpointError", "TrialTiming", "Variant", "CONTROLLERS", "register", "controller",
           "memory_state", "restore_memory", "trial_memory", "resample_memory", "follow_reference", "refuse_new_reference"]

FORMAT_VERSION = 1
_META_KEY = "__meta_json__"


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, corrupt, or does not match the agent or environment."""


#: Reset-info entries (besides the timing) a time-indexed memory depends on, when the env reports
#: them (:func:`dolc_gym.envs.two_link_dob.learning_settings`): recorded in checkpoints and compared.
SETTING_KEYS = ("time_law", "task", "sim_dt_s", "frame_skip", "gains", "dob")


def _same(a: Any, b: Any) -> bool:
    """Equality of JSON-like values, floats to a relative 1e-9."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)
    return a == b


#: The settings that change with the reference (``reference_shift``), besides period and length.
_REFERENCE_KEYS = ("time_law", "task")


def resample_memory(memory: np.ndarray, n: int) -> np.ndarray:
    """A periodic memory ``(..., m, 2)`` indexed by agent step (sample ``i`` at phase ``i / m`` of
    the trial) resampled to ``n`` steps by linear interpolation in the phase, ``(..., n, 2)``."""
    m = memory.shape[-2]
    if m == n:
        return memory
    old, new = np.arange(m) / m, np.arange(n) / n
    flat = memory.reshape(-1, m, 2)
    out = np.stack([[np.interp(new, old, arm[:, j], period=1.0) for j in range(2)] for arm in flat], axis=0)
    return np.ascontiguousarray(np.swapaxes(out, 1, 2).reshape(*memory.shape[:-2], n, 2))


def follow_reference(agent: "Agent", timing: TrialTiming, mismatch: str) -> None:
    """What a learner with a time-indexed ``memory`` does when the trial's settings change: a new
    reference only (``reference_shift``: task, period, trial length) resamples the memory over the
    phase (:func:`resample_memory`); anything else, or a memory from a checkpoint, is refused
    (:meth:`TrialTiming.refuse`)."""
    assert agent.timing is not None  # Agent.begin_trial calls _check_timing only with a timing to compare against
    if agent.timing.from_checkpoint or not agent.timing.new_reference(timing):
        agent.timing.refuse(timing, mismatch)
    memory = getattr(agent, "memory", None)
    if memory is not None:
        agent.memory = resample_memory(memory, timing.steps_per_trial)


def refuse_new_reference(agent: "Agent", info: dict[str, Any]) -> None:
    """Raise ``ValueError`` if ``agent``, built for the reference of task ``agent.task_label``, is
    asked to act in a trial of another (``info["task"]``, e.g. under ``reference_shift``)."""
    built, now = getattr(agent, "task_label", None), info.get("task")
    if built is not None and now is not None and now != built:
        raise ValueError(f"{type(agent).__name__} is built from the reference of {built} and cannot follow a changed "
                         f"one ({now}); build it for each reference")


class TrialTiming:
    """Timing (and learning-relevant settings) of the trials an agent acts in, from the reset ``info``.

    Attributes:
        steps_per_trial, control_dt_s (s), period_s (s), reset_mode: the trial timing.
        settings: the entries of :data:`SETTING_KEYS` the env reported (JSON form).
        from_checkpoint: whether this was restored from a checkpoint (then a mismatch with the env
            raises :class:`CheckpointError`).
    """

    def __init__(self, steps_per_trial: int, control_dt_s: float, period_s: float, reset_mode: str = "identical",
                 settings: dict[str, Any] | None = None, from_checkpoint: bool = False):
        self.steps_per_trial = int(steps_per_trial)
        self.control_dt_s = float(control_dt_s)
        self.period_s = float(period_s)
        self.reset_mode = str(reset_mode)
        self.settings = to_jsonable(dict(settings or {}), nonfinite="keep")
        self.from_checkpoint = bool(from_checkpoint)

    @classmethod
    def from_info(cls, info: dict[str, Any]) -> "TrialTiming":
        """Build from a reset ``info`` of :class:`dolc_gym.envs.TwoLinkDOBEnv`."""
        try:
            return cls(info["steps_per_trial"], info["control_dt_s"], info["period_s"], info.get("reset_mode", "identical"),
                       {k: info[k] for k in SETTING_KEYS if k in info})
        except KeyError as exc:
            raise KeyError(f"begin_trial() needs the env's reset info; missing {exc}") from None

    def mismatch(self, other: "TrialTiming") -> str | None:
        """The first setting in which ``other`` differs, as ``"name a (here) vs b (other)"``, or ``None``.

        Settings of :data:`SETTING_KEYS` are compared only when both sides know them.
        """
        pairs = [("steps_per_trial", self.steps_per_trial, other.steps_per_trial),
                 ("period_s", self.period_s, other.period_s), ("control_dt_s", self.control_dt_s, other.control_dt_s),
                 ("reset_mode", self.reset_mode, other.reset_mode)]
        pairs += [(k, self.settings[k], other.settings[k]) for k in SETTING_KEYS
                  if k in self.settings and k in other.settings]
        for name, a, b in pairs:
            if not _same(a, b):
                return f"{name} {a!r} vs {b!r}"
        return None

    def new_reference(self, other: "TrialTiming") -> bool:
        """Whether ``other`` differs from this timing in its reference only (task, period and
        trial length), with the same rates, gains and observer: a memory indexed by the phase
        ``t / T`` then carries over (:func:`resample_memory`)."""
        return all(_same(getattr(self, k), getattr(other, k)) for k in ("control_dt_s", "reset_mode")) and all(
            _same(self.settings[k], other.settings[k]) for k in SETTING_KEYS
            if k not in _REFERENCE_KEYS and k in self.settings and k in other.settings)

    def refuse(self, other: "TrialTiming", mismatch: str) -> None:
        """Raise: a memory learnt under these settings cannot be used under ``other``'s.

        :class:`CheckpointError` if this timing came from a checkpoint, else ``ValueError``.
        """
        origin = "the checkpoint's memory was learnt" if self.from_checkpoint else "the memory was learnt"
        msg = (f"{origin} with other settings than the env's: {mismatch} (memory vs env; "
               f"{self.steps_per_trial} steps of T={self.period_s} s, the memory is indexed by time-in-trial)")
        raise (CheckpointError if self.from_checkpoint else ValueError)(msg)


class FusedPlan:
    """The per-step work of an agent for the compiled loop (:meth:`Agent.fused_plan`).

    Attributes:
        table: ``(B, n, 2)`` feed-forward of every agent step (N m), C-contiguous float64; with
            ``gain`` it is the learner's memory, updated in place by eq. (16) as each ``r`` is
            measured.
        gain: ``(B, 2)`` or ``(2,)`` learning gain ``Kl`` for the literal eq. (16), or ``None``
            (the table is only read).
        log: whether the agent needs the observed ``e``, ``de`` of every sample.
    """

    def __init__(self, table: np.ndarray, gain: np.ndarray | None = None, log: bool = False) -> None:
        self.table, self.gain, self.log = table, gain, bool(log)


@dataclass(frozen=True)
class Variant:
    """Another benchmark method of the same class: its label, constructor and env settings."""

    label: str
    kwargs: dict[str, Any] = _field(default_factory=dict)
    env: dict[str, Any] = _field(default_factory=dict)


class Agent(ABC):
    """Base class of the project's controllers (see the module docstring).

    Subclasses implement :meth:`act` and, if they learn, :meth:`end_trial`, :meth:`state_dict` and
    :meth:`load_state_dict`; :meth:`config` returns the constructor settings used to rebuild them.
    """

    #: The one name of the controller: benchmark method, residual base, run directories, tables.
    key: ClassVar[str] = "agent"
    #: A readable description (the benchmark's ``--list``).
    label: ClassVar[str] = ""
    #: Has a memory learnt across trials (a checkpoint holds it; parallel envs would split it).
    learns: ClassVar[bool] = False
    #: Built from the env it acts in, ``cls.from_env(env, **kwargs)`` (one env per seed).
    needs_env: ClassVar[bool] = False
    #: Reads the true plant: runs under the ``sim`` protocol only, and its rows say so.
    privileged: ClassVar[bool] = False
    #: Further benchmark methods of the class, ``{method key: Variant}`` (e.g. ``rlc_filtered``).
    variants: ClassVar[dict[str, Variant]] = {}

    def __init__(self) -> None:
        self._name: str | None = None
        self.timing: TrialTiming | None = None
        self.step_index = 0
        self.trials_seen = 0
        #: Whether the last :meth:`end_trial` discarded the trial and kept (rolled back) the memory
        #: it started with, as after a diverged trial: a bool, or ``(B,)`` bools for a batch.
        self.memory_restored: Any = False

    @classmethod
    def build(cls, env: Any = None, **kwargs: Any) -> "Agent":
        """A fresh agent with constructor settings ``kwargs``: ``cls.from_env(env, **kwargs)`` if it
        :attr:`needs_env`, else ``cls(**kwargs)``.

        Raises:
            ValueError: a class that needs the env, built without one.
        """
        if not cls.needs_env:
            return cls(**kwargs)
        if env is None:
            raise ValueError(f"{cls.__name__} reads the env it acts in; build it with the env")
        return cls.from_env(env, **kwargs)  # type: ignore[attr-defined]

    @property
    def name(self) -> str:
        """This agent's display name: :attr:`key` unless set (``frozen_rlc``, ``sac_residual_fb_dob``)."""
        return getattr(self, "_name", None) or type(self).key

    @name.setter
    def name(self, value: str) -> None:
        self._name = str(value)

    # -- trial protocol -------------------------------------------------------------------------
    def begin_trial(self, info: dict[str, Any]) -> None:
        """Start a trial; ``info`` is the env's reset info."""
        timing = TrialTiming.from_info(info)
        if self.timing is not None:
            mismatch = self.timing.mismatch(timing)
            if mismatch is not None:
                self._check_timing(timing, mismatch)
        self.timing = timing
        self.step_index = 0

    def _check_timing(self, timing: TrialTiming, mismatch: str) -> None:
        """Called when the trial timing or settings change (``mismatch`` names the first difference);
        learners with a memory refuse (override, e.g. with ``self.timing.refuse(timing, mismatch)``)."""

    @abstractmethod
    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Feed-forward torque (N m, shape ``(2,)``) for the observation at the current step."""

    # -- fused path: the per-step work inside the compiled loop ---------------------------------
    def fused_plan(self) -> "FusedPlan | None":
        """After :meth:`begin_trial` on a vector env: what the compiled loop should do per step in
        place of :meth:`act` (:class:`FusedPlan`), or ``None`` if this agent needs the step API."""
        return None

    def fused_replay(self, log: np.ndarray | None) -> None:
        """After a fused trial, bring the agent to where :meth:`act` calls would have left it
        (``log``: the observed ``e``, ``de`` of samples ``0..n``, if the plan asked for it); then
        :meth:`end_trial` runs as usual."""
        raise NotImplementedError(f"{type(self).__name__} has no fused path")

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Finish a trial (``info`` holds ``trial_metrics``); learners update their memory here."""
        self.trials_seen += 1
        self.memory_restored = False

    # -- state ----------------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        """Constructor keyword arguments (JSON-serialisable) that rebuild this agent."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        """Learned state: NumPy arrays and JSON-serialisable scalars."""
        return {"trials_seen": self.trials_seen}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (validated)."""
        self.trials_seen = int(state.get("trials_seen", 0))

    # -- files ----------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write a checkpoint (``.npz`` with arrays and JSON metadata, no pickle); returns the path.

        The file is written to a temporary file in the same folder and moved into place, so a
        failure leaves neither a partial checkpoint nor a temporary file behind.

        Raises:
            CheckpointError: ``path`` is a directory.
        """
        path = Path(path)
        if path.is_dir():
            raise CheckpointError(f"cannot write a checkpoint to {path}: it is a directory; give a file path "
                                  f"such as {path / (self.name + '.npz')}")
        state = self.state_dict()
        arrays = {k: np.asarray(v) for k, v in state.items() if isinstance(v, np.ndarray)}
        scalars = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
        meta = {"format_version": FORMAT_VERSION, "class": type(self).__name__, "name": self.name,
                "config": self.config(), "scalars": scalars, "arrays": sorted(arrays),
                "shapes": {k: list(a.shape) for k, a in arrays.items()},
                "dtypes": {k: a.dtype.str for k, a in arrays.items()}}
        payload = dict(arrays)
        payload[_META_KEY] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        def savez(tmp: Path) -> None:
            with open(tmp, "xb") as fh:  # a file object: np.savez would append ".npz" to a path
                # numpy's stub has `allow_pickle: bool` beside `**kwds`, and mypy checks **payload against both
                np.savez(fh, **payload)  # type: ignore[arg-type]

        return write_atomic(path, savez)

    @classmethod
    def load(cls, path: str | os.PathLike, max_bytes: int | None = None) -> "Agent":
        """Rebuild an agent of this class from a checkpoint written by :meth:`save`.

        Before anything is decompressed, the zip members are checked: only ``<name>.npy`` members,
        each array declared in the metadata, declared sizes within ``max_bytes`` in total (default
        :data:`MAX_CHECKPOINT_BYTES`), no member compressed more than :data:`MAX_COMPRESSION_RATIO`
        times, numeric dtypes only (no object arrays), and each ``.npy`` header's shape consistent
        with the member's size; shapes and dtypes must match the metadata.

        Raises:
            CheckpointError: unreadable, oversized or corrupt file, wrong class or version, bad arrays.
        """
        path = Path(path)
        limit = MAX_CHECKPOINT_BYTES if max_bytes is None else int(max_bytes)
        meta, files = _read_checkpoint(path, limit)
        if meta.get("format_version") != FORMAT_VERSION:
            raise CheckpointError(f"{path}: format version {meta.get('format_version')!r}, expected {FORMAT_VERSION}")
        if meta.get("class") != cls.__name__:
            raise CheckpointError(f"{path}: holds a {meta.get('class')!r}, not a {cls.__name__}")
        for k, a in files.items():
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise CheckpointError(f"{path}: array {k!r} has non-finite values")
        config, scalars = meta.get("config", {}), meta.get("scalars", {})
        if not isinstance(config, dict) or not isinstance(scalars, dict):
            raise CheckpointError(f"{path}: corrupt metadata (config and scalars must be dicts)")
        try:
            agent = cls(**config)
            agent.load_state_dict({**scalars, **files})
        except (TypeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{path}: does not fit {cls.__name__}: {exc}") from exc
        for key, field, value in (("shapes", "shape", lambda a: list(a.shape)), ("dtypes", "dtype", lambda a: a.dtype.str)):
            recorded = meta.get(key)
            if recorded is None:  # older checkpoints record neither
                continue
            if not isinstance(recorded, dict) or set(recorded) != set(files):
                raise CheckpointError(f"{path}: metadata {key} {recorded!r} do not list the arrays {sorted(files)}")
            for k, a in files.items():
                if value(a) != recorded[k]:
                    raise CheckpointError(f"{path}: array {k!r} has {field} {value(a)}, the metadata records {recorded[k]}")
        return agent


#: Largest total uncompressed size of a checkpoint's members that :meth:`Agent.load` reads (bytes).
MAX_CHECKPOINT_BYTES = 1 << 30
#: Largest uncompressed/compressed size ratio of a checkpoint member above 1 MiB (zip-bomb guard).
MAX_COMPRESSION_RATIO = 100
_ARRAY_KINDS = "biuf"  # bool, signed and unsigned integers, floats


def _read_checkpoint(path: Path, max_bytes: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(metadata, arrays)`` of a checkpoint, checked member by member before decompression."""
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            names = [i.filename for i in infos]
            if len(set(names)) != len(names):
                raise CheckpointError(f"{path}: duplicate zip members in {names}")
            total = 0
            for i in infos:
                key = i.filename[:-4]
                if not i.filename.endswith(".npy") or not (key == _META_KEY or key.isidentifier()):
                    raise CheckpointError(f"{path}: unexpected member {i.filename!r}; a checkpoint holds only "
                                          "<name>.npy arrays")
                if i.file_size > max_bytes:
                    raise CheckpointError(f"{path}: member {i.filename!r} declares {i.file_size} bytes uncompressed, "
                                          f"above the limit of {max_bytes} bytes (max_bytes)")
                if i.file_size > (1 << 20) and i.file_size > MAX_COMPRESSION_RATIO * max(i.compress_size, 1):
                    raise CheckpointError(f"{path}: member {i.filename!r} expands {i.file_size / max(i.compress_size, 1):.0f}x "
                                          f"({i.compress_size} -> {i.file_size} bytes), above the compression ratio "
                                          f"limit {MAX_COMPRESSION_RATIO}; refusing a possible zip bomb")
                total += i.file_size
            if total > max_bytes:
                raise CheckpointError(f"{path}: members declare {total} bytes uncompressed in total, above the limit "
                                      f"of {max_bytes} bytes (max_bytes)")
            by_key = {i.filename[:-4]: i for i in infos}
            if _META_KEY not in by_key:
                raise CheckpointError(f"{path}: no metadata entry; not written by Agent.save()")
            raw = _read_member(zf, by_key.pop(_META_KEY), path)
            if raw.dtype != np.uint8 or raw.ndim != 1:
                raise CheckpointError(f"{path}: corrupt metadata entry (dtype {raw.dtype}, shape {raw.shape})")
            try:
                meta = json.loads(raw.tobytes().decode())
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise CheckpointError(f"{path}: corrupt metadata ({exc})") from exc
            if not isinstance(meta, dict):
                raise CheckpointError(f"{path}: corrupt metadata (not a JSON object)")
            listed = meta.get("arrays", [])
            if not isinstance(listed, list) or sorted(by_key) != sorted(listed):
                raise CheckpointError(f"{path}: arrays {sorted(by_key)} do not match the metadata {listed!r}")
            files = {k: _read_member(zf, i, path) for k, i in by_key.items()}
    except FileNotFoundError:
        raise
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, NotImplementedError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a readable agent checkpoint ({exc})") from exc
    return meta, files


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path) -> np.ndarray:
    """One ``.npy`` member: header checked (numeric dtype, size matching the shape), then read."""
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise CheckpointError(f"{path}: member {info.filename!r} has unsupported .npy version {version}")
        header = fh.tell()
    if dtype.hasobject or dtype.kind not in _ARRAY_KINDS or dtype.fields is not None:
        raise CheckpointError(f"{path}: array {info.filename[:-4]!r} has dtype {dtype}; checkpoints hold only "
                              "bool, integer or float arrays")
    if header + math.prod(shape) * dtype.itemsize != info.file_size:
        raise CheckpointError(f"{path}: array {info.filename[:-4]!r} declares shape {shape} of {dtype}, which does "
                              f"not match its {info.file_size}-byte member")
    with zf.open(info) as fh:
        return np.lib.format.read_array(fh, allow_pickle=False)


def trial_memory(memory: np.ndarray | None, info: dict[str, Any], steps_per_trial: int) -> np.ndarray:
    """The memory for the trial starting with reset ``info``: zeros ``(n, 2)`` (or ``(B, n, 2)``
    for a vector env, ``info["num_envs"] = B``) on the first trial, else ``memory`` after checking
    that its shape still fits the env."""
    n = int(steps_per_trial)
    shape = (n, 2) if info.get("num_envs") is None else (int(info["num_envs"]), n, 2)
    if memory is None:
        return np.zeros(shape)
    if memory.shape != shape:
        raise ValueError(f"memory has shape {memory.shape} (steps per trial x joints, or batch x ...), "
                         f"the env needs {shape}")
    return memory


def memory_state(memory: np.ndarray | None, timing: TrialTiming | None) -> dict[str, Any]:
    """The checkpoint entries of a time-indexed learning memory ``(n, 2)`` or ``(B, n, 2)``."""
    if memory is None:
        return {}
    assert timing is not None  # a memory is allocated (begin_trial) or restored together with its timing
    return {"memory": memory.copy(), "steps_per_trial": timing.steps_per_trial, "control_dt_s": timing.control_dt_s,
            "period_s": timing.period_s, "reset_mode": timing.reset_mode, "env_settings": dict(timing.settings)}


def restore_memory(state: dict[str, Any]) -> tuple[np.ndarray | None, TrialTiming | None]:
    """Validate and return ``(memory, timing)`` from :func:`memory_state` entries.

    The returned timing is marked ``from_checkpoint``: the next ``begin_trial`` compares it (and the
    recorded ``env_settings``) with the env's reset info and raises :class:`CheckpointError` naming
    the first mismatching setting.

    Raises:
        ValueError: a memory that is not ``(n, 2)``/``(B, n, 2)``, non-finite, or whose length does
            not match ``period_s / control_dt_s`` (or ``steps_per_trial``); malformed settings.
    """
    mem = state.get("memory")
    if mem is None:
        return None, None
    mem = np.asarray(mem, dtype=np.float64)
    if mem.ndim not in (2, 3) or mem.shape[-1] != 2 or 0 in mem.shape:
        raise ValueError(f"memory must have shape (n, 2) or (B, n, 2), got {mem.shape}")
    if not np.all(np.isfinite(mem)):
        raise ValueError("memory has non-finite values")
    dt, period = float(state["control_dt_s"]), float(state["period_s"])
    if not (math.isfinite(dt) and dt > 0 and math.isfinite(period) and period > 0):
        raise ValueError(f"control_dt_s and period_s must be positive, got {dt!r}, {period!r}")
    n = round(period / dt)
    if n != mem.shape[-2] or abs(n * dt - period) > 1e-9 * period:
        raise ValueError(f"memory has {mem.shape[-2]} steps but period/control_dt gives {period / dt:g}")
    steps = state.get("steps_per_trial", n)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps != n:
        raise ValueError(f"steps_per_trial {steps!r} does not match the memory's {n} steps")
    reset_mode = state.get("reset_mode", "identical")
    if not isinstance(reset_mode, str):
        raise ValueError(f"reset_mode must be a string, got {reset_mode!r}")
    settings = state.get("env_settings", {})
    if not isinstance(settings, dict) or not set(settings) <= set(SETTING_KEYS):
        raise ValueError(f"env_settings must be a dict with keys from {list(SETTING_KEYS)}, got {settings!r}")
    return mem.copy(), TrialTiming(n, dt, period, reset_mode, settings, from_checkpoint=True)


#: The registered controllers, ``{key: class}`` (:func:`register`).
CONTROLLERS: dict[str, type[Agent]] = {}
_A = TypeVar("_A", bound=type[Agent])
_KEY = re.compile(r"^[a-z][a-z0-9_]*$")


def register(cls: _A) -> _A:
    """Class decorator: add a controller to :data:`CONTROLLERS` under its :attr:`Agent.key`.

    Raises:
        ValueError: a key (or variant key) that is not ``[a-z][a-z0-9_]*``, or is taken by another class.
    """
    keys = [cls.key, *cls.variants]
    taken = {k: c for c in CONTROLLERS.values() if c is not cls for k in [c.key, *c.variants]}
    for k in keys:
        if not _KEY.match(k):
            raise ValueError(f"{cls.__name__}: key {k!r} must be lower-case letters, digits and '_'")
        if k in taken:
            raise ValueError(f"{cls.__name__}: key {k!r} is {taken[k].__name__}'s")
    if not cls.label:
        raise ValueError(f"{cls.__name__}: a registered controller declares a label")
    CONTROLLERS[cls.key] = cls
    return cls


def controller(name: str) -> type[Agent]:
    """The registered class of a key or class name (``"rlc"`` or ``"RepetitiveLearningController"``).

    Raises:
        KeyError: neither (the message lists the keys).
    """
    if name in CONTROLLERS:
        return CONTROLLERS[name]
    for cls in CONTROLLERS.values():
        if cls.__name__ == name:
            return cls
    raise KeyError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLERS)}")

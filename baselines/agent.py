"""The agent protocol every controller of the project implements, with pickle-free checkpoints.

A trial, as the runner drives it::

    obs, info = env.reset(...)
    agent.begin_trial(info)                 # reset info: steps_per_trial, control_dt_s, period_s, ...
    while not done:
        tau_ff = agent.act(obs, info)       # feed-forward torque (N m), shape (2,)
        obs, reward, terminated, truncated, info = env.step(tau_ff)
    agent.end_trial(obs, info)              # info["trial_metrics"] of the finished trial

Learning memory lives in the agent and persists across trials; the environment stays resettable
and deterministic. Checkpoints are one ``.npz`` file holding the agent's arrays and a JSON
metadata entry (class, format version, constructor settings, scalars), read with
``allow_pickle=False`` and validated on load.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

__all__ = ["Agent", "CheckpointError", "TrialTiming", "memory_state", "restore_memory", "trial_memory"]

FORMAT_VERSION = 1
_META_KEY = "__meta_json__"


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, corrupt, or does not match the agent or environment."""


class TrialTiming:
    """Timing of the trials an agent is acting in, read from the env's reset ``info``."""

    def __init__(self, steps_per_trial: int, control_dt_s: float, period_s: float, reset_mode: str = "identical"):
        self.steps_per_trial = int(steps_per_trial)
        self.control_dt_s = float(control_dt_s)
        self.period_s = float(period_s)
        self.reset_mode = str(reset_mode)

    @classmethod
    def from_info(cls, info: dict[str, Any]) -> "TrialTiming":
        """Build from a reset ``info`` of :class:`dolc_gym.envs.TwoLinkDOBEnv`."""
        try:
            return cls(info["steps_per_trial"], info["control_dt_s"], info["period_s"], info.get("reset_mode", "identical"))
        except KeyError as exc:
            raise KeyError(f"begin_trial() needs the env's reset info; missing {exc}") from None


class Agent(ABC):
    """Base class of the project's controllers (see the module docstring).

    Subclasses implement :meth:`act` and, if they learn, :meth:`end_trial`, :meth:`state_dict` and
    :meth:`load_state_dict`; :meth:`config` returns the constructor settings used to rebuild them.
    """

    name: ClassVar[str] = "agent"

    def __init__(self) -> None:
        self.timing: TrialTiming | None = None
        self.step_index = 0
        self.trials_seen = 0
        #: Whether the last :meth:`end_trial` discarded the trial and kept (rolled back) the memory
        #: it started with, as after a diverged trial: a bool, or ``(B,)`` bools for a batch.
        self.memory_restored: Any = False

    # -- trial protocol -------------------------------------------------------------------------
    def begin_trial(self, info: dict[str, Any]) -> None:
        """Start a trial; ``info`` is the env's reset info."""
        timing = TrialTiming.from_info(info)
        if self.timing is not None and (timing.steps_per_trial, timing.period_s) != (
                self.timing.steps_per_trial, self.timing.period_s):
            self._check_timing(timing)
        self.timing = timing
        self.step_index = 0

    def _check_timing(self, timing: TrialTiming) -> None:
        """Called when the trial timing changes; learners with memory refuse (override)."""

    @abstractmethod
    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Feed-forward torque (N m, shape ``(2,)``) for the observation at the current step."""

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
        """Write a checkpoint (``.npz`` with arrays and JSON metadata, no pickle); returns the path."""
        path = Path(path)
        state = self.state_dict()
        arrays = {k: np.asarray(v) for k, v in state.items() if isinstance(v, np.ndarray)}
        scalars = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
        meta = {"format_version": FORMAT_VERSION, "class": type(self).__name__, "name": self.name,
                "config": self.config(), "scalars": scalars, "arrays": sorted(arrays)}
        payload = dict(arrays)
        payload[_META_KEY] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(fh, **payload)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Agent":
        """Rebuild an agent of this class from a checkpoint written by :meth:`save`.

        Raises:
            CheckpointError: unreadable or corrupt file, wrong class or version, bad arrays.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                files = {k: data[k] for k in data.files}
        except FileNotFoundError:
            raise
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
            raise CheckpointError(f"{path}: not a readable agent checkpoint ({exc})") from exc
        if _META_KEY not in files:
            raise CheckpointError(f"{path}: no metadata entry; not written by Agent.save()")
        try:
            meta = json.loads(files.pop(_META_KEY).tobytes().decode())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CheckpointError(f"{path}: corrupt metadata ({exc})") from exc
        if meta.get("format_version") != FORMAT_VERSION:
            raise CheckpointError(f"{path}: format version {meta.get('format_version')!r}, expected {FORMAT_VERSION}")
        if meta.get("class") != cls.__name__:
            raise CheckpointError(f"{path}: holds a {meta.get('class')!r}, not a {cls.__name__}")
        if sorted(files) != sorted(meta.get("arrays", [])):
            raise CheckpointError(f"{path}: arrays {sorted(files)} do not match the metadata {meta.get('arrays')}")
        for k, a in files.items():
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise CheckpointError(f"{path}: array {k!r} has non-finite values")
        try:
            agent = cls(**meta.get("config", {}))
            agent.load_state_dict({**meta.get("scalars", {}), **files})
        except (TypeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{path}: does not fit {cls.__name__}: {exc}") from exc
        return agent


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
    return {"memory": memory.copy(), "control_dt_s": timing.control_dt_s, "period_s": timing.period_s,
            "reset_mode": timing.reset_mode}


def restore_memory(state: dict[str, Any]) -> tuple[np.ndarray | None, TrialTiming | None]:
    """Validate and return ``(memory, timing)`` from :func:`memory_state` entries.

    Raises:
        ValueError: a memory that is not ``(n, 2)``/``(B, n, 2)``, non-finite, or whose length does
            not match ``period_s / control_dt_s``.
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
    return mem.copy(), TrialTiming(n, dt, period, state.get("reset_mode", "identical"))

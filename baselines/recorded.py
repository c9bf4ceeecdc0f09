"""One trial at a time from measured arrays: record a trial to a file, drive a learner from it.

Every controller of :mod:`baselines` is driven by the same three calls (:class:`baselines.agent.Agent`),
which need no environment, only what a real arm's controller measures::

    agent.begin_trial(reset_info)          # timing and settings of the trial (steps, dt, period, ...)
    for i in range(n):                     # n = reset_info["steps_per_trial"]
        u = agent.act(obs[i], {})          # feed-forward torque (N m) for the measured sample i
        ...                                # apply u on the arm, hold it one control step, measure obs[i + 1]
    agent.end_trial(obs[n], final_info)    # learners update their memory here

:func:`record_trial` runs one trial of a ``dolc_gym`` env with an agent and keeps what that loop
consumed: the measured part of the reset info, the ``n + 1`` observations, the commanded torques and
the measured end-of-trial info. :func:`replay` feeds a recorded trial to a learner and returns its
actions; on the same memory it reproduces the env-driven run bit for bit (tests/test_trial_api.py),
so the same object can sit on a real arm, fed from its encoders (docs/hardware_loop.md).

Files are one ``.npz`` of float arrays plus a JSON metadata entry (like :meth:`Agent.save`), written
and read without pickle.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dolc_gym.io import to_jsonable, write_atomic
from dolc_gym.protocol import MEASURED_TRIAL_KEYS, measured_info

from .agent import SETTING_KEYS, Agent

__all__ = ["RecordedTrial", "record_trial", "replay", "TRIAL_INFO_KEYS", "FORMAT_VERSION"]

FORMAT_VERSION = 1
_META_KEY = "__meta_json__"
#: Reset-info entries a learner's ``begin_trial`` reads (its timing and learning settings).
TRIAL_INFO_KEYS = ("steps_per_trial", "control_dt_s", "period_s", "reset_mode", "scenario", "num_envs",
                   *SETTING_KEYS)


@dataclass
class RecordedTrial:
    """One executed trial, as a controller measured it.

    Attributes:
        reset_info: the entries of :data:`TRIAL_INFO_KEYS` of the reset info (JSON values).
        observations: ``(n + 1, 14)`` measured observations: sample 0 (reset) to sample ``n`` (the last,
            given to ``end_trial``), float64.
        actions: ``(n, 2)`` feed-forward torques commanded at steps ``0..n-1`` (N m), as the recording
            agent returned them (before the env's clip).
        final_info: the measured end-of-trial info: ``diverged`` and ``trial_metrics``
            (:data:`dolc_gym.protocol.MEASURED_TRIAL_KEYS`).
    """

    reset_info: dict[str, Any]
    observations: np.ndarray
    actions: np.ndarray
    final_info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.observations = np.ascontiguousarray(self.observations, dtype=np.float64)
        self.actions = np.ascontiguousarray(self.actions, dtype=np.float64)
        if self.observations.ndim != 2 or self.actions.ndim != 2 or self.actions.shape[1] != 2:
            raise ValueError(f"observations (n + 1, obs) and actions (n, 2) expected, got {self.observations.shape} "
                             f"and {self.actions.shape}")
        if self.observations.shape[0] != self.actions.shape[0] + 1:
            raise ValueError(f"{self.observations.shape[0]} observations for {self.actions.shape[0]} steps; a trial "
                             "of n steps has n + 1 samples")

    @property
    def n_steps(self) -> int:
        """Steps executed (``n``; fewer than ``steps_per_trial`` if the trial was stopped)."""
        return int(self.actions.shape[0])

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``path`` (``.npz``: ``observations``, ``actions`` and a JSON metadata entry; no pickle)."""
        meta = {"format_version": FORMAT_VERSION, "kind": "dolc_gym recorded trial",
                "reset_info": to_jsonable(self.reset_info, nonfinite="keep"),
                "final_info": to_jsonable(self.final_info, nonfinite="keep")}
        payload = {"observations": self.observations, "actions": self.actions,
                   _META_KEY: np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)}

        def savez(tmp: Path) -> None:
            with open(tmp, "xb") as fh:  # a file object: np.savez would append ".npz" to a path
                np.savez(fh, **payload)  # type: ignore[arg-type]

        return write_atomic(Path(path), savez)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "RecordedTrial":
        """Read a file written by :meth:`save` (``allow_pickle=False``).

        Raises:
            ValueError: not a recorded trial, another format version, or malformed arrays.
        """
        with np.load(Path(path), allow_pickle=False) as z:
            if set(z.files) != {"observations", "actions", _META_KEY}:
                raise ValueError(f"{path}: not a recorded trial (members {sorted(z.files)})")
            meta = json.loads(z[_META_KEY].tobytes().decode())
            obs, actions = z["observations"], z["actions"]
        if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path}: recorded-trial format {meta.get('format_version')!r}, expected {FORMAT_VERSION}")
        if obs.dtype != np.float64 or actions.dtype != np.float64:
            raise ValueError(f"{path}: float64 arrays expected, got {obs.dtype}, {actions.dtype}")
        return cls(meta["reset_info"], obs, actions, meta["final_info"])


def _trial_info(info: dict[str, Any]) -> dict[str, Any]:
    return {k: info[k] for k in TRIAL_INFO_KEYS if k in info}


def _final_info(info: dict[str, Any]) -> dict[str, Any]:
    m = info.get("trial_metrics") or {}
    return {"diverged": bool(np.all(info.get("diverged", False))),
            "trial_metrics": {k: m[k] for k in MEASURED_TRIAL_KEYS if k in m}}


def record_trial(env: Any, agent: Agent, seed: int | None = None) -> RecordedTrial:
    """Run one trial of ``env`` (a ``dolc_gym/TwoLinkDOB-v0``) with ``agent`` as
    :func:`baselines.runner.run_trials` does (the agent sees :func:`~dolc_gym.protocol.measured_info`
    under ``hardware``, the full info under ``sim``), and return what the agent consumed.

    The trial is a real execution: it counts on the env's ledger. ``seed`` seeds the reset (the first
    trial of a run), ``None`` continues the env's stream.
    """
    from .runner import _view  # the runner's own view of the info, so both drive the agent alike

    view = _view(env)
    obs, info = env.reset(seed=seed)
    reset = view(info)
    agent.begin_trial(reset)
    observations, actions = [np.array(obs, dtype=np.float64)], []
    while True:
        u = agent.act(obs, view(info))
        actions.append(np.array(u, dtype=np.float64))
        obs, _, terminated, truncated, info = env.step(u)
        observations.append(np.array(obs, dtype=np.float64))
        if terminated or truncated:
            break
    final = view(info)
    agent.end_trial(obs, final)
    return RecordedTrial(_trial_info(reset), np.stack(observations), np.stack(actions),
                         _final_info(measured_info(final)))


def replay(agent: Agent, recorded: RecordedTrial | str | os.PathLike) -> np.ndarray:
    """Drive ``agent`` through one recorded trial (``begin_trial``, ``act`` per recorded observation,
    ``end_trial``) and return its actions, ``(n, 2)`` N m.

    The agent gets the recorded observations, not the consequences of its own actions: the loop is
    what a controller on a real arm runs, with the arm replaced by the file. A learner in the state
    the recording agent was in acts as it did, bit for bit, and leaves the same memory.
    """
    rec = recorded if isinstance(recorded, RecordedTrial) else RecordedTrial.load(recorded)
    agent.begin_trial(dict(rec.reset_info))
    out = np.empty((rec.n_steps, 2))
    for i in range(rec.n_steps):
        out[i] = agent.act(rec.observations[i], {})
    agent.end_trial(rec.observations[rec.n_steps], dict(rec.final_info))
    return out

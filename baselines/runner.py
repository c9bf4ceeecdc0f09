"""Run consecutive trials of one environment with one agent and log the per-trial metrics."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dolc_gym.protocol import info_view

from .agent import Agent

__all__ = ["run_trials", "run_trials_vector", "TrialLog", "flatten_metrics"]


def flatten_metrics(m: dict[str, Any]) -> dict[str, Any]:
    """Per-joint arrays become ``name_1``/``name_2`` columns; scalars stay."""
    out: dict[str, Any] = {}
    for k, v in m.items():
        if isinstance(v, np.ndarray):
            for j, x in enumerate(v.tolist(), start=1):
                out[f"{k}_{j}"] = x
        else:
            out[k] = v
    return out


@dataclass
class TrialLog:
    """Result of :func:`run_trials`.

    Attributes:
        metrics: one ``trial_metrics`` dict per trial (:func:`dolc_gym.metrics.trial_metrics`).
        series: per trial, the env's ``trial_series()`` (only if requested).
        wall_s: wall time of the run (s).
        seed: the seed of the first reset.
    """

    metrics: list[dict[str, Any]] = field(default_factory=list)
    series: list[dict[str, np.ndarray]] = field(default_factory=list)
    wall_s: float = 0.0
    seed: int | None = None

    def column(self, name: str) -> np.ndarray:
        """One metric over the trials, e.g. ``log.column("cartesian_rms_m")`` -> ``(n_trials, ...)``."""
        return np.array([m[name] for m in self.metrics])

    @property
    def diverged(self) -> bool:
        """Whether any trial diverged."""
        return any(m["diverged"] for m in self.metrics)

    def rows(self) -> list[dict[str, Any]]:
        """Flat rows (``trial`` numbered from 1) for CSV/tables."""
        return [{"trial": i + 1, **flatten_metrics(m)} for i, m in enumerate(self.metrics)]

    def to_csv(self, path: str | Path) -> None:
        """Write :meth:`rows` as CSV (pandas; floats with all 17 significant digits)."""
        import pandas as pd

        pd.DataFrame(self.rows()).to_csv(path, index=False, float_format="%.17g")


def _view(env: Any):
    """What the agent may see of an info dict (:func:`dolc_gym.protocol.info_view` of the env's protocol)."""
    return info_view(getattr(getattr(env.unwrapped, "settings", None), "protocol", "sim"))


def _progress_bar(n_trials: int, desc: str):
    from tqdm.auto import tqdm

    return tqdm(total=int(n_trials), desc=desc, unit="trial", leave=False)


def run_trials(env, agent: Agent, n_trials: int, seed: int | None = 0, record_series: bool = False,
               progress: bool = False, stop_on_divergence: bool = False, desc: str | None = None) -> TrialLog:
    """Run ``n_trials`` consecutive trials of ``env`` with ``agent``.

    The first reset uses ``seed`` (so the whole run is reproducible); later resets are unseeded,
    which continues the env's random stream and, in ``reset_mode="continuous"``, the motion. Under
    the hardware protocol the agent sees only :func:`dolc_gym.protocol.measured_info`; each trial's
    metrics (the evaluator's, true positions) carry ``executions``, the plant's ledger count.

    Args:
        env: a ``dolc_gym/TwoLinkDOB-v0`` environment (wrapped or not), with ``record=True``.
        agent: any :class:`baselines.agent.Agent`; its memory persists across the trials.
        n_trials: number of trials (>= 1).
        seed: seed of the first reset, or ``None`` to continue the env's current stream.
        record_series: also keep each trial's full time series (``env.unwrapped.trial_series()``).
        progress: show a progress bar (tqdm) with the latest Cartesian RMS error.
        stop_on_divergence: stop after the first diverged trial.
        desc: progress-bar label.
    """
    if not (isinstance(n_trials, (int, np.integer)) and n_trials >= 1):
        raise ValueError(f"n_trials must be a positive integer, got {n_trials!r}")
    log = TrialLog(seed=seed)
    bar = _progress_bar(n_trials, desc or agent.name) if progress else None
    view = _view(env)
    ledger = env.unwrapped.ledger
    t0 = time.perf_counter()
    try:
        for k in range(int(n_trials)):
            obs, info = env.reset(seed=seed if k == 0 else None)
            agent.begin_trial(view(info))
            while True:
                obs, _, terminated, truncated, info = env.step(agent.act(obs, view(info)))
                if terminated or truncated:
                    break
            agent.end_trial(obs, view(info))
            log.metrics.append({**info["trial_metrics"], "memory_restored": bool(np.all(agent.memory_restored)),
                                "executions": int(ledger.executions)})
            if record_series:
                log.series.append(env.unwrapped.trial_series())
            if bar is not None:
                bar.update(1)
                bar.set_postfix(rms_mm=f"{1e3 * info['trial_metrics']['cartesian_rms_m']:.3f}")
            if terminated and stop_on_divergence:
                break
    finally:
        if bar is not None:
            bar.close()
    log.wall_s = time.perf_counter() - t0
    return log


def run_trials_vector(venv, agent: Agent, n_trials: int, seed: int | None = 0, progress: bool = False,
                      desc: str | None = None, fused: bool = True) -> list[TrialLog]:
    """Run ``n_trials`` trials of every sub-env of a native vector env with one batched agent.

    Sub-env ``i`` is seeded with ``seed + i`` at the first reset (Gymnasium's convention), so its
    log equals :func:`run_trials` on a single env seeded with ``seed + i``. The agent receives
    ``(B, 14)`` observations and returns ``(B, 2)`` torques (e.g. a
    :class:`~baselines.rlc.RepetitiveLearningController`, which then keeps one memory per arm).
    The vector env must be built with ``autoreset_mode="disabled"`` (ended arms stay frozen until
    the next trial). Returns one :class:`TrialLog` per sub-env.

    ``fused=True`` (default): agents with a fused plan (:meth:`~baselines.agent.Agent.fused_plan`:
    the learning controller, the ILC laws, zero feed-forward) play each whole trial inside the
    compiled loop (:meth:`~dolc_gym.envs.TwoLinkDOBVectorEnv.play_trial`), with no per-step Python
    and bit-identical numbers (tested); the others, or ``fused=False``, step through the
    Gymnasium API.
    """
    from gymnasium.vector import AutoresetMode

    if not (isinstance(n_trials, (int, np.integer)) and n_trials >= 1):
        raise ValueError(f"n_trials must be a positive integer, got {n_trials!r}")
    base = venv.unwrapped
    if venv.metadata.get("autoreset_mode") != AutoresetMode.DISABLED:
        raise ValueError("run_trials_vector needs the vector env built with autoreset_mode='disabled'")
    B = base.num_envs
    view = _view(venv)
    logs = [TrialLog(seed=None if seed is None else seed + i) for i in range(B)]
    bar = _progress_bar(n_trials, desc or agent.name) if progress else None
    t0 = time.perf_counter()
    try:
        for k in range(int(n_trials)):
            obs, info = venv.reset(seed=seed if k == 0 else None)
            agent.begin_trial(view(info))
            plan = agent.fused_plan() if fused else None
            if plan is not None:
                obs, info, trial_log = base.play_trial(plan.table, plan.gain, plan.log)
                agent.fused_replay(trial_log)
            else:
                for _ in range(base.steps_per_trial):
                    obs, _, _, _, info = venv.step(agent.act(obs, view(info)))
            m = base.trial_metrics()
            info["trial_metrics"] = m
            agent.end_trial(obs, view(info))
            restored = np.broadcast_to(np.asarray(agent.memory_restored, dtype=bool), (B,))
            # each key's kind once per trial (a scalar, one number per arm, or a row per arm), not per arm
            kinds = [(key, v, np.ndim(v)) for key, v in m.items()]
            for i, log in enumerate(logs):
                log.metrics.append({**{key: (v[i] if nd == 1 else v[i].copy()) if nd else v for key, v, nd in kinds},
                                    "memory_restored": bool(restored[i]),
                                    "executions": k + 1})  # every arm executes each trial once
            if bar is not None:
                bar.update(1)
                bar.set_postfix(rms_mm=f"{1e3 * float(np.mean(m['cartesian_rms_m'])):.3f}")
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    for log in logs:
        log.wall_s = wall
        for m in log.metrics:
            for key in ("cartesian_rms_m", "cartesian_mean_m", "cartesian_max_m"):
                m[key] = float(m[key])
            for key in ("torque_saturated_steps", "ff_saturated_steps", "n_samples"):
                m[key] = int(m[key])
            m["diverged"] = bool(m["diverged"])
    return logs

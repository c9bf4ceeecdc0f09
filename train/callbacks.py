"""SB3 callback that counts the training budget in trials and collects per-trial metrics."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from baselines.runner import TrialLog, flatten_metrics

__all__ = ["TrialBudgetCallback"]


class TrialBudgetCallback(BaseCallback):
    """Collect ``info["trial_metrics"]`` of every finished trial; stop after ``n_trials`` trials.

    Trials are indexed by the env's global trial index (``info["trial"]``, see
    :class:`train.wrappers.TrialSequenceWrapper`), so with several envs trial ``k`` is still trial
    ``k`` of the shared sequence. The training script asks SB3 for exactly ``n_trials`` trials of
    env steps, so learning normally ends by itself right after the last trial, *with* the update
    that follows it (SAC/TD3's gradient steps, PPO's update when the rollout boundary falls on the
    trial's end). Only if steps remain after trials ``0 .. n_trials - 1`` have all ended (shorter,
    diverged trials) does the callback stop training at the next step, before that step is stored
    or learned from. A trial of a higher index that ended meanwhile (envs out of step after a
    divergence) is kept in :attr:`extra`, not in the log.

    Args:
        n_trials: the budget (trials, >= 1).
        progress: show a tqdm bar with the latest Cartesian RMS error (mm).
        desc: bar label.

    Attributes:
        metrics: ``{trial index: trial_metrics}``.
        extras: ``{trial index: {residual_clipped_steps, residual_rms_nm_1/2, env_steps, wall_s}}``.
    """

    def __init__(self, n_trials: int, progress: bool = True, desc: str = "train") -> None:
        super().__init__(verbose=0)
        if not (isinstance(n_trials, (int, np.integer)) and n_trials >= 1):
            raise ValueError(f"n_trials must be a positive integer, got {n_trials!r}")
        self.n_trials = int(n_trials)
        self.progress = progress
        self.desc = desc
        self.metrics: dict[int, dict[str, Any]] = {}
        self.extras: dict[int, dict[str, Any]] = {}
        self.extra: dict[int, dict[str, Any]] = {}
        self._bar = None
        self._t0 = 0.0

    @property
    def done(self) -> bool:
        """Whether every trial of the budget has ended."""
        return len(self.metrics) >= self.n_trials

    def _on_training_start(self) -> None:
        if self._t0 == 0.0:
            self._t0 = time.perf_counter()
        if self.progress and self._bar is None:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=self.n_trials, desc=self.desc, unit="trial", initial=len(self.metrics))

    def _on_step(self) -> bool:
        if self.done:  # a step beyond the budget: stop before SB3 stores or learns from it
            return False
        for info in self.locals["infos"]:
            m = info.get("trial_metrics")
            if m is None:
                continue
            k = int(info["trial"])
            wall = time.perf_counter() - self._t0
            if k >= self.n_trials:
                self.extra[k] = m
                continue
            res = flatten_metrics(info.get("residual_metrics", {}))
            self.metrics[k] = m
            self.extras[k] = {**res, "env_steps": int(self.num_timesteps), "wall_s": round(wall, 4)}
            if self._bar is not None:
                self._bar.update(1)
                self._bar.set_postfix(rms_mm=f"{1e3 * m['cartesian_rms_m']:.3f}",
                                      steps_s=f"{self.num_timesteps / max(wall, 1e-9):.0f}")
        return True

    def close(self) -> None:
        """Close the progress bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def trial_log(self, seed: int | None) -> TrialLog:
        """The collected metrics as a :class:`baselines.runner.TrialLog` (trials in index order)."""
        log = TrialLog(seed=seed)
        log.metrics = [self.metrics[k] for k in sorted(self.metrics)]
        log.wall_s = time.perf_counter() - self._t0 if self._t0 else 0.0
        return log

    def rows(self) -> list[dict[str, Any]]:
        """CSV rows: ``trial`` (from 1) and the :func:`baselines.runner.run_trials` metrics, then extras."""
        return [{"trial": k + 1, **flatten_metrics(self.metrics[k]), **self.extras[k]} for k in sorted(self.metrics)]

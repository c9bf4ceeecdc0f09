"""SB3 callback that counts the training budget in trials and collects per-trial metrics.

**Greedy shadow trials.** A stochastic policy's training trials measure its exploration noise as
much as what it has learnt (Gaussian noise of 0.02 of the residual scale on a perfect
feed-forward already costs ~0.6 mm). With ``greedy=True`` the callback also plays, for every
training trial ``k``, the *deterministic* policy on a shadow copy of that trial: the env stack
(residual wrapper, base controller, env with its drawn realisation and random stream) is deep-copied
right after the reset that starts trial ``k``, before any of its steps, and the copy is run to the
trial's end with ``model.predict(..., deterministic=True)`` and no learning, as soon as the policy
that will choose trial ``k``'s first online action exists (at the next rollout start or step, i.e.
after PPO's update at a rollout boundary or SAC/TD3's gradient steps after trial ``k-1``'s last
step); the copy is then dropped. So the greedy trial ``k`` is the policy as learnt from trials
``1 .. k-1``, on exactly the disturbance and noise of the online trial ``k``. Deterministic prediction draws no random numbers, so the online run is the
same with or without the shadow trials. The greedy metrics are stored in each trial's metric dict
under ``greedy_<metric>`` (see :data:`GREEDY_KEYS`). Shadow trials are the *evaluator's*
(:func:`dolc_gym.protocol.evaluation_copy`): allowed under either protocol, never executions (the
ledger does not count them), and never an input to learning or to a deployment decision.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from baselines.runner import TrialLog, flatten_metrics
from dolc_gym.protocol import evaluation_copy

__all__ = ["TrialBudgetCallback", "GREEDY_KEYS", "greedy_trial"]

#: Metrics of the greedy shadow trial kept (as ``greedy_<name>``) beside the online ones.
GREEDY_KEYS = ("cartesian_rms_m", "cartesian_mean_m", "cartesian_max_m", "ff_saturated_steps",
               "torque_saturated_steps", "diverged", "n_samples")


def _residual_stack(env: Any):
    """The outermost wrapper of ``env`` that has ``observation`` and the pending reset obs (ResidualWrapper)."""
    from .wrappers import ResidualWrapper

    e = env
    while not isinstance(e, ResidualWrapper):
        if not hasattr(e, "env"):
            raise TypeError(f"greedy shadow trials need a ResidualWrapper env, got {type(env).__name__}")
        e = e.env
    return e


def greedy_trial(model: Any, env: Any) -> dict[str, Any]:
    """Play the deterministic policy of ``model`` on a deep copy of ``env`` (a residual env that has
    just been reset) to the end of the trial; returns the copy's ``trial_metrics``. ``env`` itself
    is not touched."""
    return _play_greedy(model, evaluation_copy(_residual_stack(env)))


def _play_greedy(model: Any, shadow: Any) -> dict[str, Any]:
    if getattr(shadow, "base_learning", None) in ("greedy", "alone"):  # the shadow is noise-free: no replay of it
        shadow.base_learning, shadow._replay = "online", None

    def predict(policy_obs: np.ndarray) -> np.ndarray:
        return model.predict(policy_obs, deterministic=True)[0]

    act = predict
    if hasattr(shadow, "deployed"):  # the deployed controller: a residual gate applies
        shadow.deployed = True
        act = lambda policy_obs: shadow.deployed_action(policy_obs, predict)  # noqa: E731
    obs = shadow.observation(shadow._obs)
    while True:
        obs, _, terminated, truncated, info = shadow.step(act(obs))
        if terminated or truncated:
            return info["trial_metrics"]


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
        greedy: also play the greedy shadow trial of every training trial (module docstring);
            needs a ``DummyVecEnv`` (SB3's default) of residual envs.

    Attributes:
        metrics: ``{trial index: trial_metrics}``.
        extras: ``{trial index: {residual_clipped_steps, residual_rms_nm_1/2, env_steps, wall_s}}``.
    """

    def __init__(self, n_trials: int, progress: bool = True, desc: str = "train", greedy: bool = False) -> None:
        super().__init__(verbose=0)
        if not (isinstance(n_trials, (int, np.integer)) and n_trials >= 1):
            raise ValueError(f"n_trials must be a positive integer, got {n_trials!r}")
        self.n_trials = int(n_trials)
        self.progress = progress
        self.desc = desc
        self.metrics: dict[int, dict[str, Any]] = {}
        self.extras: dict[int, dict[str, Any]] = {}
        self.extra: dict[int, dict[str, Any]] = {}
        self.greedy = bool(greedy)
        self.greedy_metrics: dict[int, dict[str, Any]] = {}
        self._pending: dict[int, Any] = {}  # trial index -> env copy taken at the trial's start
        self._bar = None
        self._t0 = 0.0
        self._to_dump = False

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
        if self.greedy:
            for i in range(self.training_env.num_envs):
                self._shadow(i)

    def _shadow(self, i: int) -> None:
        """Copy the trial env ``i`` has just started (once per trial index), to be played greedily."""
        envs = getattr(self.training_env, "envs", None)
        if envs is None:
            raise TypeError("greedy shadow trials need a DummyVecEnv (the envs in this process)")
        stack = _residual_stack(envs[i])
        k = int(stack._info["trial"])
        if k < self.n_trials and k not in self.greedy_metrics and k not in self._pending:
            self._pending[k] = evaluation_copy(stack)  # the evaluator's shadow: not an execution

    def _flush(self) -> None:
        """Play the pending shadow trials with the policy as it is now."""
        for k in sorted(self._pending):
            self.greedy_metrics[k] = _play_greedy(self.model, self._pending.pop(k))

    def _on_rollout_start(self) -> None:
        self._flush()

    def _on_step(self) -> bool:
        self._flush()
        if self.done:  # a step beyond the budget: stop before SB3 stores or learns from it
            return False
        for i, info in enumerate(self.locals["infos"]):
            m = info.get("trial_metrics")
            if m is None:
                continue
            k = int(info["trial"])
            wall = time.perf_counter() - self._t0
            if self.greedy:
                self._shadow(i)  # the env has auto-reset to its next trial
            if k >= self.n_trials:
                self.extra[k] = m
                continue
            res = flatten_metrics(info.get("residual_metrics", {}))
            if self.training_env.num_envs > 1 and getattr(self.training_env, "envs", None) is not None:
                # parallel envs are parallel plants: the learner has used all their executions so far
                m = {**m, "executions": sum(int(_residual_stack(e).ledger.executions) for e in self.training_env.envs)}
            self.metrics[k] = m
            self.extras[k] = {**res, "env_steps": int(self.num_timesteps), "wall_s": round(wall, 4)}
            self._log_trial(k, m)
            if self._bar is not None:
                self._bar.update(1)
                self._bar.set_postfix(rms_mm=f"{1e3 * m['cartesian_rms_m']:.3f}",
                                      steps_s=f"{self.num_timesteps / max(wall, 1e-9):.0f}")
        if self._to_dump:
            self.logger.dump(step=self.num_timesteps)
            self._to_dump = False
        return True

    def _log_trial(self, k: int, m: dict[str, Any]) -> None:
        """Per-trial RMS (online and greedy, mm) to SB3's logger (TensorBoard when configured), written at the
        end of the step that ended the trial (the mean if several envs ended a trial at that step)."""
        self.logger.record("trial/index", k + 1)
        self.logger.record_mean("trial/cartesian_rms_mm", 1e3 * float(m["cartesian_rms_m"]))
        if k in self.greedy_metrics:
            self.logger.record_mean("trial/greedy_cartesian_rms_mm",
                                    1e3 * float(self.greedy_metrics[k]["cartesian_rms_m"]))
        self._to_dump = True

    def close(self) -> None:
        """Close the progress bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def trial_log(self, seed: int | None) -> TrialLog:
        """The collected metrics as a :class:`baselines.runner.TrialLog` (trials in index order)."""
        log = TrialLog(seed=seed)
        log.metrics = [self._with_greedy(k) for k in sorted(self.metrics)]
        log.wall_s = time.perf_counter() - self._t0 if self._t0 else 0.0
        return log

    def rows(self) -> list[dict[str, Any]]:
        """CSV rows: ``trial`` (from 1) and the :func:`baselines.runner.run_trials` metrics, then extras."""
        return [{"trial": k + 1, **flatten_metrics(self._with_greedy(k)), **self.extras[k]} for k in sorted(self.metrics)]

    def _with_greedy(self, k: int) -> dict[str, Any]:
        m = dict(self.metrics[k])
        if k in self.greedy_metrics:
            m.update({f"greedy_{key}": self.greedy_metrics[k][key] for key in GREEDY_KEYS})
        return m

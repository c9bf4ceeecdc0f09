"""Stable-Baselines3 ``VecEnv`` over the native vector env: many arms for one policy, one pass.

SB3 does not take Gymnasium vector envs; :class:`NativeResidualVecEnv` adapts
:class:`dolc_gym.envs.TwoLinkDOBVectorEnv` to SB3's ``VecEnv`` API for a *pure residual* over
feedback + DOB (``base=None``: ``fb_dob``), with the same action and observation conventions as
:class:`train.wrappers.ResidualWrapper`: the policy's action ``a`` in ``[-1, 1]^2`` (clipped and
counted if outside) becomes the feed-forward ``residual_scale_nm * a`` (N m), observations are the
env's 14 values (optionally without the reference) divided by :data:`train.wrappers.OBS_SCALE`,
rewards are the env's times ``reward_scale``.

SB3 semantics: when an arm's trial ends, its final observation goes to
``infos[i]["terminal_observation"]`` (with ``TimeLimit.truncated``, the ``trial_metrics`` and
``trial``, a run-wide trial index: the arm's ``j``-th trial is ``j * num_envs + i``, so
:class:`train.callbacks.TrialBudgetCallback` counts a budget of trials over all arms) and the arm
is reset at once, the returned observation being the new trial's first. Arm ``i`` plays the trial
sequence of a single env reset with ``seed + i``. ``python -m train.residual --algo ppo
--native-arms 64`` trains on it (``train.residual.TrainArgs.native_arms``).

Example::

    from stable_baselines3 import PPO
    venv = NativeResidualVecEnv(64, seed=0, scenario="nominal")
    PPO("MlpPolicy", venv, n_steps=200).learn(64 * 200 * 10)   # 10 trials of 64 arms
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from dolc_gym.envs import TwoLinkDOBVectorEnv

from .wrappers import DEFAULT_FRAME_SKIP, observation_layout, scale_pair

__all__ = ["NativeResidualVecEnv"]


class NativeResidualVecEnv(VecEnv):
    """SB3 ``VecEnv`` of ``num_envs`` arms running as one native batch (see the module docstring).

    Args:
        num_envs: number of arms.
        seed: seed of the first reset (arm ``i`` gets ``seed + i``).
        residual_scale_nm: N m per unit action, per joint (default as ``ResidualWrapper``: (50, 15)).
        include_reference: keep ``q_d``, ``dq_d`` in the observation.
        normalize_obs: divide observations by the fixed :data:`train.wrappers.OBS_SCALE`.
        reward_scale: factor on the env reward.
        **env_kwargs: settings of the env (``frame_skip`` defaults to 10: RL at 100 Hz).
    """

    def __init__(self, num_envs: int, seed: int | None = 0, residual_scale_nm: Any = (50.0, 15.0),
                 include_reference: bool = True, normalize_obs: bool = True, reward_scale: float = 0.01,
                 **env_kwargs: Any) -> None:
        env_kwargs.setdefault("frame_skip", DEFAULT_FRAME_SKIP)
        if "autoreset_mode" in env_kwargs:
            raise ValueError("NativeResidualVecEnv manages resets itself; do not pass autoreset_mode")
        if not (np.isfinite(reward_scale) and reward_scale > 0):
            raise ValueError(f"reward_scale must be positive, got {reward_scale!r}")
        self.venv = TwoLinkDOBVectorEnv(num_envs, autoreset_mode="disabled", **env_kwargs)
        self.residual_scale_nm = scale_pair(residual_scale_nm, "residual_scale_nm")
        self.reward_scale = float(reward_scale)
        self.include_reference, self.normalize_obs = bool(include_reference), bool(normalize_obs)
        self._idx, self._scale = observation_layout(self.include_reference, self.normalize_obs)
        obs_space = spaces.Box(-np.inf, np.inf, (len(self._idx),), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        super().__init__(int(num_envs), obs_space, act_space)
        self._seed = seed
        self._first_reset = True
        self._actions: np.ndarray | None = None
        self._trials = np.zeros(int(num_envs), dtype=np.int64)  # trials ended per arm
        self.clipped_actions = 0  #: number of (arm, step) actions clipped to [-1, 1]

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return (obs[..., self._idx] / self._scale).astype(np.float32)

    def reset(self) -> np.ndarray:
        """Start a trial in every arm (seeded on the first call); returns ``(N, obs_dim)`` float32."""
        obs, _ = self.venv.reset(seed=self._seed if self._first_reset else None)
        if self._first_reset:
            self._trials[:] = 0
        self._first_reset = False
        return self._obs(obs)

    def step_async(self, actions: np.ndarray) -> None:
        """Store the normalised actions ``(N, 2)`` for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self):
        """Step every arm; reset the arms whose trial ended (SB3 convention)."""
        a = np.asarray(self._actions, dtype=np.float64).reshape(self.num_envs, 2)
        if not np.isfinite(a).all():
            raise ValueError(f"actions must be finite; non-finite in arms {np.flatnonzero(~np.isfinite(a).all(1))[:10]}")
        self.clipped_actions += int(np.count_nonzero(np.abs(a) > 1.0))
        obs, reward, terminated, truncated, info = self.venv.step(np.clip(a, -1.0, 1.0) * self.residual_scale_nm)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            metrics = info["trial_metrics"]
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = self._obs(obs[i])
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i]["trial_metrics"] = {k: (v[i] if np.ndim(v) else v) for k, v in metrics.items()}
                infos[i]["trial"] = int(self._trials[i] * self.num_envs + i)
                # every arm's trial is one execution of the learner (no replays): executions = global trial + 1
                infos[i]["trial_metrics"]["executions"] = infos[i]["trial"] + 1
                self._trials[i] += 1
            fresh, _ = self.venv.reset(options={"reset_mask": done})
            obs = np.where(done[:, None], fresh, obs)
        return self._obs(obs), (reward * self.reward_scale).astype(np.float32), done, infos

    def close(self) -> None:
        """Release the native env."""
        self.venv.close()

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        """Seed the next reset (arm ``i`` gets ``seed + i``)."""
        self._seed = seed
        self._first_reset = True
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    @property
    def control_dt(self) -> float:
        """Agent step (s)."""
        return float(self.venv.settings.control_dt)

    @property
    def steps_per_trial(self) -> int:
        """Agent steps per trial."""
        return int(self.venv.steps_per_trial)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """Attributes of the adapter (residual settings, timing) or else of the native env (shared by all arms)."""
        own = ("residual_scale_nm", "reward_scale", "control_dt", "steps_per_trial")
        obj = self if attr_name in own else self.venv
        return [getattr(obj, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set an attribute of the native env."""
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        """Call a method of the native env once per selected arm index."""
        fn = getattr(self.venv, method_name)
        return [fn(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """The native env is not wrapped."""
        return [False] * len(self._get_indices(indices))

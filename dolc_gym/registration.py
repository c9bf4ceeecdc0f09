"""Gymnasium registration helpers of ``dolc_gym/TwoLinkDOB-v0``.

One episode is one trial of ``T / (sim_dt * frame_skip)`` agent steps, and the environment
truncates it by itself at the end of the trial. The registration sets ``max_episode_steps`` to the
default trial, :data:`DEFAULT_MAX_EPISODE_STEPS` = 2000 (T = 2 s, ``sim_dt`` = 1 ms,
``frame_skip`` = 1), so ``gym.make`` wraps the env in a ``TimeLimit`` and ``env.spec.max_episode_steps``
is set (``gymnasium.wrappers.TimeAwareObservation`` needs it).

Gymnasium takes that ``TimeLimit`` length from the registration (or from ``gym.make``'s own
``max_episode_steps`` argument), never from the environment's keyword arguments:

* shorter trials (``frame_skip=10``: 200 steps) end at their own end; the ``TimeLimit`` never fires,
  but ``env.spec.max_episode_steps`` still says 2000;
* longer trials (``period_s=4`` or ``sim_dt=5e-4``: 4000 steps) would be cut at 2000 steps.

:func:`make_env` (``dolc_gym.make_env``) is ``gym.make`` with ``max_episode_steps`` set to the trial's
length, right for any settings; with plain ``gym.make`` pass ``max_episode_steps=`` yourself.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["DEFAULT_MAX_EPISODE_STEPS", "trial_steps", "make_env", "make_vector_env"]

#: Agent steps of the default trial: period_s 2 s / sim_dt 1 ms / frame_skip 1 (checked by the tests).
DEFAULT_MAX_EPISODE_STEPS = 2000


#: The env's Gymnasium id (registered by ``import dolc_gym``).
ENV_ID = "dolc_gym/TwoLinkDOB-v0"

def trial_steps(**env_kwargs: Any) -> int:
    """Agent steps per trial (one episode) of an env built with ``env_kwargs``, the longest one under a
    ``reference_shift``; validates them."""
    from .sim import SimSettings

    for key in ("render_mode", "render_every", "render_size", "render_arm"):  # rendering, not simulation
        env_kwargs.pop(key, None)
    return SimSettings.build(**env_kwargs).max_steps_per_trial


def make_env(max_episode_steps: int | None = None, **env_kwargs: Any) -> gym.Env:
    """``gym.make("dolc_gym/TwoLinkDOB-v0", **env_kwargs)`` with the ``TimeLimit`` fitted to the trial.

    ``max_episode_steps`` defaults to :func:`trial_steps` of ``env_kwargs``, so the ``TimeLimit``
    coincides with the environment's own end of trial and ``env.spec.max_episode_steps`` is right.
    """
    if max_episode_steps is None:
        max_episode_steps = trial_steps(**env_kwargs)
    return gym.make(ENV_ID, max_episode_steps=max_episode_steps, **env_kwargs)


def make_vector_env(num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any):
    """Vector entry point: a :class:`~dolc_gym.envs.TwoLinkDOBVectorEnv` (``vectorization_mode="vector_entry_point"``).

    ``gym.make_vec`` passes the registration's ``max_episode_steps`` to the vector entry point. The
    native vector env ends every episode at the end of its trial; ``max_episode_steps`` is accepted
    when it is ``None``, ``-1``, the registration default (whatever the trial length) or at least
    the trial length (then it never fires), and a shorter limit raises ``ValueError``.
    """
    from .envs.two_link_dob_vector import TwoLinkDOBVectorEnv

    venv = TwoLinkDOBVectorEnv(num_envs=num_envs, **kwargs)
    steps = venv.settings.steps_per_trial
    if max_episode_steps not in (None, -1, DEFAULT_MAX_EPISODE_STEPS) and max_episode_steps < steps:
        venv.close()
        raise ValueError(f"the native vector env ends each episode at the end of its trial ({steps} steps) and "
                         f"cannot truncate at max_episode_steps={max_episode_steps}; use "
                         "vectorization_mode='sync' for a shorter TimeLimit")
    return venv

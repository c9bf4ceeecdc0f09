"""Gymnasium registration of ``dolc_gym/TwoLinkDOB-v0``: a ``TimeLimit`` and ``spec.max_episode_steps``
that follow the trial's settings, and a real-time ``render_fps`` for ``RecordVideo``.

One episode is one trial of ``T / (sim_dt * frame_skip)`` agent steps (the longest one under a
``reference_shift``, :func:`trial_steps`), and the environment truncates it by itself at the end of the
trial.

**max_episode_steps follows the env's keywords.** Gymnasium takes the ``TimeLimit`` of ``gym.make``
from the registration's ``max_episode_steps`` or from ``gym.make``'s own ``max_episode_steps=``, never
from the environment's keyword arguments, so a fixed registered number (2000, the default trial)
was wrong for every other trial length: ``frame_skip=10`` (200 steps) kept ``spec.max_episode_steps
= 2000`` and ``gymnasium.wrappers.TimeAwareObservation`` counted time 10x too slowly; ``period_s=4``
(4000 steps) was cut at 2000. The registration therefore has no ``max_episode_steps`` of its own; its
entry point is the environment creator :data:`make_trial_env` (a Gymnasium ``EnvCreator``), which
builds the env and wraps it in ``TimeLimit(trial_steps(**kwargs))``. ``gym.make`` then sets
``env.unwrapped.spec``, and the ``TimeLimit`` reports the trial length as ``env.spec.max_episode_steps``:

* ``gym.make(ENV_ID)``: 2000; ``gym.make(ENV_ID, frame_skip=10)``: 200; ``period_s=4``: 4000;
  ``sim_dt=5e-4``: 4000; a ``task`` with another period: its own length;
* ``gym.make(ENV_ID, max_episode_steps=N)``: Gymnasium adds its ``TimeLimit(N)`` outside, and ``N`` wins
  (``env.spec.max_episode_steps == N``; a shorter ``N`` cuts the trial, a longer one never fires);
* ``max_episode_steps=-1`` adds no outer limit; the creator's (the trial's end, where the env
  truncates anyway) stays, so ``spec.max_episode_steps`` is still the trial length;
* ``gym.spec(ENV_ID).max_episode_steps`` is ``None`` (the registration cannot know the keywords; the
  made env's spec has the number); ``gym.make(env.spec)`` rebuilds the same env and limit;
* the wrapper order is ``OrderEnforcing(PassiveEnvChecker(TimeLimit(TwoLinkDOBEnv)))`` (Gymnasium's
  own wrappers go around what the entry point returns).

:func:`make_env` (``dolc_gym.make_env``) is kept: ``gym.make`` with ``max_episode_steps`` set
explicitly to the trial's length (now the same limit as plain ``gym.make``). ``gym.make_vec``:
``"sync"``/``"async"`` build each sub-env through ``gym.make`` (so through the creator);
``"vector_entry_point"`` (:func:`make_vector_env`) gets no ``max_episode_steps`` from the registration
any more and ends every episode at the end of its trial, as before.

**RecordVideo plays in real time.** ``gymnasium.wrappers.RecordVideo`` takes one frame after every
step and writes them at ``env.metadata["render_fps"]`` (read once, when it wraps the env). With
``render_mode="rgb_array"`` and no ``render_every``, the made env's ``metadata["render_fps"]`` (set on
the creator's ``TimeLimit``, per instance) is the agent-step rate ``1 / (sim_dt * frame_skip)``: 1000 at
the default 1 kHz, 100 at ``frame_skip=10``, so a 2 s trial gives a 2 s video (before: 50, a 20x
slow-motion 40 s video). The environment itself (``env.unwrapped.metadata``) keeps ``render_fps =
1 / (control_dt * render_every)``: the rate of frames taken every ``render_every`` steps, which is what
``"rgb_array_list"`` keeps (also real time under RecordVideo, and 20x fewer frames to draw and encode:
the cheaper way to record), what ``dolc-demo`` samples with an explicit ``render_every`` and what the
vector env reports. An explicit ``render_every`` with ``"rgb_array"`` keeps that rate on the made env
too (the caller renders every ``render_every`` steps). ``TwoLinkDOBEnv(render_mode="rgb_array")`` built
directly (not through ``gym.make``) has no such ``TimeLimit``: pass ``RecordVideo(..., fps=round(1 /
env.control_dt))``, or use ``"rgb_array_list"``.

The cost of a real-time ``"rgb_array"`` video is one frame per step, 2001 for the default 1 kHz trial
(a 1000 fps file; players show what the display can): at 768x432, drawing (about 4.4 ms a frame,
:mod:`dolc_gym.render`) and moviepy's x264 encoding (about 6 ms of CPU a frame, RecordVideo's own
settings) take about 26 s per trial on the 2-core reference machine under load (before: 33-40 s, for
a 40 s slow-motion video), 3 s at ``frame_skip=10`` (201 frames); ``"rgb_array_list"`` records the
same trial in real time at 50 fps in 1.7 s.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["DEFAULT_MAX_EPISODE_STEPS", "ENV_ID", "trial_steps", "make_trial_env", "make_env", "make_vector_env"]

#: Agent steps of the default trial: period_s 2 s / sim_dt 1 ms / frame_skip 1 (checked by the tests).
DEFAULT_MAX_EPISODE_STEPS = 2000


#: The env's Gymnasium id (registered by ``import dolc_gym``).
ENV_ID = "dolc_gym/TwoLinkDOB-v0"

#: ``env_kwargs`` keys that set rendering, not the simulation (ignored by :func:`trial_steps`).
_RENDER_KEYS = ("render_mode", "render_every", "render_size", "render_arm")


def trial_steps(**env_kwargs: Any) -> int:
    """Agent steps per trial (one episode) of an env built with ``env_kwargs``, the longest one under a
    ``reference_shift``; validates them."""
    from .sim import SimSettings

    for key in _RENDER_KEYS:
        env_kwargs.pop(key, None)
    return SimSettings.build(**env_kwargs).max_steps_per_trial


class TrialEnvCreator:
    """The registration's entry point (a Gymnasium ``EnvCreator``): ``TwoLinkDOBEnv(**kwargs)`` in a
    ``TimeLimit`` of the trial's length, so ``gym.make``'s ``env.spec.max_episode_steps`` follows
    ``frame_skip``, ``period_s``, ``sim_dt``, ``task`` and ``scenario``; with ``render_mode="rgb_array"``
    and no ``render_every`` the ``TimeLimit``'s ``metadata["render_fps"]`` is the agent-step rate (one
    frame per step, as ``RecordVideo`` takes them). See the module docstring.

    ``metadata`` is the env class's (``gym.make`` reads its ``render_modes``), imported on first use so
    that ``import dolc_gym`` stays light.
    """

    @property
    def metadata(self) -> dict[str, Any]:
        from .envs.two_link_dob import TwoLinkDOBEnv

        return TwoLinkDOBEnv.metadata

    def __call__(self, **kwargs: Any) -> gym.Env:
        from .envs.two_link_dob import TwoLinkDOBEnv
        from .render import render_timing

        env = TwoLinkDOBEnv(**kwargs)
        limited: gym.Env = gym.wrappers.TimeLimit(env, env.settings.max_steps_per_trial)
        if env.render_mode == "rgb_array" and kwargs.get("render_every") is None:
            # one frame per agent step (RecordVideo): played at the step rate, that is real time
            limited.metadata = dict(env.metadata, render_fps=render_timing(env.control_dt, 1)[1])
        return limited

    def __repr__(self) -> str:
        return f"{__name__}.make_trial_env"


#: The entry point registered for :data:`ENV_ID` (``"dolc_gym.registration:make_trial_env"``).
make_trial_env = TrialEnvCreator()


def make_env(max_episode_steps: int | None = None, **env_kwargs: Any) -> gym.Env:
    """``gym.make("dolc_gym/TwoLinkDOB-v0", **env_kwargs)`` with ``max_episode_steps`` given explicitly.

    ``max_episode_steps`` defaults to :func:`trial_steps` of ``env_kwargs``, the limit plain ``gym.make``
    now applies by itself (the registration's entry point :data:`make_trial_env`); kept for the code that
    calls it, and as the form that also adds Gymnasium's outer ``TimeLimit``.
    """
    if max_episode_steps is None:
        max_episode_steps = trial_steps(**env_kwargs)
    return gym.make(ENV_ID, max_episode_steps=max_episode_steps, **env_kwargs)


def make_vector_env(num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any):
    """Vector entry point: a :class:`~dolc_gym.envs.TwoLinkDOBVectorEnv` (``vectorization_mode="vector_entry_point"``).

    ``gym.make_vec`` passes a ``max_episode_steps`` to the vector entry point when the registration has
    one (it has none now) or the caller gives it. The native vector env ends every episode at the end
    of its trial; ``max_episode_steps`` is accepted when it is ``None``, ``-1``,
    :data:`DEFAULT_MAX_EPISODE_STEPS` (the former registered default, whatever the trial length) or at
    least the trial length (then it never fires), and a shorter limit raises ``ValueError``.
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

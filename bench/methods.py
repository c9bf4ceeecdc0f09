"""The benchmark's methods: every controller of the project, run on the same trials.

A method runs one *unit*: a scenario and a list of seeds, ``n_trials`` consecutive trials per
seed, seed ``s`` playing the trial sequence of a single env reset with ``seed=s`` (Gymnasium's
convention), whether the seeds run batched in the native vector env or one by one. It returns,
per seed, the list of per-trial metric dicts (:func:`dolc_gym.metrics.trial_metrics`).

Kinds:

* ``vector``: a batched agent on :class:`dolc_gym.envs.TwoLinkDOBVectorEnv` (all seeds in one
  pass; identical numbers to single envs).
* ``single``: one env per seed (the oracle reads each trial's drawn plant).
* ``sb3``: a Stable-Baselines3 residual policy (online on the same trials, or pretrained from a
  run directory), one env per seed; needs the ``rl`` extra.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym

import dolc_gym
from baselines import (
    DTypeILC,
    NormOptimalILC,
    OracleFeedforward,
    PDTypeILC,
    RepetitiveLearningController,
    ZeroFeedforward,
    run_trials,
    run_trials_vector,
)

__all__ = ["Method", "METHODS", "DEFAULT_METHODS", "run_unit"]

#: Memory-filter cutoff (Hz) of the filtered learning controller.
RLC_FILTER_HZ = 20.0


@dataclass(frozen=True)
class Method:
    """One benchmark method.

    Attributes:
        name: short name used on the command line and in the tables.
        label: a readable description.
        kind: ``"vector"``, ``"single"`` or ``"sb3"`` (see the module docstring).
        make_agent: builds a fresh agent; for ``single`` kinds it gets the env (the oracle needs it).
        env_kwargs: extra environment settings (e.g. ``dob=False`` for feedback only).
        rl: needs Stable-Baselines3.
    """

    name: str
    label: str
    kind: str
    make_agent: Callable[..., Any] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    rl: bool = False


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("fb_only", "feedback only (no DOB), eq. 14", "vector", lambda: ZeroFeedforward(), {"dob": False}),
        Method("fb_dob", "feedback + DOB, zero feed-forward", "vector", lambda: ZeroFeedforward()),
        Method("rlc", "repetitive learning controller, eq. 16 (paper)", "vector",
               lambda: RepetitiveLearningController()),
        Method("rlc_filtered", f"repetitive learning + {RLC_FILTER_HZ:g} Hz memory filter", "vector",
               lambda: RepetitiveLearningController(memory_filter_hz=RLC_FILTER_HZ)),
        Method("ilc_d", "Arimoto D-type ILC", "vector", lambda: DTypeILC()),
        Method("ilc_pd_q", "PD-type ILC with lead and Q-filter", "vector", lambda: PDTypeILC()),
        Method("ilc_norm_opt", "norm-optimal ILC (lifted, nominal model)", "vector", lambda: NormOptimalILC()),
        Method("oracle", "oracle: true inverse dynamics through the DOB", "single",
               lambda env: OracleFeedforward.from_env(env)),
        Method("ppo_residual", "PPO residual over feedback + DOB, online", "sb3", rl=True),
        Method("sac_residual", "SAC residual over feedback + DOB, online", "sb3", rl=True),
        Method("ppo_hybrid", "PPO residual on top of the learning controller, online", "sb3", rl=True),
        Method("pretrained", "frozen pretrained SB3 residual (--pretrained RUN_DIR)", "sb3", rl=True),
    )
}

#: The default comparison: every non-RL method and one online SB3 residual.
DEFAULT_METHODS = ("fb_only", "fb_dob", "rlc", "rlc_filtered", "ilc_d", "ilc_pd_q", "ilc_norm_opt", "oracle",
                   "ppo_residual")


def run_unit(method: str, scenario: str, seeds: list[int], n_trials: int, env_kwargs: dict[str, Any],
             options: dict[str, Any] | None = None) -> dict[int, list[dict[str, Any]]]:
    """Run ``method`` on ``scenario`` for every seed; returns ``{seed: [trial metrics, ...]}``.

    ``env_kwargs`` holds the benchmark-wide env settings (time law, reset mode, frame skip);
    ``options`` method-specific settings (e.g. ``pretrained`` run directory).
    """
    m = METHODS[method]
    kw = {**env_kwargs, **m.env_kwargs, "scenario": scenario}
    options = dict(options or {})
    if m.kind == "vector":
        venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=len(seeds), vectorization_mode="vector_entry_point",
                            autoreset_mode="disabled", **kw)
        if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
            logs = run_trials_vector(venv, m.make_agent(), n_trials, seed=seeds[0])
        else:  # arbitrary seeds: one batch per seed keeps the convention exact
            logs = []
            for s in seeds:
                one = gym.make_vec(dolc_gym.ENV_ID, num_envs=1, vectorization_mode="vector_entry_point",
                                   autoreset_mode="disabled", **kw)
                logs += run_trials_vector(one, m.make_agent(), n_trials, seed=s)
        return {s: log.metrics for s, log in zip(seeds, logs)}
    if m.kind == "single":
        out = {}
        for s in seeds:
            env = gym.make(dolc_gym.ENV_ID, **kw)
            out[s] = run_trials(env, m.make_agent(env), n_trials, seed=s).metrics
            env.close()
        return out
    if m.kind == "sb3":
        from .rl import run_sb3_unit

        return run_sb3_unit(method, kw, seeds, n_trials, options)
    raise ValueError(f"unknown method kind {m.kind!r}")

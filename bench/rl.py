"""Stable-Baselines3 methods of the benchmark (needs the ``rl`` extra).

* ``ppo_residual`` / ``sac_residual``: a residual policy over feedback + DOB trained *online on the
  benchmark's trials*: :func:`train.residual.train_run` with the unit's seed, so trial ``k`` of the
  learning curve is the env's trial ``k`` of that seed, exactly as for every other learner.
* ``ppo_hybrid``: the same PPO residual on top of the learning controller (``base="rlc"``).
* ``pretrained``: the frozen policy of ``--pretrained RUN_DIR`` run deterministically on the trials.

The RL methods act at their own control rate (``frame_skip`` of their hyperparameter file,
10 ms by default) while feedback and DOB run at 1 kHz; time law, reset mode and scenario are the
benchmark's.
"""

from __future__ import annotations

import tempfile
from typing import Any

import gymnasium as gym

import dolc_gym
from baselines import run_trials

__all__ = ["run_sb3_unit", "ONLINE"]

#: method -> (algorithm, base controller)
ONLINE = {"ppo_residual": ("ppo", "feedback"), "sac_residual": ("sac", "feedback"), "ppo_hybrid": ("ppo", "rlc")}


def run_sb3_unit(method: str, env_kw: dict[str, Any], seeds: list[int], n_trials: int,
                 options: dict[str, Any]) -> dict[int, list[dict[str, Any]]]:
    """Per-trial metrics of an SB3 method for every seed (see the module docstring)."""
    import torch

    torch.set_num_threads(1)
    scenario = env_kw["scenario"]
    env_overrides = [f"env.time_law={env_kw['time_law']}", f"env.reset_mode={env_kw['reset_mode']}"]
    out: dict[int, list[dict[str, Any]]] = {}
    if method in ONLINE:
        from train.residual import TrainArgs, train_run

        algo, base = ONLINE[method]
        for s in seeds:
            with tempfile.TemporaryDirectory(prefix="dolc-bench-") as runs:
                args = TrainArgs(algo=algo, scenario=scenario, base=base, trials=n_trials, seed=s, runs_dir=runs,
                                 progress=False, override=list(env_overrides))
                out[s] = train_run(args).log.metrics
        return out
    if method == "pretrained":
        from train.agents import ResidualPolicyAgent
        from train.evaluate import load_run_config

        run_dir = options.get("pretrained")
        if not run_dir:
            raise ValueError("method 'pretrained' needs --pretrained RUN_DIR")
        cfg = load_run_config(run_dir)
        kw = {**cfg["env_kwargs"], "scenario": scenario, "time_law": env_kw["time_law"],
              "reset_mode": env_kw["reset_mode"]}
        for s in seeds:
            agent = ResidualPolicyAgent.load(run_dir, freeze_base=True)
            env = gym.make(dolc_gym.ENV_ID, **kw)
            out[s] = run_trials(env, agent, n_trials, seed=s).metrics
            env.close()
        return out
    raise ValueError(f"{method!r} is not an SB3 method")

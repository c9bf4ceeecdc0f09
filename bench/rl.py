"""Stable-Baselines3 methods of the benchmark (needs the ``rl`` extra).

* ``<algo>_residual`` (``ppo``, ``sac``, ``tqc``, ...): a residual policy over feedback + DOB trained
  *online on the benchmark's trials*: :func:`train.residual.train_run` with the unit's seed and the
  settings of ``train/hyperparams/<algo>.yml``, so trial ``k`` of the learning curve is the env's
  trial ``k`` of that seed, exactly as for every other learner.
* ``<algo>_hybrid``: the same residual on top of the learning controller (the file's ``hybrid``
  variant: its ``base`` entry).
* ``pretrained``: the frozen policy of ``--pretrained RUN_DIR`` run deterministically on the trials,
  at the control rate it was trained at (its base, if it learns, frozen too).

The RL methods act at their own control rate (:data:`bench.methods.RL_FRAME_SKIP`, 100 Hz, unless
the method spec names another, ``ppo_residual@1kHz``) while feedback and DOB run at 1 kHz; time
law, reset mode, limits and scenario are the benchmark's. Online methods are stochastic: each of
their trials is also played greedily on a shadow copy (:mod:`train.callbacks`).
"""

from __future__ import annotations

import tempfile
from typing import Any

import gymnasium as gym

import dolc_gym
from baselines import run_trials

__all__ = ["run_sb3_unit", "ONLINE"]

#: method -> (algorithm, variant of its hyperparameter file: None = the main entry, a residual over feedback + DOB)
ONLINE = {"ppo_residual": ("ppo", None), "sac_residual": ("sac", None), "tqc_residual": ("tqc", None),
          "ppo_hybrid": ("ppo", "hybrid"), "sac_hybrid": ("sac", "hybrid"), "tqc_hybrid": ("tqc", "hybrid"),
          "sac_hybrid_replay": ("sac", "hybrid_replay")}


#: env settings of the benchmark passed to training as ``env.<key>=<value>`` overrides.
_ENV_KEYS = ("time_law", "reset_mode", "frame_skip", "action_limit_nm", "max_joint_error_rad",
             "max_joint_velocity_rad_s", "protocol", "reward_source")


def _yaml_value(v: Any) -> str:
    import json

    return json.dumps(v.tolist() if hasattr(v, "tolist") else v)  # JSON is YAML: null, numbers, lists, strings


def run_sb3_unit(method: str, env_kw: dict[str, Any], seeds: list[int], n_trials: int,
                 options: dict[str, Any]) -> dict[int, list[dict[str, Any]]]:
    """Per-trial metrics of an SB3 method for every seed (see the module docstring).

    Online methods record the greedy shadow of every trial (``greedy_*`` entries).
    """
    import torch

    torch.set_num_threads(1)
    scenario = env_kw["scenario"]
    env_overrides = [f"env.{k}={_yaml_value(env_kw[k])}" for k in _ENV_KEYS if k in env_kw]
    out: dict[int, list[dict[str, Any]]] = {}
    if method in ONLINE:
        from train.residual import TrainArgs, train_run

        algo, variant = ONLINE[method]
        for s in seeds:
            with tempfile.TemporaryDirectory(prefix="dolc-bench-") as runs:
                args = TrainArgs(algo=algo, scenario=scenario, variant=variant, trials=n_trials, seed=s, runs_dir=runs,
                                 progress=False, override=list(env_overrides), greedy=True)
                out[s] = train_run(args).log.metrics
        return out
    if method == "pretrained":
        from train.agents import ResidualPolicyAgent
        from train.evaluate import load_run_config

        run_dir = options.get("pretrained")
        if not run_dir:
            raise ValueError("method 'pretrained' needs --pretrained RUN_DIR")
        cfg = load_run_config(run_dir)
        kw = {**cfg["env_kwargs"], **{k: env_kw[k] for k in _ENV_KEYS if k in env_kw and k != "frame_skip"},
              "scenario": scenario}
        for s in seeds:
            env = gym.make(dolc_gym.ENV_ID, **kw)
            agent = ResidualPolicyAgent.load(run_dir, freeze_base=True, trust_pickle=bool(options.get("trust_pickle")),
                                             env=env)
            out[s] = run_trials(env, agent, n_trials, seed=s).metrics
            env.close()
        return out
    raise ValueError(f"{method!r} is not an SB3 method")

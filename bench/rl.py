"""Stable-Baselines3 methods of the benchmark (needs the ``rl`` extra).

* ``<algo>_residual`` (every algorithm of :data:`train.algos.ALGOS`): a residual policy over
  feedback + DOB trained *online on the benchmark's trials*: :func:`train.residual.train_run` with
  the unit's seed and the settings of ``train/hyperparams/<algo>.yml``, so trial ``k`` of the
  learning curve is the env's trial ``k`` of that seed, exactly as for every other learner.
* ``<algo>_<variant>``: the file's other entries (``hybrid``: the residual on top of the learning
  controller, its ``base`` entry), as :mod:`bench.methods` generates them.
* ``pretrained``: the frozen policy of ``--pretrained RUN_DIR`` run deterministically on the trials,
  at the control rate it was trained at (its base, if it learns, frozen too), on the track's task
  (not the run's: a task it was not trained on is a held-out task); each trial's metrics carry
  ``trained_on`` (the run's task(s) and scenario, :func:`trained_on`), a column of ``per_trial.csv``.

The RL methods act at their own control rate (:data:`bench.methods.RL_FRAME_SKIP`, 100 Hz, unless
the method spec names another, ``ppo_residual@1kHz``) while feedback and DOB run at 1 kHz; time
law, reset mode, limits and scenario are the benchmark's. Online methods are stochastic: each of
their trials is also played greedily on a shadow copy (:mod:`train.callbacks`).
"""

from __future__ import annotations

import tempfile
from typing import Any

import dolc_gym
from baselines import run_trials

__all__ = ["run_sb3_unit", "ENV_KEYS", "TASK_KEYS", "trained_on"]

#: env settings of the benchmark that reach training (as values: :attr:`train.residual.TrainArgs.env`).
ENV_KEYS = ("time_law", "reset_mode", "frame_skip", "action_limit_nm", "max_joint_error_rad",
            "max_joint_velocity_rad_s", "protocol", "reward_source", "task", "task_kwargs")
#: env settings that make the task (the flat keywords are the circle's): a ``pretrained`` run's own are
#: dropped, so it plays the benchmark track's task (the paper's circle where the track names none).
TASK_KEYS = ("task", "task_kwargs", "period_s", "radius_m", "centre_m", "direction")


def trained_on(cfg: dict[str, Any]) -> str:
    """The task(s) and scenario a run was trained on, from its ``config.yaml`` (e.g. ``circle|reference_shift``);
    runs written before tasks had names trained on the env's task of their ``env_kwargs``."""
    tasks = cfg.get("tasks")
    if not tasks:
        from dolc_gym.sim import SimSettings

        kw = {k: v for k, v in (cfg.get("env_kwargs") or {}).items() if k in (*TASK_KEYS, "time_law")}
        tasks = [SimSettings.build(**kw).task.label]
    return f"{' + '.join(tasks)}|{cfg.get('scenario', 'nominal')}"


def run_sb3_unit(method: Any, env_kw: dict[str, Any], seeds: list[int], n_trials: int,
                 options: dict[str, Any]) -> dict[int, list[dict[str, Any]]]:
    """Per-trial metrics of an SB3 method for every seed (see the module docstring).

    Online methods record the greedy shadow of every trial (``greedy_*`` entries).
    """
    import torch

    torch.set_num_threads(1)
    scenario = env_kw["scenario"]
    env = {k: env_kw[k] for k in ENV_KEYS if k in env_kw}
    out: dict[int, list[dict[str, Any]]] = {}
    if method.algo is not None:
        from train.residual import TrainArgs, train_run

        for s in seeds:
            with tempfile.TemporaryDirectory(prefix="dolc-bench-") as runs:
                args = TrainArgs(algo=method.algo, scenario=scenario, variant=method.variant, trials=n_trials, seed=s,
                                 runs_dir=runs, progress=False, env=dict(env), greedy=True)
                out[s] = train_run(args).log.metrics
        return out
    if method.name == "pretrained":
        from train.agents import ResidualPolicyAgent
        from train.evaluate import load_run_config

        run_dir = options.get("pretrained")
        if not run_dir:
            raise ValueError("method 'pretrained' needs --pretrained RUN_DIR")
        cfg = load_run_config(run_dir)
        seen = trained_on(cfg)
        own = {k: v for k, v in cfg["env_kwargs"].items() if k not in TASK_KEYS}  # the track's task, not the run's
        kw = {**own, **{k: v for k, v in env_kw.items() if k in TASK_KEYS},
              **{k: v for k, v in env.items() if k != "frame_skip"}, "scenario": scenario}
        for s in seeds:
            e = dolc_gym.make_env(**kw)  # the TimeLimit fitted to the task's trial
            agent = ResidualPolicyAgent.load(run_dir, freeze_base=True, trust_pickle=bool(options.get("trust_pickle")),
                                             env=e)
            out[s] = [{**m, "trained_on": seen} for m in run_trials(e, agent, n_trials, seed=s).metrics]
            e.close()
        return out
    raise ValueError(f"{method.name!r} is not an SB3 method")

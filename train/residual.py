"""Train an SB3 residual policy over feedback + DOB (or over the learning controller), in trials.

Usage::

    python -m train.residual --algo {sac,td3,ppo} --scenario nominal --base {feedback,rlc} \\
        --trials 20 --seed 0 [--override key=value ...] [--eval-trials K] [--runs-dir runs]

Hyperparameters come from ``train/hyperparams/<algo>.yml`` (``default`` + the scenario's entry,
see :mod:`train.config`), then ``--override``. The budget is a number of *trials* (episodes of
one period T), so it compares directly with the learning controller's iterations: the env is
seeded once at the first reset with ``--seed`` and later resets are unseeded, exactly as
:func:`baselines.runner.run_trials` does, so trial ``k`` here is trial ``k`` of every other
learner run with that seed (with ``n_envs > 1`` the envs share that one sequence, see
:class:`train.wrappers.TrialSequenceWrapper`). SAC/TD3 update online during the trials
(``train_freq``, ``gradient_steps``), PPO at its rollout boundaries (``n_steps`` per env).

Each run writes ``<runs-dir>/<scenario>__<algo>__<base>__<seed>__<YYYYmmdd-HHMMSS>/``:

==========================  ======================================================================
``config.yaml``             the resolved config: CLI arguments, seed, evaluation seed, hyperparameters,
                            env settings, control rate
``versions.json``           python, numpy, torch, SB3, gymnasium, dolc_gym, git commit, machine
``policy.pt``               the policy's weights after the last trial (a ``state_dict`` of tensors,
                            read with ``torch.load(weights_only=True)``: no pickle)
``agent.json``              the adapter settings (:class:`train.agents.ResidualPolicyAgent`) and the
                            description the policy is rebuilt from (class, keywords, spaces, hash)
``base_rlc.npz``            ``--base rlc``: the learning controller's memory after the last trial
``train_metrics.csv``       per training trial: the metrics of ``run_trials`` (``trial`` from 1),
                            then ``residual_clipped_steps``, ``residual_rms_nm_1/2``, ``env_steps``,
                            ``wall_s`` (since the start of learning)
``summary.json``            wall time, env steps, steps/s, per-trial Cartesian RMS (mm)
``tb/``                     tensorboard logs (only if tensorboard is installed)
==========================  ======================================================================

``--eval-trials K`` then runs :func:`train.evaluate.evaluate` on the held-out evaluation trials.
"""

from __future__ import annotations

import argparse
import copy
import re
import sys
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import set_random_seed

from .agents import AGENT_FILE, BASE_FILE, POLICY_FILE, ResidualPolicyAgent, zero_init_last_layer
from .callbacks import TrialBudgetCallback
from .config import ALGOS, algo_class, load_hyperparams, sb3_kwargs
from .runinfo import has_tensorboard, versions, write_json, write_yaml
from .wrappers import BASES, make_residual_env

__all__ = ["TrainArgs", "TrainResult", "train", "train_run", "make_training_env", "make_model", "EVAL_SEED_OFFSET", "eval_seed", "main"]

#: Evaluation trials are seeded with ``seed + EVAL_SEED_OFFSET`` (held out from training).
EVAL_SEED_OFFSET = 10_000


def eval_seed(seed: int) -> int:
    """Seed of the held-out evaluation trials of a run seeded with ``seed``."""
    return int(seed) + EVAL_SEED_OFFSET


@dataclass
class TrainArgs:
    """Arguments of a training run (the CLI flags, one to one)."""

    algo: str = "sac"
    """``sac``, ``td3`` or ``ppo``."""
    scenario: str = "nominal"
    """Scenario spec of the env (``nominal``, ``payload+coulomb``, ...)."""
    base: str = "feedback"
    """Base controller: ``feedback`` (feedback + DOB only) or ``rlc`` (plus the learning controller)."""
    trials: int = 20
    """Training budget in trials."""
    seed: int = 0
    """Seed of SB3 (python, numpy, torch, action space) and of the env's first reset."""
    override: list[str] = field(default_factory=list)
    """``key=value`` hyperparameter overrides (dotted keys for nested settings)."""
    runs_dir: str = "runs"
    """Parent directory of the run directory."""
    hyperparams: str | None = None
    """Hyperparameter YAML file; default ``train/hyperparams/<algo>.yml``."""
    eval_trials: int = 0
    """If > 0, evaluate the frozen policy on this many held-out trials after training."""
    torch_threads: int = 1
    """``torch.set_num_threads``; 1 keeps SAC/TD3 step rates steady on this 2-core machine."""
    progress: bool = True
    """Show a progress bar (trials, latest RMS error)."""
    greedy: bool = True
    """Also play each training trial's greedy shadow (deterministic policy, no learning; see
    :mod:`train.callbacks`): ``greedy_*`` columns in ``train_metrics.csv``."""
    verbose: int = 0
    """SB3 verbosity."""

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad argument."""
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; valid: {list(ALGOS)}")
        if self.base not in BASES:
            raise ValueError(f"unknown base {self.base!r}; valid: {list(BASES)}")
        for name in ("trials", "torch_threads"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not (isinstance(self.eval_trials, int) and self.eval_trials >= 0):
            raise ValueError(f"eval_trials must be a non-negative integer, got {self.eval_trials!r}")
        if not isinstance(self.seed, int):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")


@dataclass
class TrainResult:
    """What :func:`train_run` returns: the run directory, the trained model, the per-trial log."""

    run_dir: Path
    model: Any
    log: Any
    wall_s: float


def _run_dir(args: TrainArgs) -> Path:
    scen = re.sub(r"[^A-Za-z0-9+._-]", "_", args.scenario)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(args.runs_dir) / f"{scen}__{args.algo}__{args.base}__{args.seed}__{stamp}"
    path, i = base, 1
    while path.exists():
        path, i = base.with_name(f"{base.name}-{i}"), i + 1
    return path


def make_training_env(args: TrainArgs, cfg: dict[str, Any]):
    """SB3 ``VecEnv`` of ``n_envs`` residual envs (``make_vec_env``) sharing one trial sequence.

    Raises:
        ValueError: ``base="rlc"`` with ``n_envs > 1`` (the learning controller learns from
            consecutive trials, which parallel envs would split), or bad env/wrapper settings.
    """
    env_kwargs = {**cfg.get("env", {}), "scenario": args.scenario}
    wrapper_kwargs = dict(cfg.get("wrapper", {}))
    if args.base == "rlc":
        wrapper_kwargs["rlc_kwargs"] = dict(cfg.get("rlc", {}))
    n_envs = int(cfg.get("n_envs", 1))
    if args.base == "rlc" and n_envs > 1:
        raise ValueError("base='rlc' needs n_envs=1: the learning controller learns from consecutive trials, "
                         "which parallel envs would split")
    vec_env = make_vec_env(make_residual_env, n_envs=n_envs,
                           env_kwargs={"env_kwargs": env_kwargs, "base": args.base, **wrapper_kwargs})
    for rank in range(n_envs):
        vec_env.env_method("set_sequence_rank", rank, n_envs, indices=[rank])
    return vec_env


def make_model(args: TrainArgs, cfg: dict[str, Any], vec_env, tensorboard_log: str | None = None):
    """The SB3 model of ``args.algo`` on ``vec_env``, seeded; last policy layer zeroed if ``zero_init``."""
    model = algo_class(args.algo)(env=vec_env, seed=args.seed, verbose=args.verbose, device="cpu",
                                  tensorboard_log=tensorboard_log, **sb3_kwargs(args.algo, cfg))
    if cfg.get("zero_init", True):
        zero_init_last_layer(model)
    return model


def train_run(args: TrainArgs) -> TrainResult:
    """Train one residual policy; write the run directory (see the module docstring)."""
    args.validate()

    # -- 1. configuration ----------------------------------------------------------------------
    cfg = load_hyperparams(args.algo, args.scenario, args.override, args.hyperparams, base=args.base)

    # -- 2. seeding (everything below is a function of args.seed) -------------------------------
    torch.set_num_threads(args.torch_threads)
    set_random_seed(args.seed)
    # The model's `seed=` re-seeds python/numpy/torch and the action space, and makes SB3 pass
    # seed + rank to env rank's first reset; TrialSequenceWrapper maps that back to `seed`, and
    # all later resets are unseeded (the run_trials convention: the same trials for every learner).

    # -- 3. environments -------------------------------------------------------------------------
    vec_env = make_training_env(args, cfg)
    steps_per_trial = int(vec_env.get_attr("steps_per_trial")[0])
    control_dt_s = float(vec_env.get_attr("control_dt")[0])

    # -- 4. model (last policy layer zeroed: it starts as the base controller) --------------------
    run_dir = _run_dir(args)
    tb_dir = str(run_dir / "tb") if has_tensorboard() else None
    model = make_model(args, cfg, vec_env, tensorboard_log=tb_dir)

    # -- 5. run directory: config and versions ----------------------------------------------------
    run_dir.mkdir(parents=True)
    resolved = {
        "args": asdict(args), "algo": args.algo, "scenario": args.scenario, "base": args.base,
        "trials": args.trials, "seed": args.seed, "eval_seed": eval_seed(args.seed),
        "steps_per_trial": steps_per_trial, "control_dt_s": control_dt_s,
        "env_kwargs": {**cfg.get("env", {}), "scenario": args.scenario}, "hyperparams": cfg, "argv": sys.argv,
    }
    write_yaml(run_dir / "config.yaml", resolved)
    write_json(run_dir / "versions.json", versions())

    # -- 6. learning, budget counted in trials ----------------------------------------------------
    callback = TrialBudgetCallback(args.trials, progress=args.progress, greedy=args.greedy,
                                   desc=f"{args.algo}/{args.base}/{args.scenario}")
    t0 = time.perf_counter()
    first = True
    try:
        while not callback.done:  # one call unless trials diverged (shorter than T)
            remaining = args.trials - len(callback.metrics)
            model.learn(total_timesteps=remaining * steps_per_trial, callback=callback,
                        reset_num_timesteps=first, tb_log_name="tb", progress_bar=False)
            first = False
    finally:
        callback.close()
    wall = time.perf_counter() - t0

    # -- 7. artifacts (pickle-free: weights in policy.pt, their description in agent.json; no SB3
    #       model.zip, whose loader un-pickles and which nothing here resumes from) --------------------
    w = {k: vec_env.get_attr(k, indices=[0])[0]
         for k in ("residual_scale_nm", "include_reference", "normalize_obs", "base_agent", "frame_skip", "sim_dt")}
    timing = {"frame_skip": int(w["frame_skip"]), "sim_dt_s": float(w["sim_dt"]), "control_dt_s": control_dt_s,
              "steps_per_trial": steps_per_trial}
    agent = ResidualPolicyAgent(model, args.base, w["residual_scale_nm"], w["include_reference"], w["normalize_obs"],
                                base_agent=copy.deepcopy(w["base_agent"]), freeze_base=False, env_timing=timing)
    agent.save(run_dir)
    assert (run_dir / POLICY_FILE).exists() and (run_dir / AGENT_FILE).exists()
    assert args.base != "rlc" or (run_dir / BASE_FILE).exists()
    rows = callback.rows()
    _write_csv(run_dir / "train_metrics.csv", rows)
    log = callback.trial_log(args.seed)
    write_json(run_dir / "summary.json", {
        "wall_s": round(wall, 3), "env_steps": int(model.num_timesteps), "trials": len(rows),
        "extra_trials_discarded": len(callback.extra), "steps_per_s": round(model.num_timesteps / wall, 1),
        "cartesian_rms_mm": [round(1e3 * r["cartesian_rms_m"], 4) for r in rows],
        "diverged_trials": [r["trial"] for r in rows if r["diverged"]],
    })
    vec_env.close()
    if args.eval_trials:
        from .evaluate import evaluate

        evaluate(run_dir, args.eval_trials, progress=args.progress)
    return TrainResult(run_dir, model, log, wall)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    import pandas as pd

    pd.DataFrame(rows).to_csv(path, index=False, float_format="%.17g")


def train(args: TrainArgs) -> Path:
    """Train one residual policy; returns the run directory."""
    return train_run(args).run_dir


def parse_args(argv: list[str] | None = None) -> TrainArgs:
    """CLI flags -> :class:`TrainArgs`."""
    d = TrainArgs()
    p = argparse.ArgumentParser(prog="python -m train.residual", description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", choices=ALGOS, default=d.algo)
    p.add_argument("--scenario", default=d.scenario)
    p.add_argument("--base", choices=BASES, default=d.base)
    p.add_argument("--trials", type=int, default=d.trials, help="training budget in trials")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE",
                   help="hyperparameter overrides, e.g. learning_rate=1e-3 policy_kwargs.net_arch=[64,64]")
    p.add_argument("--runs-dir", default=d.runs_dir)
    p.add_argument("--hyperparams", default=None, help="YAML file (default train/hyperparams/<algo>.yml)")
    p.add_argument("--eval-trials", type=int, default=d.eval_trials)
    p.add_argument("--torch-threads", type=int, default=d.torch_threads)
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.add_argument("--no-greedy", dest="greedy", action="store_false",
                   help="skip the greedy shadow trials (deterministic policy on a copy of each training trial)")
    p.add_argument("--verbose", type=int, default=d.verbose)
    ns = p.parse_args(argv)
    return TrainArgs(**vars(ns))


def main(argv: list[str] | None = None) -> None:
    """CLI entry point: train, then print the run directory and the per-trial RMS errors."""
    res = train_run(parse_args(argv))
    rms = 1e3 * res.log.column("cartesian_rms_m")
    print(f"run dir: {res.run_dir}")
    print(f"wall time: {res.wall_s:.1f} s, {res.model.num_timesteps} env steps")
    if len(rms) <= 30:
        print("Cartesian RMS per trial (mm): " + ", ".join(f"{x:.3f}" for x in rms))
    else:
        marks = sorted({k for k in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000) if k <= len(rms)} | {len(rms)})
        print("Cartesian RMS (mm) at trial " + ", ".join(f"{k}: {rms[k - 1]:.3f}" for k in marks)
              + " (all trials: train_metrics.csv)")


if __name__ == "__main__":
    main()

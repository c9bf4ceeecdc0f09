"""Train an SB3 residual policy over any base controller (feedback + DOB, the learning controller, ILC, ...), in trials.

Usage::

    python -m train.residual --algo {sac,td3,ppo,tqc,crossq} --scenario nominal [--variant hybrid] \\
        [--trials 20] --seed 0 [--override key=value ...] [--eval-trials K] [--runs-dir runs]

(or ``dolc-train ...``). Hyperparameters come from ``train/hyperparams/<algo>.yml``, the files
rl-baselines3-zoo reads (the ``dolc_gym/TwoLinkDOB-v0`` entry, then the ``--variant`` entry, then
``--override``; see :mod:`train.config`). The base controller is the config's ``base`` entry
(``{agent: NAME, kwargs: {...}}``, :mod:`train.bases`), e.g. ``--variant hybrid`` or
``--override "base={agent: PDTypeILC, kwargs: {lead: 1}}"``. The budget is a number of *trials*
(episodes of one period T; default the file's ``n_timesteps`` / steps per trial), so it compares
directly with the learning controller's iterations: the env is seeded once at the first reset with
``--seed`` and later resets are unseeded, exactly as :func:`baselines.runner.run_trials` does, so
trial ``k`` here is trial ``k`` of every other learner run with that seed (with ``n_envs > 1`` the
envs share that one sequence, see :class:`train.wrappers.TrialSequenceWrapper`). Off-policy
algorithms update online during the trials (``train_freq``, ``gradient_steps``), PPO at its
rollout boundaries (``n_steps`` per env).

Each run writes ``<runs-dir>/<scenario>__<algo>__<base>__<seed>__<YYYYmmdd-HHMMSS>/``:

==========================  ======================================================================
``config.yaml``             the resolved config: CLI arguments, seed, evaluation seed, hyperparameters,
                            base, env settings, control rate
``versions.json``           python, numpy, torch, SB3, gymnasium, dolc_gym, git commit, machine
``policy.pt``               the policy's weights after the last trial (a ``state_dict`` of tensors,
                            read with ``torch.load(weights_only=True)``: no pickle)
``agent.json``              the adapter settings (:class:`train.agents.ResidualPolicyAgent`), the base
                            (class, settings) and the description the policy is rebuilt from
``base.npz``                the base controller after the last trial (its memory, for a learning
                            base), an :meth:`baselines.agent.Agent.save` checkpoint
``train_metrics.csv``       per training trial: the metrics of ``run_trials`` (``trial`` from 1),
                            the greedy shadow's (``greedy_*``), then ``residual_clipped_steps``,
                            ``residual_rms_nm_1/2``, ``env_steps``, ``wall_s`` (since the start of learning)
``summary.json``            wall time, env steps, steps/s, per-trial Cartesian RMS (mm), online and greedy
``tb/``                     TensorBoard logs (only if tensorboard is installed): SB3's, and per trial
                            ``trial/cartesian_rms_mm`` and ``trial/greedy_cartesian_rms_mm``
==========================  ======================================================================

``--eval-trials K`` then runs :func:`train.evaluate.evaluate` on the held-out evaluation trials.
"""

from __future__ import annotations

import copy
import re
import sys
import time
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import set_random_seed

from .agents import ResidualPolicyAgent
from .bases import BASE_AGENTS, normalize_spec, spec_label
from .callbacks import TrialBudgetCallback
from .cli import TrainArgs, parse_args, train_main
from .config import ConfigError, algo_class, load_hyperparams, sb3_kwargs
from .rundir import AGENT_FILE, BASE_FILE, CONFIG_FILE, METRICS_FILE, POLICY_FILE, SUMMARY_FILE, VERSIONS_FILE
from .runinfo import has_tensorboard, versions, write_json, write_yaml
from .warmup import ResidualStart, start_residual
from .wrappers import DEFAULT_FRAME_SKIP, make_residual_env

__all__ = ["TrainArgs", "TrainResult", "train", "train_run", "resolve_config", "make_training_env", "make_model",
           "make_callbacks", "EVAL_SEED_OFFSET", "eval_seed", "main", "parse_args", "run_cli"]

#: Evaluation trials are seeded with ``seed + EVAL_SEED_OFFSET`` (held out from training).
EVAL_SEED_OFFSET = 10_000


def eval_seed(seed: int) -> int:
    """Seed of the held-out evaluation trials of a run seeded with ``seed``."""
    return int(seed) + EVAL_SEED_OFFSET


@dataclass
class TrainResult:
    """What :func:`train_run` returns: the run directory, the trained model, the per-trial log."""

    run_dir: Path
    model: Any
    log: Any
    wall_s: float


def resolve_config(args: TrainArgs) -> dict[str, Any]:
    """Validate ``args`` and return the resolved hyperparameters (raises ``ValueError``/:class:`ConfigError`)."""
    args.validate()
    cfg = load_hyperparams(args.algo, args.scenario, args.override, args.hyperparams, variant=args.variant,
                           env=args.env)
    cfg["env"] = {"protocol": args.protocol, "reward_source": args.reward_source, **cfg.get("env", {})}
    from dolc_gym.scenarios import make_scenario

    try:
        make_scenario(cfg["scenario"])
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"scenario {cfg['scenario']!r}: {exc}") from None
    return cfg


def _run_dir(args: TrainArgs, cfg: dict[str, Any]) -> Path:
    scen = re.sub(r"[^A-Za-z0-9+._-]", "_", cfg["scenario"])
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    protocol = cfg.get("env", {}).get("protocol", args.protocol)
    tag = "" if protocol == "hardware" else f"__{protocol}"  # a sim run is labelled in its name
    base = Path(args.runs_dir) / f"{scen}__{args.algo.replace(':', '.')}__{spec_label(cfg.get('base'))}__{args.seed}{tag}__{stamp}"
    path, i = base, 1
    while path.exists():
        path, i = base.with_name(f"{base.name}-{i}"), i + 1
    return path


def task_label_of(cfg: dict[str, Any]) -> str:
    """The label of the task a resolved config trains on (name and parameters, :attr:`dolc_gym.task.Task.label`)."""
    from dolc_gym.sim import SimSettings

    kw = {k: v for k, v in env_kwargs_of(cfg).items() if k in _TASK_SETTINGS}
    return SimSettings.build(**kw).task.label


#: Env settings that make the task (the flat keywords are the circle's).
_TASK_SETTINGS = ("task", "task_kwargs", "time_law", "period_s", "radius_m", "centre_m", "direction")


def env_kwargs_of(cfg: dict[str, Any]) -> dict[str, Any]:
    """The env settings of a resolved config (``frame_skip`` explicit, default 10; the scenario)."""
    return {"frame_skip": DEFAULT_FRAME_SKIP, **cfg.get("env", {}), "scenario": cfg["scenario"]}


def make_training_env(args: TrainArgs, cfg: dict[str, Any]):
    """SB3 ``VecEnv`` of ``n_envs`` residual envs (``make_vec_env``) sharing one trial sequence.

    Raises:
        ValueError: a learning base (``learns``) with ``n_envs > 1`` (it learns from
            consecutive trials, which parallel envs would split), or bad env/wrapper settings.
    """
    spec = normalize_spec(cfg.get("base"))
    wrapper_kwargs = {**cfg.get("wrapper", {}), "base": spec}
    n_envs = int(cfg.get("n_envs", 1))
    if BASE_AGENTS[spec["agent"]].learns and n_envs > 1:
        raise ValueError(f"base {spec['agent']} needs n_envs=1: it learns from consecutive trials, which parallel "
                         "envs would split")
    vec_env = make_vec_env(make_residual_env, n_envs=n_envs,
                           env_kwargs={"env_kwargs": env_kwargs_of(cfg), **wrapper_kwargs})
    for rank in range(n_envs):
        vec_env.env_method("set_sequence_rank", rank, n_envs, indices=[rank])
    return vec_env


def make_native_env(args: TrainArgs, cfg: dict[str, Any], arms: int):
    """The native vector env of ``arms`` arms as an SB3 ``VecEnv`` (a pure residual over feedback + DOB).

    Raises:
        ValueError: a base other than ``ZeroFeedforward`` or wrapper settings the adapter does not have.
    """
    from .native_vec import NativeResidualVecEnv

    spec = normalize_spec(cfg.get("base"))
    if spec["agent"] != "ZeroFeedforward":
        raise ValueError(f"native_arms: the native adapter runs a pure residual over feedback + DOB, not over "
                         f"{spec['agent']}")
    from dolc_gym.scenarios import make_scenario

    if arms > 1 and make_scenario(cfg["scenario"]).shifts_task:
        raise ValueError(f"native_arms={arms} with scenario {cfg['scenario']!r}: it draws a new reference per arm and "
                         "trial, and the arms of a native batch share one reference; train with native_arms: 0 "
                         "(SB3's make_vec_env: n_envs separate envs, each its own reference) or native_arms: 1")
    wrapper = dict(cfg.get("wrapper", {}))
    extra = sorted(k for k, v in wrapper.items() if k not in ("residual_scale_nm", "include_reference", "normalize_obs",
                                                               "reward_scale")
                   and v not in ("online", 0, 0.0))
    if extra:
        raise ValueError(f"native_arms: the native adapter has no wrapper setting(s) {extra}")
    keep = {k: wrapper[k] for k in ("residual_scale_nm", "include_reference", "normalize_obs", "reward_scale")
            if k in wrapper}
    return NativeResidualVecEnv(arms, seed=args.seed, **keep, **env_kwargs_of(cfg))


def make_model(args: TrainArgs, cfg: dict[str, Any], vec_env, tensorboard_log: str | None = None):
    """The SB3 model of ``args.algo`` on ``vec_env``, seeded, started at its base (:func:`train.warmup.start_residual`:
    zero action layer, the configured initial std)."""
    model = algo_class(args.algo)(env=vec_env, seed=args.seed, verbose=args.verbose, device="cpu",
                                  tensorboard_log=tensorboard_log, **sb3_kwargs(args.algo, cfg))
    start = ResidualStart(**cfg.get("start", {}))
    from .warmup import _has_std

    start_residual(model, start.zero_init, start.initial_std if _has_std(model) else None)
    return model


def make_callbacks(args: TrainArgs, cfg: dict[str, Any], n_trials: int,
                   greedy: bool | None = None) -> tuple[ResidualStart, TrialBudgetCallback]:
    """The run's callbacks: the residual start (policy warm-up) and the trial budget (metrics, greedy shadows)."""
    label = f"{args.algo}/{spec_label(cfg.get('base'))}/{cfg['scenario']}"
    return (ResidualStart(**cfg.get("start", {})),
            TrialBudgetCallback(n_trials, progress=args.progress, greedy=args.greedy if greedy is None else greedy,
                                desc=label))


def train_run(args: TrainArgs) -> TrainResult:
    """Train one residual policy; write the run directory (see the module docstring)."""
    # -- 1. configuration ----------------------------------------------------------------------
    cfg = resolve_config(args)

    # -- 2. seeding (everything below is a function of args.seed) -------------------------------
    torch.set_num_threads(args.torch_threads)
    set_random_seed(args.seed)
    # The model's `seed=` re-seeds python/numpy/torch and the action space, and makes SB3 pass
    # seed + rank to env rank's first reset; TrialSequenceWrapper maps that back to `seed`, and
    # all later resets are unseeded (the run_trials convention: the same trials for every learner).

    # -- 3. environments -------------------------------------------------------------------------
    arms = args.native_arms or int(cfg.get("native_arms", 0))
    vec_env = make_native_env(args, cfg, arms) if arms else make_training_env(args, cfg)
    steps_per_trial = int(vec_env.get_attr("steps_per_trial")[0])
    control_dt_s = float(vec_env.get_attr("control_dt")[0])
    n_trials = args.trials if args.trials is not None else max(1, int(cfg.get("n_timesteps", 0)) // steps_per_trial)
    if arms and n_trials % arms:
        vec_env.close()
        raise ValueError(f"native_arms={arms}: the budget of {n_trials} trials is not a whole number of trials per arm")
    greedy = args.greedy and not arms  # shadows need the envs in this process (a DummyVecEnv)

    # -- 4. model (last policy layer zeroed: it starts as the base controller) --------------------
    run_dir = _run_dir(args, cfg)
    tb_dir = str(run_dir / "tb") if has_tensorboard() else None
    model = make_model(args, cfg, vec_env, tensorboard_log=tb_dir)

    # -- 5. run directory: config and versions ----------------------------------------------------
    run_dir.mkdir(parents=True)
    resolved = {
        "args": asdict(args), "algo": args.algo, "scenario": cfg["scenario"], "variant": args.variant,
        "base": normalize_spec(cfg.get("base")), "trials": n_trials, "native_arms": arms,
        "seed": args.seed, "eval_seed": eval_seed(args.seed),
        "steps_per_trial": steps_per_trial, "control_dt_s": control_dt_s,
        "env_kwargs": env_kwargs_of(cfg), "hyperparams": cfg, "argv": sys.argv,
        # the task(s) trained on (labels; under reference_shift the draws are about this task): what a held-out
        # evaluation (dolc-bench --methods pretrained) reports as trained_on
        "tasks": [task_label_of(cfg)],
    }
    write_yaml(run_dir / CONFIG_FILE, resolved)
    write_json(run_dir / VERSIONS_FILE, versions())

    # -- 6. learning, budget counted in trials ----------------------------------------------------
    start, callback = make_callbacks(args, cfg, n_trials, greedy)
    t0 = time.perf_counter()
    first = True
    try:
        while not callback.done:  # one call unless trials diverged (shorter than T)
            remaining = n_trials - len(callback.metrics)
            model.learn(total_timesteps=remaining * steps_per_trial, callback=[start, callback],
                        reset_num_timesteps=first, tb_log_name="tb", progress_bar=args.progress_bar)
            first = False
    finally:
        callback.close()
    wall = time.perf_counter() - t0

    # -- 7. artifacts (pickle-free: weights in policy.pt, their description in agent.json, the base
    #       through the Agent protocol in base.npz; no SB3 model.zip, whose loader un-pickles) ------
    if arms:
        from baselines.simple import ZeroFeedforward

        st = vec_env.venv.settings
        w = {"residual_scale_nm": vec_env.residual_scale_nm, "include_reference": vec_env.include_reference,
             "normalize_obs": vec_env.normalize_obs, "base_agent": ZeroFeedforward(), "frame_skip": st.frame_skip,
             "sim_dt": st.sim_dt}
    else:
        w = {k: vec_env.get_attr(k, indices=[0])[0]
             for k in ("residual_scale_nm", "include_reference", "normalize_obs", "base_agent", "frame_skip", "sim_dt")}
    timing = {"frame_skip": int(w["frame_skip"]), "sim_dt_s": float(w["sim_dt"]), "control_dt_s": control_dt_s,
              "steps_per_trial": steps_per_trial}
    gate = 1.0 if arms else float(vec_env.get_attr("gate", indices=[0])[0])
    # the deployed policy: with the snapshot gate the snapshot that last won its replay (policy.pt then holds
    # it, not the last trained weights), else the trained model
    snapshot = None if arms else vec_env.get_attr("snapshot", indices=[0])[0]
    snapshot_trial = None
    if snapshot is not None:
        snapshot_trial = int(vec_env.get_attr("snapshot_trial", indices=[0])[0]) + 1
    agent = ResidualPolicyAgent(model if snapshot is None else snapshot.policy, copy.deepcopy(w["base_agent"]),
                                w["residual_scale_nm"], w["include_reference"], w["normalize_obs"], freeze_base=False,
                                algo=args.algo, env_timing=timing, residual_gate=gate)
    agent.save(run_dir)
    assert (run_dir / POLICY_FILE).exists() and (run_dir / AGENT_FILE).exists() and (run_dir / BASE_FILE).exists()
    rows = callback.rows()
    _write_csv(run_dir / METRICS_FILE, rows)
    log = callback.trial_log(args.seed)
    write_json(run_dir / SUMMARY_FILE, {
        "wall_s": round(wall, 3), "env_steps": int(model.num_timesteps), "trials": len(rows),
        "extra_trials_discarded": len(callback.extra), "steps_per_s": round(model.num_timesteps / wall, 1),
        "cartesian_rms_mm": [round(1e3 * r["cartesian_rms_m"], 4) for r in rows],
        "greedy_cartesian_rms_mm": [round(1e3 * r["greedy_cartesian_rms_m"], 4) for r in rows
                                    if "greedy_cartesian_rms_m" in r],
        "diverged_trials": [r["trial"] for r in rows if r["diverged"]],
        "tasks": resolved["tasks"],
        "deployed_policy": (f"snapshot of trial {snapshot_trial}" if snapshot is not None
                            else "none (residual_gate 0: the base alone)" if gate == 0.0 else "trained"),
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




def run_cli(args: TrainArgs) -> None:
    """The work of ``dolc-train`` (:func:`train.cli.train_main`) once its flags parsed: train, then print
    the run directory and the per-trial RMS errors. A bad hyperparameter or scenario is a
    :class:`dolc_gym.cli.UsageError` naming it, raised before any training."""
    from dolc_gym.cli import UsageError

    try:
        resolve_config(args)
    except (ConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    res = train_run(args)
    rms = 1e3 * res.log.column("cartesian_rms_m")
    print(f"run dir: {res.run_dir}")
    print(f"wall time: {res.wall_s:.1f} s, {res.model.num_timesteps} env steps")
    cols = [("online", rms)]
    if "greedy_cartesian_rms_m" in res.log.metrics[0]:
        cols.append(("greedy", 1e3 * res.log.column("greedy_cartesian_rms_m")))
    for name, x in cols:
        if len(x) <= 30:
            print(f"Cartesian RMS per trial, {name} (mm): " + ", ".join(f"{v:.3f}" for v in x))
        else:
            marks = sorted({k for k in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000) if k <= len(x)} | {len(x)})
            print(f"Cartesian RMS (mm), {name}, at trial " + ", ".join(f"{k}: {x[k - 1]:.3f}" for k in marks)
                  + " (all trials: train_metrics.csv)")


#: ``python -m train.residual``: the same as ``dolc-train``.
main = train_main

if __name__ == "__main__":
    sys.exit(main())

"""Evaluate a trained residual policy, frozen and deterministic, on held-out evaluation trials.

Usage::

    python -m train.evaluate RUN_DIR [--trials K] [--seed S] [--base-learning {frozen,continue}] [--compare]

(or ``dolc-evaluate RUN_DIR ...``; a missing or broken run directory ends it with one line naming
it, exit 2).

The policy is rebuilt from the run directory as a :class:`train.agents.ResidualPolicyAgent` and
run by :func:`baselines.runner.run_trials` on the bare env of the run's config, seeded with the
evaluation seed (default ``seed + 10_000``, :data:`train.residual.EVAL_SEED_OFFSET`: trials no
learner saw in training). Writes ``eval_metrics.csv`` (the metrics of ``run_trials``) and
``eval_summary.json`` into ``RUN_DIR``.

A learning base (the hybrids) is restored to its post-training state at the start of every
evaluation trial (``--base-learning frozen``, default) or keeps learning across the evaluation
trials (``continue``).

``--compare`` adds the two "same trials" comparisons with the paper's learning controller
(:class:`baselines.rlc.RepetitiveLearningController`, with the settings of the run's base if that
is the learning controller, else the paper's) and
feedback + DOB alone (:class:`baselines.simple.ZeroFeedforward`), on the identical env settings:

1. learning curve: the learning controller on the run's training trials 1..M (same seed);
2. trained evaluation: the learning controller after those M trials, frozen as above, and
   zero feed-forward, on the same evaluation trials.

Both go, with the policy's own training and evaluation trials, into ``RUN_DIR/compare/`` in the
benchmark's results layout (:func:`dolc_gym.results.report.write_report`: ``per_trial.csv``, ``table.md``,
``summary.json`` with IQM/CI entries, ``config.json`` with provenance).

If the configured learning controller has no memory filter (the paper's law, which drifts after
a few tens of trials at 100 Hz), the same is done for it with the 20 Hz zero-phase memory filter
(``compare_rlc_filtered_*``), the robust variant of ``baselines.reproduce --long``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

import dolc_gym
from baselines.rlc import FILTERED_MEMORY_HZ, RepetitiveLearningController
from baselines.runner import TrialLog, run_trials
from baselines.simple import ZeroFeedforward

from .agents import FrozenLearner, ResidualPolicyAgent
from .runinfo import write_json

__all__ = ["evaluate", "compare_baselines", "load_run_config", "make_eval_env", "main"]

logger = logging.getLogger(__name__)



def load_run_config(run_dir: str | Path) -> dict[str, Any]:
    """The resolved ``config.yaml`` of a run directory, its files checked against the manifest (:mod:`train.rundir`).

    Raises:
        FileNotFoundError: the directory has no ``config.yaml``.
        baselines.agent.CheckpointError: (a ``ValueError``) a file that does not match the manifest,
            a file that is not valid YAML, or not a mapping with an ``env_kwargs`` mapping; the
            message names the file.
    """
    from baselines.agent import CheckpointError

    from .rundir import CONFIG_FILE, ManifestError, verify_manifest

    path = Path(run_dir) / CONFIG_FILE
    if not Path(run_dir).is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run directory")
    if not path.exists():
        raise FileNotFoundError(f"{run_dir}: no config.yaml; not a run directory of train.residual")
    try:
        verify_manifest(run_dir, required=False)
    except ManifestError as exc:
        raise CheckpointError(str(exc)) from None
    try:
        cfg = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path}: corrupt config.yaml, not valid YAML ({exc})") from exc
    if not isinstance(cfg, dict) or not isinstance(cfg.get("env_kwargs"), dict):
        raise CheckpointError(f"{path}: corrupt config.yaml: expected a mapping with an env_kwargs mapping, "
                              f"got {type(cfg).__name__}")
    return cfg


def run_setting(cfg: dict[str, Any], key: str, run_dir: Any, accepts: str, kind: str = "integer",
                ok: Any = None) -> Any:
    """The scalar ``config.yaml`` ``key`` checked by the project's validator (:mod:`dolc_gym._checks`: an
    ``"integer"`` or a ``"real"`` with ``ok``), else ``CheckpointError`` naming the file and the field."""
    from baselines.agent import CheckpointError
    from dolc_gym._checks import FINITE, integer, real

    where = Path(run_dir) / "config.yaml"
    if key not in cfg:
        raise CheckpointError(f"{where}: {key} must be {accepts}, got None (missing)")
    try:
        if kind == "integer":
            return integer(cfg[key], key, accepts, ok or (lambda n: True))
        return real(cfg[key], key, accepts, ok or FINITE)
    except ValueError as exc:
        raise CheckpointError(f"{where}: {exc}") from None


def run_seed(cfg: dict[str, Any], key: str, run_dir: Any) -> int:
    """``config.yaml``'s ``seed`` or ``eval_seed``, a non-negative integer, else ``CheckpointError`` naming it."""
    return run_setting(cfg, key, run_dir, "a non-negative integer", ok=lambda n: n >= 0)


def compare_settings(cfg: dict[str, Any], run_dir: Any) -> tuple[int, int, float]:
    """``(seed, trials, control_dt_s)`` of ``config.yaml``, which :func:`compare_baselines` replays, each
    checked (``CheckpointError`` naming the field)."""
    from dolc_gym._checks import POSITIVE

    return (run_seed(cfg, "seed", run_dir),
            run_setting(cfg, "trials", run_dir, "a positive integer (training trials)", ok=lambda n: n >= 1),
            run_setting(cfg, "control_dt_s", run_dir, "a positive finite number of seconds", "real", POSITIVE))


def make_eval_env(run_cfg: dict[str, Any]) -> gym.Env:
    """The bare ``TwoLinkDOB-v0`` env with the run's settings (scenario, frame_skip, ...)."""
    return dolc_gym.make_env(**run_cfg["env_kwargs"])  # the TimeLimit fitted to the task's trial


def _summary(log: TrialLog, **extra: Any) -> dict[str, Any]:
    rms = 1e3 * log.column("cartesian_rms_m")
    return {**extra, "trials": len(log.metrics), "wall_s": round(log.wall_s, 3),
            "cartesian_rms_mm": [round(float(x), 4) for x in rms],
            "cartesian_rms_mm_mean": round(float(np.mean(rms)), 4), "diverged": log.diverged}


def evaluate(run_dir: str | Path, n_trials: int = 10, seed: int | None = None, freeze_base: bool = True,
             compare: bool = False, progress: bool = False, record_series: bool = False,
             write: bool = True, trust_pickle: bool = False) -> TrialLog:
    """Run the frozen policy of ``run_dir`` deterministically on ``n_trials`` evaluation trials.

    Args:
        run_dir: a run directory of :mod:`train.residual`.
        n_trials: evaluation trials K.
        seed: seed of the first evaluation reset; default the run's ``eval_seed`` (seed + 10 000).
        freeze_base: restore a learning base (the hybrids) at every trial start.
        compare: also run the learning controller and zero feed-forward (module docstring).
        progress: progress bar.
        record_series: keep each trial's time series in the returned log (``tau_ff`` etc.).
        write: write ``eval_metrics.csv`` / ``eval_summary.json`` (and the comparison files).
        trust_pickle: load a run directory of an earlier version that holds only SB3's
            ``model.zip``, which is un-pickled: **runs code from the file** (see
            :meth:`train.agents.ResidualPolicyAgent.load`).

    Returns:
        The :class:`baselines.runner.TrialLog` of the policy.
    """
    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    seed = run_seed(cfg, "eval_seed", run_dir) if seed is None else int(seed)
    if compare:
        compare_settings(cfg, run_dir)  # before the policy's evaluation, not after it
    env = make_eval_env(cfg)
    agent = ResidualPolicyAgent.load(run_dir, freeze_base=freeze_base, trust_pickle=trust_pickle, env=env)
    log = run_trials(env, agent, n_trials, seed=seed, record_series=record_series, progress=progress,
                     desc=f"eval {agent.name}")
    env.close()
    if write:
        log.to_csv(run_dir / "eval_metrics.csv")
        write_json(run_dir / "eval_summary.json", _summary(log, seed=seed, freeze_base=freeze_base,
                                                         policy_clipped_steps=agent.clipped_steps))
    if compare:
        compare_baselines(run_dir, n_trials, seed, freeze_base=freeze_base, policy_log=log, progress=progress,
                          write=write)
    return log


def compare_baselines(run_dir: str | Path, n_trials: int, seed: int, freeze_base: bool = True,
                      policy_log: TrialLog | None = None, progress: bool = False,
                      write: bool = True) -> dict[str, TrialLog]:
    """The learning controller and zero feed-forward on the run's training and evaluation trials.

    Writes the benchmark's results layout (:func:`dolc_gym.results.report.write_report`) to
    ``RUN_DIR/compare/``: ``per_trial.csv``, ``table.md``, ``summary.json``, ``config.json``. Its
    "scenario" column names the phase: ``<scenario>, training trials`` (seed ``seed`` of the run,
    trials 1..M, learning) and ``<scenario>, held-out`` (the evaluation seed, frozen learners).

    Returns:
        ``{"rlc_train": ..., "rlc_eval": ..., "fb_dob_eval": ...}`` logs (and ``rlc_filtered_*``).
    """
    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    train_seed, train_trials, _ = compare_settings(cfg, run_dir)
    base = cfg.get("base")
    is_rlc = base == "rlc" or (isinstance(base, dict) and base.get("agent") == "RepetitiveLearningController")
    rlc_kwargs = dict((base.get("kwargs") or {}) if isinstance(base, dict) and is_rlc else {})
    variants = {"rlc": rlc_kwargs}
    if rlc_kwargs.get("memory_filter_hz") is None:
        variants["rlc_filtered"] = {**rlc_kwargs, "memory_filter_hz": FILTERED_MEMORY_HZ}
    logs: dict[str, TrialLog] = {}
    # one plant per seeded sequence: the same trials for every learner, none re-seeded (docs/protocol.md)
    for name, kw in variants.items():
        rlc = RepetitiveLearningController(**kw)
        logs[f"{name}_train"] = run_trials(make_eval_env(cfg), rlc, train_trials, seed=train_seed,
                                           progress=progress, desc=f"{name} train")
        logs[f"{name}_eval"] = run_trials(make_eval_env(cfg), FrozenLearner(rlc) if freeze_base else rlc, n_trials,
                                          seed=seed, progress=progress, desc=f"{name} eval")
    logs["fb_dob_eval"] = run_trials(make_eval_env(cfg), ZeroFeedforward(), n_trials, seed=seed, progress=progress,
                                      desc="zero eval")
    if write:
        write_comparison(run_dir, cfg, logs, policy_log, seed, freeze_base)
    return logs


def write_comparison(run_dir: Path, cfg: dict[str, Any], logs: dict[str, TrialLog], policy_log: TrialLog | None,
                     eval_seed: int, freeze_base: bool) -> Path:
    """The comparison in the benchmark's layout (see :func:`compare_baselines`); returns the folder."""
    import pandas as pd

    from dolc_gym.results.provenance import provenance
    from dolc_gym.results.report import per_trial_frame, rate_label, write_report

    out = run_dir / "compare"
    out.mkdir(exist_ok=True)
    rate = "@" + rate_label(1.0 / compare_settings(cfg, run_dir)[2])
    label = _base_label(cfg.get("base"))
    policy = f"{cfg['algo']}_residual({label}){rate}"
    train, held = f"{cfg['scenario']}, training trials", f"{cfg['scenario']}, held-out"
    rows: list[dict[str, Any]] = []

    env_kw = cfg.get("env_kwargs", {})
    stated = {"protocol": env_kw.get("protocol", "unstated"), "reward_source": env_kw.get("reward_source", "unstated")}

    def add(method: str, phase: str, seed: int, log_rows: list[dict[str, Any]]) -> None:
        rows.extend({"method": method, "scenario": phase, "seed": seed, **stated, **r} for r in log_rows)

    train_rows = pd.read_csv(run_dir / "train_metrics.csv").to_dict("records")
    add(policy, train, cfg["seed"], train_rows)
    if policy_log is not None:
        add(policy, held, eval_seed, policy_log.rows())
    for name, log in logs.items():
        key, phase = name.rsplit("_", 1)
        label = key + rate  # the controllers' keys (baselines.agent.Agent.key)
        add(label, train if phase == "train" else held, cfg["seed"] if phase == "train" else eval_seed, log.rows())
    config = {"command": "train.evaluate --compare", "run_dir": str(run_dir), "eval_seed": eval_seed,
              "freeze_base": freeze_base, "run_config": cfg, "filter_hz": FILTERED_MEMORY_HZ, "provenance": provenance()}
    write_report(per_trial_frame(rows), out, config, reference="rlc" + rate, marks=(1, 2, 5, 10, 20, 50, 100, 500),
                 plots=False, title=f"{cfg['algo']} residual over {label}, scenario {cfg['scenario']}, "
                                    f"seed {cfg['seed']}: same trials",
                 legend=f"Held-out trials: seed {eval_seed}, learners frozen after the {cfg['trials']} training "
                        f"trials ({'memory restored at every trial' if freeze_base else 'the base keeps learning'}).")
    return out


def _base_label(base: Any) -> str:
    """Short name of a run's base (a spec, or an earlier version's ``"feedback"``/``"rlc"``)."""
    from .bases import BaseSpecError, spec_label

    if isinstance(base, str):
        return base
    try:
        return spec_label(base)
    except BaseSpecError:
        return str(base)


def run_cli(a: Any) -> None:
    """The work of ``dolc-evaluate`` (:func:`train.cli.evaluate_main`) once its flags parsed. A missing
    or broken run directory is a :class:`dolc_gym.cli.UsageError` naming it (exit 2); refusing to
    un-pickle an old ``model.zip`` raises :class:`train.agents.UnsafeCheckpointError`."""
    from baselines.agent import CheckpointError
    from dolc_gym.cli import UsageError

    from .agents import UnsafeCheckpointError

    try:
        load_run_config(a.run_dir)
        if a.progress:
            logger.info("loading %s (its config, policy and base) and evaluating %d trials ...", a.run_dir, a.trials)
        log = evaluate(a.run_dir, a.trials, a.seed, freeze_base=a.base_learning == "frozen", compare=a.compare,
                       progress=a.progress, trust_pickle=a.trust_pickle)
    except UnsafeCheckpointError:
        raise
    except (FileNotFoundError, CheckpointError) as exc:
        raise UsageError(str(exc)) from None
    rms = 1e3 * log.column("cartesian_rms_m")
    print(f"evaluation Cartesian RMS (mm): mean {rms.mean():.3f}; per trial " + ", ".join(f"{x:.3f}" for x in rms))
    if a.compare:
        print((Path(a.run_dir) / "compare" / "table.md").read_text())


def main(argv: list[str] | None = None) -> int:
    """``python -m train.evaluate``: the same as ``dolc-evaluate`` (:func:`train.cli.evaluate_main`)."""
    from .cli import evaluate_main

    return evaluate_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())

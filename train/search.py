"""Hyperparameter search for the residual policies with Optuna, as rl-baselines3-zoo does it.

Usage::

    python -m train.search --algo tqc --n-trials 14 --timeout 1800 --budget 20 [--seed 0] [--out runs/search]

Each Optuna trial trains one residual policy from the algorithm's hyperparameter file (the
``dolc_gym/TwoLinkDOB-v0`` entry, :mod:`train.config`) with the sampled settings as overrides, on
``--scenario`` (nominal) for a fixed small budget of ``--budget`` training trials, seeded with
``--seed``. The objective (minimised) is the mean *greedy* Cartesian RMS error (mm) of the last
``--last`` training trials: the deterministic policy on shadow copies of those trials
(:mod:`train.callbacks`), i.e. what the policy has learnt, not its exploration noise. The sampler
is TPE with a fixed seed (``n_startup_trials`` random trials first); a median pruner compares the
greedy RMS at intermediate trials (``--report-at``) with the trials before and stops the
hopeless ones early.

Searched (off-policy SAC / TQC / CrossQ / TD3; PPO has its own space), chosen to cover what
matters in a 20-trial budget:

* ``gamma``: 0.9 / 0.95 / 0.98 / 0.99 (horizons of 0.1 to 1 s at 100 Hz);
* exploration noise: ``initial_std`` of the policy (SAC-type, normalised units) or TD3's
  ``noise_std``, log-uniform in [0.01, 0.3], and SAC-type's initial entropy coefficient
  (``ent_coef: auto_<x>``, x in {1, 0.1, 0.01});
* update-to-data ratio: ``gradient_steps`` 1 / 2 / 4 per env step (``train_freq`` 1);
* network size: ``net_arch`` [64, 64] / [256, 256] / [256, 256, 256];
* ``learning_rate`` log-uniform in [1e-4, 3e-3].

Writes ``<out>/<algo>/trials.json`` (every trial: settings, objective, state, greedy curve, wall
time) and ``summary.json`` (best settings, trials spent, wall time), after every trial.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["sample_params", "objective_value", "run_search", "main"]


def sample_params(trial, algo: str) -> dict[str, Any]:
    """Sample one setting; returns ``{override key: value}`` (keys of the resolved config)."""
    p: dict[str, Any] = {}
    if algo == "ppo":
        p["gamma"] = trial.suggest_categorical("gamma", [0.9, 0.95, 0.98, 0.99])
        p["learning_rate"] = trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True)
        p["n_epochs"] = trial.suggest_categorical("n_epochs", [5, 10, 20])
        p["policy_kwargs.log_std_init"] = trial.suggest_float("log_std_init", -4.0, -1.0)
        arch = trial.suggest_categorical("net_arch", ["64x64", "256x256"])
        p["policy_kwargs.net_arch"] = [int(x) for x in arch.split("x")]
        return p
    p["gamma"] = trial.suggest_categorical("gamma", [0.9, 0.95, 0.98, 0.99])
    p["learning_rate"] = trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True)
    p["gradient_steps"] = trial.suggest_categorical("gradient_steps", [1, 2, 4])
    arch = trial.suggest_categorical("net_arch", ["64x64", "256x256", "256x256x256"])
    layers = [int(x) for x in arch.split("x")]
    if algo == "crossq":
        p["policy_kwargs.net_arch"] = {"pi": layers, "qf": [2 * n for n in layers]}
    else:
        p["policy_kwargs.net_arch"] = layers
    std = trial.suggest_float("noise_std", 0.01, 0.3, log=True)
    if algo == "td3":
        p["noise_std"] = std
    else:
        p["start.initial_std"] = std
        p["ent_coef"] = f"auto_{trial.suggest_categorical('ent_coef_init', [1.0, 0.1, 0.01])}"
    return p


def objective_value(greedy_rms_m: list[float], last: int) -> float:
    """Mean greedy RMS (mm) of the last ``last`` trials seen so far."""
    x = 1e3 * np.asarray(greedy_rms_m[-last:], dtype=np.float64)
    return float(np.mean(x))


def _override_items(params: dict[str, Any]) -> list[str]:
    return [f"{k}={json.dumps(v)}" for k, v in params.items()]


def _train_one(algo: str, params: dict[str, Any], budget: int, seed: int, scenario: str, last: int,
               report_at: tuple[int, ...], trial, variant: str | None = None) -> dict[str, Any]:
    """Train with ``params``; report intermediate objectives to ``trial``; returns the record."""
    import optuna
    import torch
    from stable_baselines3.common.utils import set_random_seed

    from .callbacks import TrialBudgetCallback
    from .residual import TrainArgs, make_model, make_training_env, resolve_config

    class _Pruning(TrialBudgetCallback):
        pruned = False

        @property
        def done(self) -> bool:
            return self.pruned or len(self.metrics) >= self.n_trials

        def _on_step(self) -> bool:
            before = len(self.metrics)
            if not super()._on_step():
                return False
            n = len(self.metrics)
            if n != before and n in report_at:
                g = [self.greedy_metrics[k]["cartesian_rms_m"] for k in sorted(self.metrics) if k in self.greedy_metrics]
                trial.report(objective_value(g, last), step=n)
                if trial.should_prune():
                    self.pruned = True
                    return False
            return True

    args = TrainArgs(algo=algo, scenario=scenario, variant=variant, trials=budget, seed=seed,
                     override=_override_items(params), progress=False, greedy=True)
    cfg = resolve_config(args)
    torch.set_num_threads(1)
    set_random_seed(seed)
    vec_env = make_training_env(args, cfg)
    steps = int(vec_env.get_attr("steps_per_trial")[0])
    model = make_model(args, cfg, vec_env)
    from .warmup import ResidualStart

    start = ResidualStart(**cfg.get("start", {}))
    cb = _Pruning(budget, progress=False, greedy=True)
    t0 = time.perf_counter()
    first = True
    while not cb.done:
        model.learn(total_timesteps=(budget - len(cb.metrics)) * steps, callback=[start, cb],
                    reset_num_timesteps=first, progress_bar=False)
        first = False
    wall = time.perf_counter() - t0
    vec_env.close()
    ks = sorted(cb.metrics)
    greedy = [cb.greedy_metrics[k]["cartesian_rms_m"] for k in ks if k in cb.greedy_metrics]
    rec = {"params": params, "wall_s": round(wall, 1), "trials_run": len(ks),
           "greedy_rms_mm": [round(1e3 * g, 4) for g in greedy],
           "online_rms_mm": [round(1e3 * cb.metrics[k]["cartesian_rms_m"], 4) for k in ks]}
    if cb.pruned:
        rec["state"] = "pruned"
        raise optuna.TrialPruned(json.dumps(rec))
    rec["state"] = "complete"
    rec["value"] = objective_value(greedy, last)
    return rec


def run_search(algo: str, n_trials: int, timeout: float | None, budget: int = 20, seed: int = 0,
               scenario: str = "nominal", last: int = 3, report_at: tuple[int, ...] = (8, 14),
               out: str | Path = "runs/search", n_startup_trials: int = 5, variant: str | None = None) -> dict[str, Any]:
    """Run the study (module docstring); returns the summary written to ``<out>/<algo>/summary.json``."""
    import optuna

    from .runinfo import write_json

    folder = Path(out) / (algo if variant is None else f"{algo}_{variant}")
    folder.mkdir(parents=True, exist_ok=True)
    sampler = optuna.samplers.TPESampler(n_startup_trials=n_startup_trials, seed=seed, multivariate=True)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=0)
    study = optuna.create_study(direction="minimize", sampler=sampler, pruner=pruner,
                                study_name=f"dolc_{algo}")
    records: list[dict[str, Any]] = []
    t_start = time.perf_counter()

    def objective(trial) -> float:
        params = sample_params(trial, algo)
        t0 = time.perf_counter()
        try:
            rec = _train_one(algo, params, budget, seed, scenario, last, report_at, trial, variant)
        except optuna.TrialPruned as exc:
            rec = json.loads(str(exc))
            rec["number"] = trial.number
            records.append(rec)
            _write(rec_wall=time.perf_counter() - t0)
            raise
        rec["number"] = trial.number
        records.append(rec)
        _write(rec_wall=time.perf_counter() - t0)
        return rec["value"]

    def _write(rec_wall: float = 0.0) -> None:
        done = [r for r in records if r["state"] == "complete"]
        best = min(done, key=lambda r: r["value"]) if done else None
        summary = {"algo": algo, "variant": variant, "scenario": scenario, "budget_trials": budget, "seed": seed,
                   "objective": f"mean greedy Cartesian RMS (mm) of training trials {budget - last + 1}-{budget}",
                   "sampler": f"TPE(seed={seed}, n_startup_trials={n_startup_trials}, multivariate)",
                   "pruner": f"Median(n_startup_trials={n_startup_trials}) at trials {list(report_at)}",
                   "optuna_trials": len(records), "complete": len(done),
                   "pruned": sum(r["state"] == "pruned" for r in records),
                   "training_trials_spent": int(sum(r["trials_run"] for r in records)),
                   "wall_s": round(time.perf_counter() - t_start, 1),
                   "best": best}
        write_json(folder / "trials.json", records)
        write_json(folder / "summary.json", summary)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study.optimize(objective, n_trials=n_trials, timeout=timeout, catch=(FloatingPointError, ValueError))
    _write()
    return json.loads((folder / "summary.json").read_text())


def run_cli(a: Any) -> None:
    """The work of ``python -m train.search`` (:func:`train.cli.search_main`) once its flags parsed."""
    s = run_search(a.algo, a.n_trials, a.timeout, a.budget, a.seed, a.scenario, a.last, tuple(a.report_at), a.out,
                   a.startup, a.variant)
    print(json.dumps(s, indent=2))


def main(argv: list[str] | None = None) -> int:
    """``python -m train.search`` (:func:`train.cli.search_main`)."""
    from .cli import search_main

    return search_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())

"""The command lines of the training tools, ``dolc-train``, ``dolc-evaluate`` and ``python -m
train.search``, on the project's one front end (:mod:`dolc_gym.cli`): the arguments are parsed and
checked here, before torch, Stable-Baselines3 or the simulation are imported, so ``--help``,
``--version`` and a bad flag answer at once (one line, exit 2).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Any, Sequence

from dolc_gym.cli import UsageError, make_parser, run

from .algos import ALGOS, resolve

__all__ = ["TrainArgs", "build_train_parser", "parse_args", "train_main", "evaluate_main", "search_main"]

TRAIN_DOC = "Train an SB3 residual policy over any base controller (feedback + DOB, the learning controller, ILC, ...), in trials."
EVALUATE_DOC = "Evaluate a trained residual policy, frozen and deterministic, on held-out evaluation trials."
SEARCH_DOC = "Hyperparameter search for the residual policies with Optuna, as rl-baselines3-zoo does it."


@dataclass
class TrainArgs:
    """Arguments of a training run (the CLI flags, one to one)."""

    algo: str = "sac"
    """A name of :data:`train.algos.ALGOS` (``sac``, ``td3``, ``ppo``, ``tqc``, ``crossq``) or an SB3 class path ``module:Class``."""
    scenario: str | None = None
    """Scenario spec of the env (``nominal``, ``payload+coulomb``, ...); default the file's (nominal)."""
    variant: str | None = None
    """A variant entry of the hyperparameter file merged over the main one (e.g. ``hybrid``)."""
    trials: int | None = None
    """Training budget in trials; default the file's ``n_timesteps`` / steps per trial."""
    seed: int = 0
    """Seed of SB3 (python, numpy, torch, action space) and of the env's first reset."""
    override: list[str] = field(default_factory=list)
    """``key=value`` hyperparameter overrides (dotted keys for nested settings)."""
    env: dict[str, Any] = field(default_factory=dict)
    """Env settings applied after the overrides, as values (how ``dolc-bench`` passes its time law, limits, protocol)."""
    runs_dir: str = "runs"
    """Parent directory of the run directory."""
    hyperparams: str | None = None
    """Hyperparameter YAML file; default ``train/hyperparams/<algo>.yml``."""
    eval_trials: int = 0
    """If > 0, evaluate the frozen policy on this many held-out trials after training."""
    torch_threads: int = 1
    """``torch.set_num_threads``; 1 keeps the step rates steady on this 2-core machine."""
    progress: bool = True
    """Show the trial progress bar (trials, latest RMS error)."""
    native_arms: int = 0
    """Train on this many arms of the native vector env (:class:`train.native_vec.NativeResidualVecEnv`,
    one compiled batch; a pure residual over feedback + DOB, no greedy shadows; the budget counts the
    trials of all arms and must be a multiple of the arms); 0: the config's ``native_arms`` or SB3's
    ``make_vec_env`` of ``n_envs`` envs."""
    progress_bar: bool = False
    """SB3's own progress bar (``learn(progress_bar=True)``, in steps; needs ``rich`` and ``tqdm``)."""
    greedy: bool = True
    """Also play each training trial's greedy shadow (deterministic policy, no learning; see
    :mod:`train.callbacks`): ``greedy_*`` columns in ``train_metrics.csv``."""
    verbose: int = 0
    """SB3 verbosity."""
    protocol: str = "hardware"
    """``hardware`` (default) or ``sim`` (``docs/protocol.md``); an ``env.protocol`` override wins."""
    reward_source: str = "measured"
    """The reward's tip position: ``measured`` (default) or ``true``; an ``env.reward_source`` override wins."""

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad argument."""
        if self.algo not in ALGOS:
            resolve(self.algo)  # a user's SB3 class path: AlgorithmError (a ValueError) names it
        if not (isinstance(self.env, dict) and all(isinstance(k, str) for k in self.env)):
            raise ValueError(f"env must be a mapping of env setting names to values, got {self.env!r}")
        if self.trials is not None and not (isinstance(self.trials, int) and self.trials >= 1):
            raise ValueError(f"trials must be a positive integer, got {self.trials!r}")
        if not (isinstance(self.torch_threads, int) and self.torch_threads >= 1):
            raise ValueError(f"torch_threads must be a positive integer, got {self.torch_threads!r}")
        if not (isinstance(self.native_arms, int) and self.native_arms >= 0):
            raise ValueError(f"native_arms must be a non-negative integer, got {self.native_arms!r}")
        if not (isinstance(self.eval_trials, int) and self.eval_trials >= 0):
            raise ValueError(f"eval_trials must be a non-negative integer, got {self.eval_trials!r}")
        if not isinstance(self.seed, int):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        from dolc_gym._checks import check_choice
        from dolc_gym.protocol import PROTOCOLS, REWARD_SOURCES

        check_choice(self.protocol, "protocol", PROTOCOLS)
        check_choice(self.reward_source, "reward_source", REWARD_SOURCES)
        if self.scenario is not None:
            from dolc_gym.scenarios import make_scenario

            try:
                make_scenario(self.scenario)
            except (ValueError, TypeError, KeyError) as exc:
                raise ValueError(f"--scenario {self.scenario!r}: {exc}") from None


def build_train_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    d = TrainArgs()
    p = make_parser("dolc-train", TRAIN_DOC)
    p.add_argument("--algo", default=d.algo, metavar="ALGO",
                   help=f"one of {', '.join(ALGOS)} (train/algos.py), or an SB3 algorithm class path "
                        "module:Class (the hyperparameters of the built-in algorithm it subclasses, or --hyperparams)")
    p.add_argument("--scenario", default=None, help="scenario spec (default: the file's env_kwargs.scenario, nominal)")
    p.add_argument("--variant", default=None, help="variant entry of the hyperparameter file, e.g. hybrid")
    p.add_argument("--task", default=None, metavar="NAME",
                   help="task to train on (dolc_gym.task.TASKS: circle, figure8, rose, pick_place, joint_multisine); "
                        "default the env's circle. Sets env.task")
    p.add_argument("--task-kwargs", type=_json_object, default=None, metavar="JSON",
                   help='the task\'s settings, e.g. \'{"petals": 5}\'. Sets env.task_kwargs')
    p.add_argument("--trials", type=int, default=None, help="training budget in trials (default: n_timesteps / T)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE",
                   help="hyperparameter overrides, e.g. learning_rate=1e-3 policy_kwargs.net_arch=[64,64] "
                        "'base={agent: RepetitiveLearningController, kwargs: {memory_filter_hz: 20}}'")
    p.add_argument("--runs-dir", default=d.runs_dir)
    p.add_argument("--hyperparams", default=None, help="YAML file (default train/hyperparams/<algo>.yml)")
    p.add_argument("--eval-trials", type=int, default=d.eval_trials)
    p.add_argument("--torch-threads", type=int, default=d.torch_threads)
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.add_argument("--native-arms", type=int, default=0,
                   help="train on N arms of the native vector env (pure residual; the budget counts all arms' trials)")
    p.add_argument("--progress-bar", action="store_true", help="SB3's own progress bar (in env steps)")
    p.add_argument("--no-greedy", dest="greedy", action="store_false",
                   help="skip the greedy shadow trials (deterministic policy on a copy of each training trial)")
    p.add_argument("--protocol", choices=("hardware", "sim"), default=d.protocol,
                   help="hardware (default): learn only from own executions and measured signals; sim: privileged "
                        "replays allowed, each counted (docs/protocol.md)")
    p.add_argument("--reward-source", choices=("measured", "true"), default=d.reward_source,
                   help="the reward's tip position: measured joint angles' forward kinematics (default) or true")
    p.add_argument("--verbose", type=int, default=d.verbose)
    return p


def _json_object(text: str) -> dict[str, Any]:
    import json

    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"a JSON object of the task's settings, got {text!r}")
    return value


def _args_of(ns: argparse.Namespace) -> TrainArgs:
    """Parsed flags -> :class:`TrainArgs` (``--task``/``--task-kwargs`` go to its ``env``)."""
    kw = vars(ns)
    task, task_kwargs = kw.pop("task", None), kw.pop("task_kwargs", None)
    env: dict[str, Any] = {}
    if task is not None:
        env["task"] = task
    if task_kwargs is not None:
        env["task_kwargs"] = task_kwargs
    return TrainArgs(**kw, env=env)


def parse_args(argv: list[str] | None = None) -> TrainArgs:
    """CLI flags -> :class:`TrainArgs`."""
    return _args_of(build_train_parser().parse_args(argv))


def train_main(argv: Sequence[str] | None = None) -> int:
    """``dolc-train``: train, then print the run directory and the per-trial RMS errors; a bad argument,
    hyperparameter or scenario is one line naming it (exit 2), before any training."""

    def body(argv: Sequence[str] | None) -> None:
        args = _args_of(build_train_parser().parse_args(argv))
        from .residual import run_cli

        run_cli(args)

    return run("dolc-train", body, argv)


def evaluate_main(argv: Sequence[str] | None = None) -> int:
    """``dolc-evaluate RUN_DIR``: a missing or broken run directory is one line naming it (exit 2)."""

    def body(argv: Sequence[str] | None) -> None:
        p = make_parser("dolc-evaluate", EVALUATE_DOC)
        p.add_argument("run_dir")
        p.add_argument("--trials", type=int, default=10, help="evaluation trials K")
        p.add_argument("--seed", type=int, default=None, help="evaluation seed (default: the run's seed + 10000)")
        p.add_argument("--base-learning", choices=("frozen", "continue"), default="frozen")
        p.add_argument("--compare", action="store_true", help="also run the learning controller and zero feed-forward")
        p.add_argument("--no-progress", dest="progress", action="store_false")
        p.add_argument("--trust-pickle", action="store_true",
                       help="UNSAFE: also load an old run directory that has only SB3's model.zip, which is un-pickled "
                            "and so runs code from the file; only for files you trust")
        a = p.parse_args(argv)
        if a.trials < 1:
            raise UsageError(f"--trials must be >= 1, got {a.trials}")
        from .evaluate import run_cli

        run_cli(a)

    return run("dolc-evaluate", body, argv)


def search_main(argv: Sequence[str] | None = None) -> int:
    """``python -m train.search``: the study's best settings as JSON."""

    def body(argv: Sequence[str] | None) -> None:
        p = make_parser("python -m train.search", SEARCH_DOC)
        p.add_argument("--algo", choices=list(ALGOS), required=True)
        p.add_argument("--variant", default=None)
        p.add_argument("--n-trials", type=int, default=14, help="Optuna trials")
        p.add_argument("--timeout", type=float, default=None, help="wall-time limit of the study (s)")
        p.add_argument("--budget", type=int, default=20, help="training trials per Optuna trial")
        p.add_argument("--last", type=int, default=3, help="objective: mean greedy RMS of the last N training trials")
        p.add_argument("--report-at", type=int, nargs="*", default=[8, 14], help="training trials at which to prune")
        p.add_argument("--startup", type=int, default=5, help="random trials before TPE (and before pruning)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--scenario", default="nominal")
        p.add_argument("--out", default="runs/search")
        a = p.parse_args(argv)
        for flag in ("n_trials", "budget", "last"):
            if getattr(a, flag) < 1:
                raise UsageError(f"--{flag.replace('_', '-')} must be >= 1, got {getattr(a, flag)}")
        from .search import run_cli

        run_cli(a)

    return run("python -m train.search", body, argv)

"""``dolc-bench``: every controller on the same trials, scenarios and seeds; the comparison tables.

Usage (also ``python -m bench``)::

    dolc-bench                                   # the default comparison (below)
    dolc-bench --methods rlc,rlc@100Hz,ilc_norm_opt --scenarios nominal --seeds 5 --trials 50
    dolc-bench --limits paper                    # no feed-forward clip, no divergence stops
    dolc-bench --long                            # 300 trials: long-term stability
    dolc-bench --resume                          # finish an interrupted run
    dolc-bench --list                            # the method and scenario names

Defaults: ``nominal``, ``payload+coulomb`` (repeating plant change) and
``nonrepeating+sensor_noise`` (non-repeating disturbance and noise); seeds 0-9; 20 trials;
every non-RL method at 1 kHz, the paper's law also at 100 Hz (``rlc@100Hz``, the RL rate) and the
online PPO residual at 100 Hz; the benchmark's limits (``--limits benchmark``: +-100 N m
feed-forward clip, stops at 1 rad joint error or 50 rad/s), every engagement of which is marked
in the tables.

Protocol (``docs/protocol.md``): ``--protocol hardware`` (default) lets a method learn only from its
own executions and measured signals; ``--protocol sim`` allows privileged copies of the plant, each
counted, and labels the run (folder ``<name>-sim``, a ``protocol`` column in every row).

Trials: seed ``s`` of a scenario is the trial sequence of ``gymnasium.make(...).reset(seed=s)``
followed by unseeded resets, identical for every method (the env draws the scenario from its own
generator, whatever the agent does). Learners start from scratch. A *unit* is one method (at one
control rate) on one scenario and one seed; each is written atomically to ``units/`` with its
identity and checksum as it completes (:mod:`bench.units`), so an interrupted run loses nothing
finished, and ``--resume`` verifies every stored unit and recomputes what is missing or invalid.
A unit that fails is recorded under ``failures/`` and the others go on; the exit status is 1 if
any failed, 130 after SIGINT, 143 after SIGTERM, 2 for bad arguments. Results do not depend on
``--workers``.

Outputs in ``results/<name>/`` (:mod:`dolc_gym.results.report`): ``table.md`` (also printed),
``per_trial.csv``, ``summary.json``, ``config.json`` (settings and provenance),
``learning_curves_*.png``, ``final_rms.png``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Sequence

from dolc_gym.cli import run
from dolc_gym.io import read_json, write_json_atomic
from dolc_gym.protocol import DEFAULT_PROTOCOL, PROTOCOLS, REWARD_SOURCES
from dolc_gym.results.provenance import provenance

from ._cli import Interrupted, UsageError, execution_workers, interruptible, make_parser
from ._cli import UnitProgress as Progress
from .executor import Item, Outcome, run_items
from .ray_backend import BackendError
from .units import (
    DEFAULT_TASK,
    FolderError,
    FolderLock,
    check_name,
    code_hash,
    load_unit,
    prepare_folder,
    settings_hash,
    split_track,
    track_key,
    unit_path,
    unit_record,
)

logger = logging.getLogger(__name__)

DEFAULT_SCENARIOS = ("nominal", "payload+coulomb", "nonrepeating+sensor_noise")
DEFAULT_SEEDS = 10
TIME_LAWS = ("smooth", "constant")
RESET_MODES = ("identical", "continuous")
#: ``--limits`` names -> the :mod:`dolc_gym.sim` settings they stand for (imported when a run starts: a
#: tool's ``--help`` and ``--version`` load neither numba nor SciPy).
LIMITS = {"benchmark": "BENCHMARK_LIMITS", "paper": "PAPER_LITERAL_LIMITS"}


def limits_of(name: str) -> dict[str, Any]:
    from dolc_gym import sim

    return getattr(sim, LIMITS[name])
#: Settings that define a results folder (a resume must match them).
IDENTITY = ("methods", "tasks", "scenarios", "seeds", "trials", "time_law", "reset_mode", "frame_skip", "limits",
            "pretrained", "protocol", "reward_source")
#: What a results folder from before an identity entry existed holds for it.
IDENTITY_DEFAULTS: dict[str, Any] = {"tasks": {DEFAULT_TASK: {}}}


def _csv_list(text: str) -> list[str]:
    items = [s.strip() for s in text.split(",")]
    if not any(items) or not all(items):  # "--methods ," or "a,,b": never the defaults in silence
        raise argparse.ArgumentTypeError(f"a comma list of names, got {text!r}")
    return items


def _json_object(text: str) -> dict[str, Any]:
    import json

    try:
        value = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc}): {text!r}") from None
    if not isinstance(value, dict) or not all(isinstance(v, dict) for v in value.values()):
        raise argparse.ArgumentTypeError(f'a JSON object {{task name: {{setting: value}}}}, e.g. \'{{"rose": {{"petals": 5}}}}\', '
                                         f"got {text!r}")
    return value


#: The most seeds one run takes (a typo such as 300000000 is refused, not allocated).
MAX_SEEDS = 100_000


def _seeds(text: str) -> list[int]:
    """``"3"`` -> [0, 1, 2] (a count); ``"4,7,9"`` -> [4, 7, 9]; ``"10-12"`` -> [10, 11, 12]."""
    try:
        if "," in text:
            seeds = [int(s) for s in _csv_list(text)]
        elif "-" in text.strip("-"):
            a, b = text.split("-")
            if int(b) - int(a) >= MAX_SEEDS:
                raise argparse.ArgumentTypeError(f"--seeds {text}: more than {MAX_SEEDS} seeds")
            seeds = list(range(int(a), int(b) + 1))
        else:
            if int(text) > MAX_SEEDS:  # refused before the list is built
                raise argparse.ArgumentTypeError(f"--seeds {text}: more than {MAX_SEEDS} seeds")
            seeds = list(range(int(text)))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds takes a count (3 = seeds 0,1,2), a list (0,4,7) or a range "
                                         f"(10-12), got {text!r}")
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"--seeds must name distinct non-negative seeds, got {text!r}")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    ap = make_parser("dolc-bench", __doc__ or "",
                     epilog="Methods, scenarios, tasks and presets: dolc-bench --list (add @RATE to a method for another "
                            "control rate, e.g. rlc@100Hz).")
    ap.add_argument("--methods", type=_csv_list, default=None,
                    help="comma list of NAME or NAME@RATE (default: the comparison above)")
    ap.add_argument("--scenarios", type=_csv_list, default=None, help="comma list; combine components with '+'")
    ap.add_argument("--tasks", type=_csv_list, default=None,
                    help="comma list of reference families (default circle, the paper's; --list shows them with "
                         "their torque peaks)")
    ap.add_argument("--task-kwargs", type=_json_object, default=None,
                    help="settings of the tasks, as JSON: {\"rose\": {\"petals\": 5}, \"circle\": {\"radius_m\": 0.2}}")
    ap.add_argument("--seeds", type=_seeds, default=None,
                    help=f"a count N (seeds 0..N-1), a list or a range (default {DEFAULT_SEEDS}: seeds 0-{DEFAULT_SEEDS - 1})")
    ap.add_argument("--trials", type=int, default=None, help="trials per seed (default 20; 300 with --long)")
    ap.add_argument("--time-law", choices=TIME_LAWS, default="smooth")
    ap.add_argument("--reset-mode", choices=RESET_MODES, default="identical")
    ap.add_argument("--limits", choices=tuple(LIMITS), default="benchmark",
                    help="benchmark: +-100 N m clip, 1 rad / 50 rad/s stops; paper: none (the paper's setting)")
    ap.add_argument("--protocol", choices=PROTOCOLS, default=DEFAULT_PROTOCOL,
                    help="hardware (default): methods learn only from their own executions and measured signals; "
                         "sim: privileged copies of the plant allowed, each counted (docs/protocol.md); sim runs "
                         "are labelled in every table and their folder name ends in -sim")
    ap.add_argument("--reward-source", choices=REWARD_SOURCES, default="measured",
                    help="the RL reward's tip position: measured (forward kinematics of the measured angles, "
                         "default) or true (privileged under sensor noise; labelled)")
    ap.add_argument("--frame-skip", type=int, default=1,
                    help="agent decimation of methods given without @RATE (default 1: 1 kHz; RL methods: 100 Hz)")
    ap.add_argument("--preset", default=None, help="a named configuration (see --list); explicit flags override it")
    ap.add_argument("--long", action="store_true", help="the same as --preset long (300 trials, results/long)")
    ap.add_argument("--workers", type=int, default=None,
                    help="processes, or CPUs of a local Ray (default: the CPUs this process may use)")
    ap.add_argument("--backend", choices=("process", "ray"), default="process",
                    help="process: a local process pool; ray: Ray tasks (local, or --address of a cluster)")
    ap.add_argument("--address", default=None,
                    help="with --backend ray: the cluster to connect to (auto, ray://host:10001); default: start a local Ray")
    ap.add_argument("--name", default=None, help="results/<name> (default 'default', 'long' with --long)")
    ap.add_argument("--results-dir", default="results", help="parent folder of the run (default results/)")
    ap.add_argument("--resume", action="store_true", help="continue an interrupted run in the same folder")
    ap.add_argument("--allow-version-change", action="store_true",
                    help="with --resume: accept units computed by other code or library versions")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing results folder made by dolc-bench")
    ap.add_argument("--pretrained", default=None, help="SB3 run directory for the 'pretrained' method")
    ap.add_argument("--trust-pickle", action="store_true",
                    help="with --pretrained: allow a run directory of an earlier version that holds its policy only "
                         "in SB3's model.zip, which is loaded by un-pickling (runs code from the file)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress output")
    ap.add_argument("--list", action="store_true", help="print method and scenario names and exit")
    return ap


def method_legend(specs: list[str], method_specs: dict[str, str] | None = None) -> str:
    """A Markdown legend of method names or row labels (``method_specs``: row label -> the spec given)."""
    from .methods import method

    given = method_specs or {}
    return "\n".join(f"- `{s}`: {method(given.get(s, s).split('@')[0]).label}" for s in specs)


def task_legend() -> str:
    """The tasks (``--tasks``) with their period and inverse-dynamics torque peaks, for ``--list``."""
    from dolc_gym.physics import ArmParams
    from dolc_gym.task import TASKS, make_task, torque_peaks

    lines = ["tasks (--tasks NAME, settings in --task-kwargs; peak |tau| per joint of the rigid-body inverse dynamics "
             "along the default reference, Table-1 arm, N m: the benchmark's +-100 N m clip bounds the feed-forward "
             "only, beside the DOB's and the feedback's share):"]
    for name, cls in TASKS.items():
        task = make_task(name)
        peaks = torque_peaks(task, ArmParams())
        doc = (cls.__doc__ or "").strip().splitlines()[0].rstrip(".")
        lines.append(f"- `{name}` (T = {task.period_s:g} s): {doc}; peak |tau| {peaks[0]:.1f}, {peaks[1]:.1f} N m")
    return "\n".join(lines)


def _kind(cfg: dict[str, Any], label: str) -> str:
    from .methods import method

    return method(cfg["method_specs"][label].split("@")[0]).kind


def apply_preset(args: argparse.Namespace) -> argparse.Namespace:
    """Fill the settings the command line left unset from ``--preset`` (or ``--long``)."""
    from .presets import PRESETS

    name = args.preset or ("long" if args.long else None)
    if name is None:
        return args
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
    p = PRESETS[name]
    if args.methods is None and "methods" in p:
        args.methods = _csv_list(p["methods"])
    if args.scenarios is None and "scenarios" in p:
        args.scenarios = _csv_list(p["scenarios"])
    if args.tasks is None and "tasks" in p:
        args.tasks = _csv_list(p["tasks"])
    if args.seeds is None and "seeds" in p:
        args.seeds = list(range(int(p["seeds"])))
    if args.trials is None and "trials" in p:
        args.trials = int(p["trials"])
    if args.name is None:
        args.name = p.get("name", name)
    return args


def resolve(args: argparse.Namespace) -> dict[str, Any]:
    """Validate the selection (raises :class:`UsageError` naming the bad value)."""
    from dolc_gym.scenarios import make_scenario

    from .methods import DEFAULT_METHODS, resolve_method

    args = apply_preset(args)
    specs = args.methods or list(DEFAULT_METHODS)
    runs = {}
    for spec in specs:
        try:
            run = resolve_method(spec, args.frame_skip if args.frame_skip >= 1 else 1)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if run.label in runs:
            raise UsageError(f"--methods lists {run.label} twice ({runs[run.label]!r} and {spec!r})")
        runs[run.label] = spec
    canon: list[str] = []
    for s in args.scenarios or list(DEFAULT_SCENARIOS):
        try:
            name = make_scenario(s).name
        except (ValueError, TypeError) as exc:
            raise UsageError(str(exc)) from None
        if name not in canon:
            canon.append(name)
    tasks = resolve_tasks(args.tasks or [DEFAULT_TASK], args.task_kwargs or {})
    pretrained = None
    if args.trust_pickle and not args.pretrained:
        raise UsageError("--trust-pickle applies only to --pretrained RUN_DIR")
    if args.pretrained and not any(spec.split("@")[0] == "pretrained" for spec in specs):
        raise UsageError("--pretrained RUN_DIR is used only by the method 'pretrained'; add it to --methods")
    if any(spec.split("@")[0] == "pretrained" for spec in specs):
        if not args.pretrained:
            raise UsageError("method 'pretrained' needs --pretrained RUN_DIR")
        run_dir = Path(args.pretrained)
        if not (run_dir / "config.yaml").is_file():
            raise UsageError(f"--pretrained {args.pretrained}: not a run directory of train.residual (no config.yaml)")
        try:  # up front: its files bound together and its agent.json readable, not a failure per unit later
            from train.evaluate import load_run_config
            from train.rundir import AGENT_FILE

            load_run_config(run_dir)
            if not isinstance(read_json(run_dir / AGENT_FILE), dict):
                raise ValueError(f"{run_dir / AGENT_FILE}: must hold a JSON object")
        except ImportError as exc:
            raise UsageError(f"method 'pretrained' needs the rl extra (pip install 'dolc_gym[rl]'): {exc}") from None
        except (OSError, ValueError) as exc:
            raise UsageError(f"--pretrained {args.pretrained}: {exc}") from None
        pretrained = str(run_dir.resolve())
        from .rl import trained_on

        args.pretrained_seen = trained_on(load_run_config(run_dir))
    trials = args.trials if args.trials is not None else 20
    if trials < 1:
        raise UsageError("--trials must be >= 1")
    workers = execution_workers(args)
    if args.frame_skip < 1 or 2000 % args.frame_skip:
        raise UsageError("--frame-skip must be a positive divisor of the 2000 steps of a trial")
    name = args.name if args.name is not None else "default"
    if args.protocol != DEFAULT_PROTOCOL and not name.endswith(f"-{args.protocol}"):
        name += f"-{args.protocol}"  # a sim run is labelled in its folder name too
    try:
        check_name(name)
    except FolderError as exc:
        raise UsageError(str(exc)) from None
    env_kwargs = {"time_law": args.time_law, "reset_mode": args.reset_mode, **limits_of(args.limits),
                  "protocol": args.protocol, "reward_source": args.reward_source}
    return {
        "protocol": args.protocol, "reward_source": args.reward_source,
        "methods": list(runs), "method_specs": runs, "scenarios": canon, "tasks": tasks,
        "tracks": [track_key(t, sc) for t in tasks for sc in canon],
        "seeds": args.seeds or list(range(DEFAULT_SEEDS)), "trials": trials, "time_law": args.time_law,
        "reset_mode": args.reset_mode, "frame_skip": args.frame_skip, "limits": args.limits,
        "env_kwargs": env_kwargs, "pretrained": pretrained, "workers": workers, "name": name,
        "backend": args.backend, "address": args.address, "trust_pickle": bool(args.trust_pickle),
    }


def resolve_tasks(names: list[str], kwargs: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``{task label: env settings}`` of the tasks named (``{}`` for the paper's circle: the env's
    default); raises :class:`UsageError` naming a bad task or setting."""
    from dolc_gym.physics import ArmParams
    from dolc_gym.task import make_task

    unused = set(kwargs) - set(names)
    if unused:
        raise UsageError(f"--task-kwargs names {sorted(unused)}, which --tasks does not list")
    tasks: dict[str, dict[str, Any]] = {}
    default = make_task(DEFAULT_TASK)
    for name in names:
        try:
            task = make_task(name, kwargs.get(name))
            task.check_reachable(ArmParams())
        except (ValueError, TypeError) as exc:
            raise UsageError(f"--tasks {name}: {exc}") from None
        if task.label in tasks:
            raise UsageError(f"--tasks lists {task.label} twice")
        tasks[task.label] = {} if task == default else {"task": task.name, "task_kwargs": task.to_dict()}
    return tasks


def _run_dir_hash(run_dir: str | None) -> str | None:
    """A hash of a pretrained run directory's agent files (:func:`train.rundir.identity_hash`): retraining
    into it, or replacing any of its files, changes the units' identity."""
    from train.rundir import identity_hash

    return identity_hash(run_dir)


def _unit_settings(cfg: dict[str, Any], label: str, track: str) -> str:
    from .methods import resolve_method, source_hash

    run = resolve_method(cfg["method_specs"][label], cfg["frame_skip"])
    pre = cfg["pretrained"] if run.name == "pretrained" else None
    if "_pretrained_hash" not in cfg:
        cfg["_pretrained_hash"] = _run_dir_hash(cfg["pretrained"])
    settings = {"env": cfg["env_kwargs"], "frame_skip": run.frame_skip, "method_env": run.method.env_kwargs,
                "pretrained": pre, "pretrained_files": cfg["_pretrained_hash"] if pre else None}
    task = cfg.get("tasks", {}).get(split_track(track)[0])
    if task:  # not the paper's circle (whose units keep the identity they had before tasks had names)
        settings["task"] = task
    if run.method.source is not None:  # a user's method: its source files are part of the identity
        settings["source"] = {"path": run.method.source, "files": source_hash(run.method)}
    return settings_hash(settings)


def _expected(cfg: dict[str, Any], label: str, track: str, seed: int) -> dict[str, Any]:
    return {"method": label, "scenario": track, "seed": seed, "n_trials": cfg["trials"],
            "settings": _unit_settings(cfg, label, track)}


def verify_units(cfg: dict[str, Any], units: Path, code: str | None,
                 versions: dict[str, str] | None = None) -> tuple[dict, dict[tuple, str]]:
    """Stored valid units ``{(label, track, seed): record}`` and the invalid ones with the reason.

    ``code``, ``versions``: the source hash and library versions a unit must carry (``None``: any),
    compared per unit, not only in the folder's ``config.json``.
    """
    valid, invalid = {}, {}
    for scenario in cfg["tracks"]:
        for label in cfg["methods"]:
            for s in cfg["seeds"]:
                exp = _expected(cfg, label, scenario, s)
                if code is not None:
                    exp["code"] = code
                if versions is not None:
                    exp["versions"] = versions
                rec, why = load_unit(unit_path(units, label, scenario, s), exp)
                if rec is not None:
                    valid[label, scenario, s] = rec
                elif why != "missing":
                    invalid[label, scenario, s] = why
    return valid, invalid


def plan(cfg: dict[str, Any], done: dict) -> list[Item]:
    """Work items still to run: batched methods get all their missing seeds in one item (one per seed
    where the reference changes per trial: the arms of a batch share one reference)."""
    from dolc_gym.scenarios import make_scenario

    todo: list[Item] = []
    for scenario in cfg["tracks"]:
        shifts = make_scenario(split_track(scenario)[1]).shifts_task
        for label in cfg["methods"]:
            missing = tuple(s for s in cfg["seeds"] if (label, scenario, s) not in done)
            if not missing:
                continue
            if _kind(cfg, label) == "vector" and not shifts:
                todo.append((label, scenario, missing))
            else:
                todo += [(label, scenario, (s,)) for s in missing]
    # heaviest first so a pool stays busy
    return sorted(todo, key=lambda u: (_kind(cfg, u[0]) != "sb3", _kind(cfg, u[0]) == "vector"))


def per_trial_rows(cfg: dict[str, Any], valid: dict) -> list[dict[str, Any]]:
    """Flat per-trial rows of every valid unit (the input of :func:`dolc_gym.results.report.per_trial_frame`)."""
    import numpy as np

    from baselines.runner import flatten_metrics

    from .methods import resolve_method

    rows = []
    for (label, track, seed), rec in valid.items():
        run = resolve_method(cfg["method_specs"][label], cfg["frame_skip"])
        n = len(rec["trials"])
        task, scenario = split_track(track)
        for t, m in enumerate(rec["trials"], start=1):
            rows.append({"method": label, "task": task, "scenario": scenario, "time_law": cfg["time_law"],
                         "protocol": run.method.protocol or cfg["env_kwargs"].get("protocol", "sim"),
                         "reward_source": cfg["env_kwargs"].get("reward_source", "measured"), "seed": seed, "trial": t,
                         "control_rate_hz": 1.0 / (1e-3 * run.frame_skip),
                         "wall_s_per_trial": rec["wall_s"] / n,
                         **flatten_metrics({k: np.asarray(v) if isinstance(v, list) else v for k, v in m.items()})})
    return rows


def execute(cfg: dict[str, Any], out: Path, resume: bool = False, allow_version_change: bool = False,
            plots: bool = True, quiet: bool = False, legend: str = "") -> tuple[int, dict[str, Any]]:
    """Run (or finish) the configuration ``cfg`` into the folder ``out`` (prepared by the caller,
    locked) and write the report; returns ``(exit status, summary)`` with status 0, or 1 if a unit
    failed."""
    from dolc_gym.results.report import per_trial_frame, write_report

    units = out / "units"
    failures = out / "failures"
    units.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    code = code_hash()
    prov = provenance()
    history: list[dict[str, Any]] = []
    if resume and cfg_path.exists():
        try:
            old = read_json(cfg_path)
        except ValueError as exc:
            raise FolderError(str(exc)) from None
        diff = [k for k in IDENTITY if old.get(k, IDENTITY_DEFAULTS.get(k)) != cfg.get(k)]
        if diff:
            raise FolderError(f"{out} holds a run with different {diff}; use another --name or --overwrite")
        was = old.get("provenance", {}).get("versions", {})
        changes = [f"code {old.get('code_hash')} -> {code}"] if old.get("code_hash") != code else []
        changes += [f"{k} {was.get(k)} -> {prov['versions'].get(k)}" for k in sorted(set(was) | set(prov["versions"]))
                    if was.get(k) != prov["versions"].get(k)]
        if changes and not allow_version_change:
            raise FolderError(f"{out} was computed by other code or library versions ({'; '.join(changes)}); "
                              "rerun from scratch (--overwrite) or pass --allow-version-change")
        history = old.get("invocations", [])
        prov_first, code_first = old.get("provenance", prov), old.get("code_hash", code)
    else:
        prov_first, code_first = prov, code
    meta = {k: cfg.get(k) for k in (*IDENTITY, "method_specs", "env_kwargs", "workers", "name", "backend", "address")}
    meta.update(code_hash=code_first, provenance=prov_first,
                invocations=history + [{"code_hash": code, "provenance": prov, "resume": resume}])
    write_json_atomic(cfg_path, meta)

    if resume and not quiet and units.is_dir():
        logger.info("checking %d stored units (identity, checksum) ...", sum(1 for _ in units.glob("*.json")))
    valid, invalid = verify_units(cfg, units, None if allow_version_change else code,
                                  None if allow_version_change else prov["versions"])
    if invalid:  # a warning about discarded results, shown even with --quiet
        logger.warning("re-running %d invalid unit(s):%s", len(invalid),
                    "".join(f"\n  {unit_path(units, label, scenario, seed).name}: {why}"
                            for (label, scenario, seed), why in invalid.items()))
    todo = plan(cfg, valid)
    n_units = sum(len(i[2]) for i in todo)
    total = len(cfg["methods"]) * len(cfg["tracks"]) * len(cfg["seeds"])
    n_tasks = len(cfg.get("tasks", ())) or 1
    if not quiet:
        logger.info(f"{n_units} of {total} units to run ({len(cfg['methods'])} methods x "
                 f"{f'{n_tasks} tasks x ' if n_tasks > 1 else ''}"
                 f"{len(cfg['scenarios'])} scenario{'s' if len(cfg['scenarios']) > 1 else ''} x "
                 f"{len(cfg['seeds'])} seed{'s' if len(cfg['seeds']) > 1 else ''}; one unit = one method on one "
                 f"scenario and seed, {cfg['trials']} trials) with {cfg['workers']} worker(s)")
    failed: dict[tuple[str, str, int], str] = {}
    progress = Progress(n_units, quiet)

    def record_failure(label: str, scenario: str, s: int, error: str) -> None:
        failed[label, scenario, s] = error.strip().splitlines()[-1] if error.strip() else "failed"
        try:
            failures.mkdir(exist_ok=True)
            (failures / unit_path(units, label, scenario, s).with_suffix(".txt").name).write_text(error)
        except OSError as exc:  # the failure is still in the table and the exit status
            logger.warning("cannot record the failure of %s/%s/seed %d: %s", label, scenario, s, exc)

    def on_done(item: Item, outcome: Outcome) -> None:
        label, scenario, seeds = item
        if outcome.status == "ok":
            ident = {**_expected(cfg, label, scenario, 0), "code": code, "versions": prov["versions"]}
            for s in seeds:
                ident["seed"] = s
                path = unit_path(units, label, scenario, s)
                try:
                    write_json_atomic(path, unit_record(ident, outcome.results[s], outcome.wall_s / len(seeds)))
                except OSError as exc:  # disk full, read-only units/, a folder in the unit's place: this unit only
                    record_failure(label, scenario, s, f"cannot store the unit {path}: {exc}\n")
                    continue
                fpath = failures / path.with_suffix(".txt").name
                if fpath.exists():
                    fpath.unlink()  # an earlier failure of this unit, now superseded
        else:
            for s in seeds:
                record_failure(label, scenario, s, outcome.error)
        progress.update(item, outcome)

    t0 = time.perf_counter()
    try:
        if todo and (cfg["workers"] > 1 or cfg.get("backend") == "ray"):
            from dolc_gym.sim import PARALLEL_MIN_BATCH
            from dolc_gym.warmup import compile_kernels

            # before the workers start, once (they load numba's cache); threaded kernels only for batches
            # of seeds that run threaded
            compile_kernels(verbose=not quiet, threaded=len(cfg["seeds"]) >= PARALLEL_MIN_BATCH)
            if not quiet and cfg.get("backend", "process") == "process":
                logger.info("starting %d worker processes (each imports the methods and loads the kernels, a few "
                         "seconds; a line per finished unit follows) ...", cfg["workers"])
            elif not quiet:
                where = f"connecting to the Ray cluster at {cfg['address']}" if cfg.get("address") else \
                    f"starting a local Ray with {cfg['workers']} CPUs (about 5 s)"
                logger.info("%s; a line per finished unit follows ...", where)
        run_items(todo, cfg, cfg["workers"], on_done, backend=cfg.get("backend", "process"), address=cfg.get("address"))
    finally:
        progress.close()
    wall = time.perf_counter() - t0

    valid, _ = verify_units(cfg, units, None if allow_version_change else code,
                            None if allow_version_change else prov["versions"])
    summary: dict[str, Any] = {"wall_s": wall, "units_run": n_units, "failed": failed, "records": [], "table": ""}
    if failed:
        legend += ("\n\n**Failed units** (tracebacks in `failures/`; their rows have fewer seeds):\n"
                   + "\n".join(f"- {label} / {scenario} / seed {s}: {why}" for (label, scenario, s), why in failed.items()))
    if valid:
        if not quiet:
            logger.info("writing the report (%s) ...", "tables, figures and report.html" if plots else "tables")
        df = per_trial_frame(per_trial_rows(cfg, valid))
        reference = next((label for label in cfg["methods"] if label.split("@")[0] == "rlc"), None)
        suite: list = []
        suite_files: list[str] = []
        if df["task"].nunique() > 1:  # the task suite's aggregate view
            from dolc_gym.results.suite import write_suite

            _, suite, suite_files = write_suite(df, out, plots=plots)
        records, table, files = write_report(df, out, meta, reference=reference, plots=plots, legend=legend,
                                             suite=suite)
        files += suite_files
        summary.update(records=records, table=table, files=files)
    meta["wall_s_last_invocation"] = wall
    write_json_atomic(cfg_path, meta)
    return (1 if failed else 0), summary


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the process exit code."""
    return run("dolc-bench", _main, argv)


def _main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
        if args.list:
            from dolc_gym.scenarios import SCENARIOS

            from .methods import METHODS, PLUGIN_ERRORS

            print("methods (NAME or NAME@RATE; or module:attr of your own, docs/your_method.md):\n"
                  + method_legend(list(METHODS)))
            if PLUGIN_ERRORS:
                print("\nplugins that did not load (entry points dolc_gym.methods):\n"
                      + "\n".join(f"- `{k}`: {v}" for k, v in PLUGIN_ERRORS.items()))
            print("\nscenario components (combine with '+'): " + ", ".join(SCENARIOS))
            print("\n" + task_legend())
            from .presets import PRESETS

            print("\npresets (--preset NAME):\n" + "\n".join(f"- `{k}`: {p['doc']}" for k, p in PRESETS.items()))
            return 0
        cfg = resolve(args)
    except UsageError as exc:
        print(f"dolc-bench: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.results_dir) / cfg["name"]
    lock = None
    try:
        with interruptible():
            lock = FolderLock(out).acquire()
            prepare_folder(out, args.resume, args.overwrite)
            legend = "Methods:\n" + method_legend(cfg["methods"], cfg["method_specs"])
            if cfg["pretrained"]:
                legend += f"\n\n`pretrained` ({cfg['pretrained']}) was trained on: {args.pretrained_seen}"
            status, summary = execute(cfg, out, resume=args.resume, allow_version_change=args.allow_version_change,
                                      plots=not args.no_plots, quiet=args.quiet, legend=legend)
    except FolderError as exc:
        print(f"dolc-bench: error: {exc}", file=sys.stderr)
        return 2
    except BackendError as exc:
        print(f"dolc-bench: error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"\n{exc}: finished units are kept in {out / 'units'}; rerun with --resume", file=sys.stderr)
        return exc.status
    except OSError as exc:  # disk full, a read-only folder while writing the report (issue 25 item 9)
        print(f"dolc-bench: error: cannot write {exc.filename or 'a result file'}: {exc.strerror or exc}; the "
              f"finished units are kept in {out / 'units'}; rerun with --resume", file=sys.stderr)
        return 1
    finally:
        if lock is not None:
            lock.release()
    if summary["table"]:
        print(summary["table"])
    n = len(cfg["methods"])
    n_tasks = len(cfg["tasks"])
    print(f"\n{n} method{'s' if n > 1 else ''} x {f'{n_tasks} tasks x ' if n_tasks > 1 else ''}{len(cfg['scenarios'])} scenario"
          f"{'s' if len(cfg['scenarios']) > 1 else ''} x {len(cfg['seeds'])} seed{'s' if len(cfg['seeds']) > 1 else ''}"
          f" x {cfg['trials']} trials; {summary['units_run']} units run in {summary['wall_s']:.1f} s with "
          f"{cfg['workers']} worker(s); protocol: {cfg['protocol']} (reward: {cfg['reward_source']}); "
          f"limits: {cfg['limits']}; wrote {', '.join(summary.get('files', []))} to {out}/")
    if summary["failed"]:
        print(f"{len(summary['failed'])} unit(s) FAILED (see {out / 'failures'}); exit status 1", file=sys.stderr)
    return status


if __name__ == "__main__":
    try:
        sys.exit(main())
    except Exception:  # pragma: no cover - last resort: one readable line plus the traceback file
        traceback.print_exc()
        sys.exit(1)

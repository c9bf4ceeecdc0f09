"""``dolc-bench``: every controller on the same trials, scenarios and seeds; the comparison tables.

Usage (also ``python -m bench``)::

    dolc-bench                                   # the quick comparison (defaults below)
    dolc-bench --methods rlc,ilc_norm_opt --scenarios nominal --seeds 5 --trials 50
    dolc-bench --long                            # 300 trials: long-term stability
    dolc-bench --resume                          # finish an interrupted run
    dolc-bench --list                            # the method and scenario names

Defaults: ``nominal`` plus ``payload+coulomb`` (repeating plant change) and
``nonrepeating+sensor_noise`` (non-repeating disturbance and noise), seeds 0, 1, 2, 20 trials, every
non-RL method and the online PPO residual, all cores.

Protocol: seed ``s`` of a scenario is the trial sequence of ``gymnasium.make(...).reset(seed=s)``
followed by unseeded resets, identical for every method (the env draws the scenario from its own
generator, whatever the agent does). Learners start from scratch. The unit of work is a method on
a scenario (all seeds batched where the method allows it); each (method, scenario, seed) result
is written atomically to ``units/`` as it completes, so an interrupted run loses nothing finished
and ``--resume`` recomputes only what is missing. Results do not depend on ``--workers``.

Outputs in ``results/<name>/``: ``table.md`` (also printed), ``per_trial.csv``, ``summary.json``,
``config.json`` (resolved settings, library versions, git commit), ``learning_curves_*.png`` and
``final_rms.png``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing as mp
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from dolc_gym.scenarios import make_scenario

from .methods import DEFAULT_METHODS, METHODS, run_unit
from .report import Results, markdown_table, method_labels, plot_all, summary, write_json_atomic, write_per_trial_csv

DEFAULT_SCENARIOS = ("nominal", "payload+coulomb", "nonrepeating+sensor_noise")
TIME_LAWS = ("smooth", "constant")
RESET_MODES = ("identical", "continuous")
#: Settings that define a results directory (a resume must match them).
_IDENTITY = ("methods", "scenarios", "seeds", "trials", "time_law", "reset_mode", "frame_skip", "pretrained")


def _csv_list(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _seeds(text: str) -> list[int]:
    """``"3"`` -> [0, 1, 2]; ``"4,7,9"`` -> [4, 7, 9]; ``"10-12"`` -> [10, 11, 12]."""
    try:
        if "," in text:
            seeds = [int(s) for s in _csv_list(text)]
        elif "-" in text.strip("-"):
            a, b = text.split("-")
            seeds = list(range(int(a), int(b) + 1))
        else:
            seeds = list(range(int(text)))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds takes a count (3), a list (0,4,7) or a range (10-12), got {text!r}")
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"--seeds must name distinct non-negative seeds, got {text!r}")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    ap = argparse.ArgumentParser(prog="dolc-bench", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Methods:\n" + method_labels(list(METHODS)))
    ap.add_argument("--methods", type=_csv_list, default=None, help="comma list (default: the quick comparison)")
    ap.add_argument("--scenarios", type=_csv_list, default=None, help="comma list; combine components with '+'")
    ap.add_argument("--seeds", type=_seeds, default=None, help="count, list or range (default 3 -> 0,1,2)")
    ap.add_argument("--trials", type=int, default=None, help="trials per seed (default 20; 300 with --long)")
    ap.add_argument("--time-law", choices=TIME_LAWS, default="smooth")
    ap.add_argument("--reset-mode", choices=RESET_MODES, default="identical")
    ap.add_argument("--frame-skip", type=int, default=1, help="agent decimation of the non-RL methods (default 1)")
    ap.add_argument("--long", action="store_true", help="preset: 300 trials, results/long")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--name", default=None, help="results/<name> (default 'default', 'long' with --long)")
    ap.add_argument("--results-dir", default="results", help="parent folder of the run (default results/)")
    ap.add_argument("--resume", action="store_true", help="continue an interrupted run in the same folder")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing results folder")
    ap.add_argument("--pretrained", default=None, help="SB3 run directory for the 'pretrained' method")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--list", action="store_true", help="print method and scenario names and exit")
    return ap


def _git_commit() -> str | None:
    try:
        root = Path(__file__).resolve().parents[1]
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _versions() -> dict[str, str]:
    import gymnasium
    import numba
    import numpy
    import scipy

    import dolc_gym

    v = {"python": platform.python_version(), "dolc_gym": dolc_gym.__version__, "numpy": numpy.__version__,
         "scipy": scipy.__version__, "gymnasium": gymnasium.__version__, "numba": numba.__version__}
    for mod in ("stable_baselines3", "torch"):
        try:
            v[mod] = __import__(mod).__version__
        except ImportError:
            pass
    return v


def resolve(args: argparse.Namespace, ap: argparse.ArgumentParser) -> dict[str, Any]:
    """Validate the selection; unknown names end the program with the list of valid ones."""
    methods = args.methods or list(DEFAULT_METHODS)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        ap.error(f"unknown method(s) {unknown}; valid: {', '.join(METHODS)}")
    if len(set(methods)) != len(methods):
        ap.error(f"--methods lists a method twice: {methods}")
    scenarios = args.scenarios or list(DEFAULT_SCENARIOS)
    canon = []
    for s in scenarios:
        try:
            canon.append(make_scenario(s).name)
        except (ValueError, TypeError) as exc:
            ap.error(str(exc))
    if "pretrained" in methods and not args.pretrained:
        ap.error("method 'pretrained' needs --pretrained RUN_DIR")
    trials = args.trials if args.trials is not None else (300 if args.long else 20)
    if trials < 1:
        ap.error("--trials must be >= 1")
    if args.frame_skip < 1 or 2000 % args.frame_skip:
        ap.error("--frame-skip must divide the 2000 steps of a trial")
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        ap.error("--workers must be >= 1")
    return {
        "methods": methods, "scenarios": canon, "seeds": args.seeds or [0, 1, 2], "trials": trials,
        "time_law": args.time_law, "reset_mode": args.reset_mode, "frame_skip": args.frame_skip,
        "pretrained": str(Path(args.pretrained).resolve()) if args.pretrained else None, "workers": workers,
        "name": args.name or ("long" if args.long else "default"),
    }


def _unit_path(units: Path, method: str, scenario: str, seed: int) -> Path:
    return units / f"{method}__{scenario.replace('+', '_')}__seed{seed}.json"


def plan(cfg: dict[str, Any], units: Path) -> list[tuple[str, str, list[int]]]:
    """Work units still to run: (method, scenario, seeds), batching seeds for vector methods."""
    todo = []
    for scenario in cfg["scenarios"]:
        for method in cfg["methods"]:
            missing = [s for s in cfg["seeds"] if not _unit_path(units, method, scenario, s).exists()]
            if not missing:
                continue
            if METHODS[method].kind == "vector":
                todo.append((method, scenario, missing))
            else:
                todo += [(method, scenario, [s]) for s in missing]
    return todo


def _env_kwargs(cfg: dict[str, Any]) -> dict[str, Any]:
    return {"time_law": cfg["time_law"], "reset_mode": cfg["reset_mode"], "frame_skip": cfg["frame_skip"]}


def _worker_init() -> None:
    import numba

    numba.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _execute(unit: tuple[str, str, list[int]], cfg: dict[str, Any]) -> tuple[tuple[str, str, list[int]], dict, float]:
    method, scenario, seeds = unit
    t0 = time.perf_counter()
    res = run_unit(method, scenario, seeds, cfg["trials"], _env_kwargs(cfg), {"pretrained": cfg["pretrained"]})
    return unit, res, time.perf_counter() - t0


def _store(units: Path, unit, res: dict, wall: float) -> None:
    method, scenario, seeds = unit
    for s in seeds:
        write_json_atomic(_unit_path(units, method, scenario, s),
                          {"method": method, "scenario": scenario, "seed": s, "wall_s": wall / len(seeds),
                           "trials": res[s]})


def load_results(cfg: dict[str, Any], units: Path) -> Results:
    """Every stored unit result of this configuration."""
    import json

    out: Results = {}
    for scenario in cfg["scenarios"]:
        for method in cfg["methods"]:
            for s in cfg["seeds"]:
                p = _unit_path(units, method, scenario, s)
                if p.exists():
                    out[method, scenario, s] = json.loads(p.read_text())["trials"]
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the process exit code."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.list:
        from dolc_gym.scenarios import SCENARIOS

        print("methods:\n" + method_labels(list(METHODS)))
        print("\nscenario components (combine with '+'): " + ", ".join(SCENARIOS))
        return 0
    cfg = resolve(args, ap)
    out = Path(args.results_dir) / cfg["name"]
    units = out / "units"
    cfg_path = out / "config.json"
    if out.exists() and any(out.iterdir()):
        if args.overwrite:
            shutil.rmtree(out)
        elif args.resume:
            import json

            old = json.loads(cfg_path.read_text()) if cfg_path.exists() else {}
            diff = [k for k in _IDENTITY if old.get(k) != cfg[k]]
            if diff:
                ap.error(f"{out} holds a run with different {diff}; use another --name or --overwrite")
        else:
            ap.error(f"{out} already exists; pass --resume to continue it or --overwrite to replace it")
    units.mkdir(parents=True, exist_ok=True)
    meta = {**cfg, "versions": _versions(), "git_commit": _git_commit(), "machine": platform.machine(),
            "cpu_count": os.cpu_count(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    write_json_atomic(cfg_path, meta)

    todo = plan(cfg, units)
    t0 = time.perf_counter()
    n_units = len(todo)
    bar = None
    if not args.quiet and n_units:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_units, unit="unit", desc="dolc-bench")
    try:
        if cfg["workers"] == 1 or n_units <= 1:
            for unit in todo:
                _store(units, *_execute(unit, cfg))
                if bar:
                    bar.update(1)
                    bar.set_postfix_str(f"{unit[0]} / {unit[1]}")
        else:
            # heaviest units first so the pool stays busy; spawn: safe with numba and torch threads
            order = sorted(todo, key=lambda u: (METHODS[u[0]].kind != "sb3", METHODS[u[0]].kind == "vector"))
            ctx = mp.get_context("spawn")
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
                os.environ.setdefault(var, "1")  # one thread per worker process, set before it imports
            with cf.ProcessPoolExecutor(max_workers=cfg["workers"], mp_context=ctx, initializer=_worker_init) as pool:
                futures = [pool.submit(_execute, u, cfg) for u in order]
                try:
                    for fut in cf.as_completed(futures):
                        _store(units, *fut.result())
                        if bar:
                            bar.update(1)
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
    except KeyboardInterrupt:
        if bar:
            bar.close()
        print(f"\ninterrupted: finished units are kept in {units}; rerun with --resume", file=sys.stderr)
        return 130
    finally:
        if bar:
            bar.close()
    wall = time.perf_counter() - t0

    results = load_results(cfg, units)
    records = summary(results, cfg["methods"], cfg["scenarios"])
    table = markdown_table(records)
    (out / "table.md").write_text(table + "\n\nMethods:\n" + method_labels(cfg["methods"]) + "\n")
    write_per_trial_csv(results, out / "per_trial.csv")
    write_json_atomic(out / "summary.json", {"config": meta, "records": records})
    files = ["table.md", "per_trial.csv", "summary.json", "config.json"]
    if not args.no_plots:
        files += plot_all(records, out)
    meta["wall_s_this_invocation"] = wall
    write_json_atomic(cfg_path, meta)
    print(table)
    print(f"\n{len(cfg['methods'])} methods x {len(cfg['scenarios'])} scenarios x {len(cfg['seeds'])} seeds x "
          f"{cfg['trials']} trials; {n_units} units run in {wall:.1f} s with {cfg['workers']} worker(s); "
          f"wrote {', '.join(files)} to {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``dolc-atlas``: the convergence atlas of the learning laws, simulated beside predicted (issue 12).

Usage (also ``python -m bench.atlas``)::

    dolc-atlas                          # the default grid (see DEFAULT_GRID), 300 trials each
    dolc-atlas --preset tiny            # a 2 x 2 grid (Kl x DOB cutoff), 5 trials: a quick look
    dolc-atlas --grid my_grid.yml --trials 100 --out /tmp/atlas
    dolc-atlas --backend ray [--address auto] [--workers N]

The grid file: :mod:`bench.atlas.grid`. Outputs in ``results/atlas/<name>/`` (``--out DIR``):
``atlas.csv`` (one row per configuration), ``per_trial.csv``, ``heatmap_<learner>.png``,
``growth.png``, ``summary.md``, ``config.json``. Definitions of every column: ``docs/convergence.md``.
Exit status: 0 ok, 1 a slice failed, 2 bad arguments or grid, 130 after SIGINT, 143 after SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from dolc_gym.cli import run as run_tool

from .._cli import Interrupted, Progress, UsageError, execution_workers, interruptible, make_parser
from ..executor import Outcome, run_items
from .grid import DEFAULTS, PD_LEAD, PD_LP_PER_KL, PERIOD_S, PRESETS, SEED, GridError, expand, load_grid, validate_grid
from .plan import env_kwargs, plan_slices

__all__ = ["main", "build_parser", "resolve", "OUTPUT_FILES"]

logger = logging.getLogger(__name__)

#: The files an atlas writes (an earlier atlas's are replaced only once a new one is complete).
OUTPUT_FILES = ("atlas.csv", "per_trial.csv", "heatmap_*.png", "growth.png", "summary.md", "config.json",
                "failed_slice_*.txt")


class SliceProgress(Progress):
    """Configurations done, one line per slice: an item is ``(slice index, label)``."""

    tool, unit, noun = "dolc-atlas", "config", "configurations"

    def __init__(self, slices: list[dict[str, Any]], quiet: bool) -> None:
        self.sizes = [len(s["arms"]) for s in slices]
        super().__init__(sum(self.sizes), quiet)

    def describe(self, item: tuple[int, str]) -> tuple[int, str, str]:
        return self.sizes[item[0]], f"slice {item[1]}", item[1]


def _load() -> tuple[float | None, int]:
    """The 1-minute load average (``None`` where unknown) and the usable CPUs."""
    import os

    from dolc_gym.results.provenance import usable_cpus

    try:
        return os.getloadavg()[0], usable_cpus()
    except (AttributeError, OSError):
        return None, usable_cpus()


def build_parser() -> argparse.ArgumentParser:
    ap = make_parser("dolc-atlas", __doc__)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--preset", choices=tuple(PRESETS), default=None,
                     help="default: the default grid (308 configurations x 300 trials, about 20 s on 2 cores); tiny: Kl {20, 500} x DOB "
                          "cutoff {50, 100} Hz with a 20 Hz memory filter, 5 trials")
    src.add_argument("--grid", default=None, help="a YAML grid file (the format: bench/atlas/grid.py)")
    ap.add_argument("--trials", type=int, default=None, help="trials per configuration (default: the grid's, else 300)")
    ap.add_argument("--out", default=None, help="output folder (default results/atlas/<name>)")
    ap.add_argument("--name", default=None, help="results/atlas/<name> (default: the preset or grid file name)")
    ap.add_argument("--workers", type=int, default=None, help="processes, or CPUs of a local Ray (default: usable CPUs)")
    ap.add_argument("--backend", choices=("process", "ray"), default="process")
    ap.add_argument("--address", default=None, help="with --backend ray: the cluster to connect to")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--no-estimate", action="store_true", help="skip the timing of a short batch before the run")
    ap.add_argument("--quiet", action="store_true", help="no progress output")
    return ap


def resolve(args: argparse.Namespace) -> dict[str, Any]:
    """The run's configuration from the command line (raises :class:`UsageError` / :class:`GridError`)."""
    if args.grid is not None:
        grid = load_grid(args.grid)
        name = args.name or Path(args.grid).stem
    else:
        preset = args.preset or "default"
        grid = validate_grid(PRESETS[preset], f"preset {preset}")
        name = args.name or preset
    trials = args.trials if args.trials is not None else (grid["trials"] or 300)
    if trials < 1:
        raise UsageError("--trials must be >= 1")
    workers = execution_workers(args)
    if not name or "/" in name or name in (".", ".."):
        raise UsageError(f"--name must be a plain folder name, got {name!r}")
    configs = expand(grid)
    try:
        slices = plan_slices(configs)
    except GridError as exc:
        raise GridError(f"{args.grid or 'preset ' + (args.preset or 'default')}: {exc}") from None
    out = Path(args.out) if args.out else Path("results") / "atlas" / name
    return {"name": name, "grid": grid, "trials": int(trials), "configs": configs, "slices": slices,
            "workers": workers, "backend": args.backend, "address": args.address, "out": out}


def _prepare_out(out: Path) -> None:
    from dolc_gym.io import read_json

    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        cfg = out / "config.json"
        try:
            ok = cfg.is_file() and read_json(cfg).get("tool") == "dolc-atlas"
        except (ValueError, AttributeError):
            ok = False
        if not ok:
            raise UsageError(f"{out} is not empty and holds no earlier atlas (config.json of dolc-atlas); "
                             "choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot make the folder ({exc.strerror or exc})") from None


def _stage(out: Path) -> Path:
    """A new temporary sibling of ``out`` the atlas is written into (:func:`_swap` moves it in)."""
    import tempfile

    try:
        return Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write beside it ({exc.strerror or exc})") from None


def _swap(stage: Path, out: Path) -> None:
    """Replace an earlier atlas's outputs in ``out`` by the complete new ones of ``stage`` (each file
    atomically; files that are not outputs stay), then remove ``stage``."""
    import os

    new = {f.name for f in stage.iterdir()}
    for pattern in OUTPUT_FILES:
        for f in out.glob(pattern):
            if f.name not in new:
                f.unlink()
    for name in sorted(new):
        os.replace(stage / name, out / name)
    stage.rmdir()


def _announce(run: dict[str, Any], est: float) -> None:
    """The run's size, workers and time estimate (a warning where other processes load the CPUs)."""
    slices = run["slices"]
    arm_steps = sum(len(s["arms"]) * round(PERIOD_S / s["env"]["sim_dt"]) for s in slices) * run["trials"]
    note = "no estimate"
    if math.isfinite(est):
        note = f"estimated {est:.0f} s ({est / 60:.1f} min) from a timed short batch of each slice"
        load, cpus = _load()
        if load is not None and run["backend"] == "process" and load + run["workers"] > cpus + 0.5:
            busy = est * (load + run["workers"]) / cpus
            note += (f"; other processes keep the {cpus} CPU(s) busy (load average {load:.1f}): "
                     f"expect up to {busy:.0f} s")
    logger.info(f"{len(run['configs'])} configurations in {len(slices)} slices x {run['trials']} trials "
             f"({arm_steps:.3g} arm-steps) on {run['workers']} worker(s) ({run['backend']}); {note}")


def simulate(run: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """Estimate (unless ``--no-estimate``) and run every slice; returns the slices' results
    (``results`` per configuration, ``freqs`` and ``walls`` per slice, ``failed`` tracebacks per label),
    the estimates and the simulation's wall time. A failed slice's traceback is also written to the folder."""
    from .worker import estimate, run_slice

    out, slices = run["out"], run["slices"]
    cfg = {"configs": run["configs"], "slices": slices, "trials": run["trials"]}
    est, per_slice = (math.nan, [math.nan] * len(slices))
    if not args.no_estimate:
        est, per_slice = estimate(cfg, run["workers"])
    if not args.quiet:
        _announce(run, est)
    items = sorted(((s["index"], s["label"]) for s in slices),
                   key=lambda it: -per_slice[it[0]] if math.isfinite(per_slice[it[0]]) else 0.0)
    sim: dict[str, Any] = {"results": {}, "freqs": {}, "failed": {}, "walls": {}, "estimate_s": est,
                           "per_slice_s": per_slice}
    progress = SliceProgress(slices, args.quiet)

    def on_done(item: Any, outcome: Outcome) -> None:
        idx, label = item
        if outcome.status == "ok":
            sim["results"].update(outcome.results["configs"])
            sim["freqs"][idx] = outcome.results["freqs"]
            sim["walls"][idx] = outcome.wall_s
        else:
            sim["failed"][label] = outcome.error
            (out / f"failed_slice_{idx}.txt").write_text(outcome.error)
        progress.update(item, outcome)

    t0 = time.perf_counter()
    try:
        run_items(items, cfg, run["workers"], on_done, backend=run["backend"], address=run["address"], fn=run_slice)
    finally:
        progress.close()
    sim["wall_s"] = time.perf_counter() - t0
    return sim


def _metadata(run: dict[str, Any], argv: list[str], sim: dict[str, Any], wall_s: float) -> dict[str, Any]:
    """``config.json`` before the results' scores: the run, its slices, learners, definitions, provenance."""
    from baselines.convergence import GROWTH_TOL
    from dolc_gym.results.provenance import provenance

    from .stats import DIVERGE_FACTOR, GROWTH_WINDOW, LINEAR_CAP_MM, MIN_FIT, RISE_FACTOR

    est, per_slice = sim["estimate_s"], sim["per_slice_s"]
    return {"tool": "dolc-atlas", "name": run["name"], "command": ["dolc-atlas", *argv], "trials": run["trials"],
            "seed": SEED, "workers": run["workers"], "backend": run["backend"], "address": run["address"],
            "grid": run["grid"], "defaults": DEFAULTS, "configurations": len(run["configs"]),
            "slices": [{"index": s["index"], "label": s["label"], "env": s["env"], "configs": s["arms"],
                        "env_kwargs": env_kwargs(s["env"]), "estimate_s": per_slice[s["index"]],
                        "wall_s": sim["walls"].get(s["index"])} for s in run["slices"]],
            "learners": {"rlc": "RepetitiveLearningController(kl=(Kl, Kl), mode='repetitive', memory_filter_hz)",
                         "pd_ilc": f"PDTypeILC(lp={PD_LP_PER_KL:g} Kl, ld=Kl, lead={PD_LEAD}, q_cutoff_hz=memory_filter_hz)"},
            "definitions": {"diverge_factor": DIVERGE_FACTOR, "rise_factor": RISE_FACTOR, "growth_window": GROWTH_WINDOW,
                            "linear_cap_mm": LINEAR_CAP_MM, "min_fit": MIN_FIT, "growth_tol": GROWTH_TOL},
            "estimate_s": est, "wall_s": wall_s, "simulation_wall_s": sim["wall_s"],
            "failed_slices": sorted(sim["failed"]), "date": time.strftime("%Y-%m-%d %H:%M"), "provenance": provenance()}


def main(argv: list[str] | None = None) -> int:
    """Run the atlas; returns the exit status (0 ok, 1 a slice failed, 2 bad arguments or grid, 130/143 interrupted)."""
    return run_tool("dolc-atlas", _main, argv)


def _main(argv: Sequence[str] | None = None) -> int:
    t_start = time.perf_counter()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        run = resolve(args)
        _prepare_out(run["out"])
    except (UsageError, GridError) as exc:
        print(f"dolc-atlas: error: {exc}", file=sys.stderr)
        return 2
    final = run["final"] = run["out"]
    try:
        stage = run["out"] = _stage(final)  # everything is written here, then swapped in
    except UsageError as exc:
        print(f"dolc-atlas: error: {exc}", file=sys.stderr)
        return 2
    try:
        with interruptible():
            sim = simulate(run, args)
            status = _write(run, args, argv, sim, t_start)
            _swap(stage, final)
    except Interrupted as exc:
        print(f"\ndolc-atlas: {exc}; {final} keeps what it held before", file=sys.stderr)
        return exc.status
    finally:
        if stage.exists():  # interrupted or failed: the stage goes (only what this run wrote)
            import shutil

            shutil.rmtree(stage, ignore_errors=True)
    return status


def _write(run: dict[str, Any], args: argparse.Namespace, argv: list[str], sim: dict[str, Any],
           t_start: float) -> int:
    """Analyse, plot and write every output into ``run["out"]``; returns the exit status."""
    from dolc_gym.io import write_json_atomic

    from .plots import plot_growth, plot_heatmaps
    from .stats import analyse, divergence_scores, growth_by_prediction
    from .summary import summary_markdown

    out, configs, slices = run["out"], run["configs"], run["slices"]
    slice_of = {cid: s["index"] for s in slices for cid in s["arms"]}
    df, trials_df = analyse(configs, sim["results"], sim["freqs"], slice_of)
    files = []
    meta = _metadata(run, argv, sim, time.perf_counter() - t_start)
    if len(df):
        df.to_csv(out / "atlas.csv", index=False, float_format="%.6g")
        trials_df.to_csv(out / "per_trial.csv", index=False, float_format="%.6g")
        files += ["atlas.csv", "per_trial.csv"]
        if not args.no_plots:
            files += plot_heatmaps(df, out)
            files += plot_growth(df, out)
        meta["divergence_call"] = {"pred_growth": divergence_scores(df["predicted"], df["observed"]),
                                   "pred_growth_mean": divergence_scores(df["predicted_mean"], df["observed"])}
        meta["growth_by_prediction"] = growth_by_prediction(df)
        meta["wall_s"] = time.perf_counter() - t_start
        text = summary_markdown(df, run["grid"], meta)
        (out / "summary.md").write_text(text)
        files.append("summary.md")
    meta["files"] = files + ["config.json"]
    write_json_atomic(out / "config.json", meta)
    if len(df) and not args.quiet:
        print(text)
    est = sim["estimate_s"]
    est_text = f"estimated {est:.0f} s" if math.isfinite(est) else "no estimate"
    final = Path(run.get("final", out))
    print(f"dolc-atlas: {len(df)} of {len(configs)} configurations in {meta['wall_s']:.1f} s "
          f"({est_text}); wrote {', '.join(meta['files'])} to {final}/", file=sys.stderr)
    failed = sim["failed"]
    if failed:
        print(f"dolc-atlas: {len(failed)} slice(s) FAILED: {', '.join(failed)} (tracebacks in "
              f"{final}/failed_slice_*.txt)", file=sys.stderr)
        return 1
    return 0

"""Reproduce the paper's Sec. 4 (Fig. 4-6) as configurations of the benchmark pipeline.

Usage (also ``dolc-reproduce``, ``make reproduce``)::

    python -m bench.reproduce [--out results/reproduce] [--trials 20] [--seed 0] [--long [N]]
                              [--limits {paper,benchmark}]

For both time laws (``smooth``, ``constant``) it runs, on the nominal task, one seed, with the
paper-literal settings by default (no feed-forward clip, no divergence stop: the paper has none;
``--limits benchmark`` applies the benchmark's for comparison):

* ``rlc``: feedback + DOB + the learning law eq. (16) applied literally (Kl = 20, eq. 50): the
  current trial's ``r`` enters, so the law already acts in trial 1;
* ``rlc_ilc``: eq. (16) read as a previous-trial update (the learner is inactive in trial 1, as
  the paper's text describes its first operation);
* ``fb_dob``: feedback + DOB with zero feed-forward (the paper's first trial, repeated);
* ``fb_only``: feedback alone (no DOB).

Each law is one :func:`bench.cli.execute` run into ``<out>/<law>/`` (units, resume, failures as
``dolc-bench``); the combined report (:func:`dolc_gym.results.report.write_report`: ``table.md``,
``per_trial.csv``, ``summary.json``, ``config.json``) and the figures go to ``<out>/``:
``fig4_<law>.png`` (RMS and mean error vs iteration, as Fig. 4), ``fig5_<law>.png`` (Cartesian X/Y
position error over time and iteration, 3-D, as Fig. 5), ``fig6_<law>.png`` (velocity error, as
Fig. 6). ``--long N`` (default 300) adds N trials of the learning controller without and with the
20 Hz zero-phase memory filter, and filtered in continuous operation, into ``<out>/long/``
(``fig_long.png``, its own table).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dolc_gym.cli import UsageError, make_parser, run
from dolc_gym.protocol import DEFAULT_PROTOCOL, PROTOCOLS
from dolc_gym.results.report import per_trial_frame, write_report

from .cli import LIMITS, execute, limits_of, method_legend, per_trial_rows
from .units import FolderError, FolderLock, prepare_folder

LAWS = ("smooth", "constant")
METHODS = ("rlc", "rlc_ilc", "fb_dob", "fb_only")
MARKS = (1, 2, 5, 10, 20)
#: Long-run variants: (folder suffix, methods, reset mode).
LONG_VARIANTS = (("identical", ("rlc", "rlc_filtered")), ("continuous", ("rlc_filtered",)))
LONG_MARKS = (1, 20, 50, 100, 200, 300)


def _cfg(methods: tuple[str, ...], law: str, reset_mode: str, trials: int, seed: int, limits: str,
         workers: int, name: str, protocol: str = DEFAULT_PROTOCOL) -> dict[str, Any]:
    return {"methods": [f"{m}@1kHz" for m in methods], "method_specs": {f"{m}@1kHz": m for m in methods},
            "scenarios": ["nominal"], "tasks": {"circle": {}}, "tracks": ["nominal"], "seeds": [seed],
            "trials": trials, "time_law": law, "reset_mode": reset_mode,
            "frame_skip": 1, "limits": limits, "protocol": protocol, "reward_source": "measured",
            "env_kwargs": {"time_law": law, "reset_mode": reset_mode, **limits_of(limits), "protocol": protocol,
                           "reward_source": "measured"},
            "pretrained": None, "workers": workers, "name": name}


def _run(cfgs: list[dict[str, Any]], out: Path, quiet: bool) -> tuple[Any, int]:
    """Execute each configuration into ``out/<name>`` and return their combined per-trial frame."""
    rows, status = [], 0
    for cfg in cfgs:
        sub = out / cfg["name"]
        with FolderLock(sub):
            prepare_folder(sub, resume=False, overwrite=True)
            st, _ = execute(cfg, sub, plots=False, quiet=quiet)
        status = max(status, st)
        from .cli import verify_units

        valid, _ = verify_units(cfg, sub / "units", None)
        for r in per_trial_rows(cfg, valid):
            r["reset_mode"] = cfg["reset_mode"]
            rows.append(r)
    return per_trial_frame(rows), status


def series_of_rlc(law: str, trials: int, seed: int, limits: str):
    """The learning controller's trial time series (for Fig. 5/6): a second, recorded run of ``rlc``."""
    import gymnasium as gym

    import dolc_gym
    from baselines import RepetitiveLearningController, run_trials

    env = gym.make(dolc_gym.ENV_ID, time_law=law, **limits_of(limits), protocol=DEFAULT_PROTOCOL)
    log = run_trials(env, RepetitiveLearningController(), trials, seed=seed, record_series=True)
    env.close()
    return log


def plot_fig4(df, law: str, path: Path) -> None:
    """RMS and mean Cartesian error vs iteration (paper Fig. 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for method, g in df[df["time_law"] == law].groupby("method", sort=False):
        axes[0].semilogy(g["trial"], 1e3 * g["cartesian_rms_m"], "o-", ms=3, label=method)
        axes[1].semilogy(g["trial"], 1e3 * g["cartesian_mean_m"], "o-", ms=3, label=method)
    for ax, what in zip(axes, ("RMS", "mean")):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("iteration (trial)")
        ax.set_ylabel(f"Cartesian {what} error (mm)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Cartesian error profile (cf. paper Fig. 4), {law} time law")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_surface(log, key: str, unit_scale: float, unit: str, title: str, path: Path) -> None:
    """X and Y error over time (s) and iteration as 3-D surfaces (paper Fig. 5/6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = log.series
    t = series[0]["time_s"]
    stride = max(1, len(t) // 200)
    t = t[::stride]
    it = np.arange(1, len(series) + 1)
    T, I = np.meshgrid(t, it)
    fig = plt.figure(figsize=(11, 4.5))
    for j, axis in enumerate("XY"):
        Z = unit_scale * np.array([s[key][::stride, j] for s in series])
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        ax.plot_surface(T, I, Z, cmap="viridis", linewidth=0, antialiased=True)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("iteration")
        ax.set_zlabel(f"{axis} error ({unit})")
        ax.set_title(f"{axis} axis error")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_long(df, path: Path, limits: str) -> None:
    """Long-run RMS error vs trial, with and without the memory filter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    styles = {"smooth": "-", "constant": "--"}
    for (law, reset, method), g in df.groupby(["time_law", "reset_mode", "method"], sort=False):
        lim = g["limited"].to_numpy()
        line, = ax.semilogy(g["trial"], 1e3 * g["cartesian_rms_m"], styles[law], label=f"{law}, {method}, {reset}")
        if lim.any():  # trials a limit, stop or rollback touched
            ax.semilogy(g["trial"][lim], 1e3 * g["cartesian_rms_m"][lim], "x", ms=3, color=line.get_color())
    ax.set_xlabel("trial")
    ax.set_ylabel("Cartesian RMS error (mm)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"Repetitive learning over many trials ({limits} limits; x: limited trial)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (see the module docstring); returns the exit status (2: a bad command
    line or output folder, one line)."""
    return run("dolc-reproduce", _main, argv)


def _main(argv: Sequence[str] | None) -> int:
    ap = make_parser("dolc-reproduce", "Reproduce the paper's Sec. 4 (Fig. 4-6).")
    ap.add_argument("--out", default="results/reproduce", help="output folder (replaced if made by this command)")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--long", type=int, nargs="?", const=300, default=None,
                    help="also run N trials (default 300) with and without the memory filter")
    ap.add_argument("--limits", choices=tuple(LIMITS), default="paper",
                    help="paper (default): no clip, no divergence stop; benchmark: the benchmark's limits")
    ap.add_argument("--protocol", choices=PROTOCOLS, default=DEFAULT_PROTOCOL,
                    help="hardware (default) or sim (docs/protocol.md); these methods need no privilege either way")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    ap.add_argument("--quiet", action="store_true", help="no progress output")
    args = ap.parse_args(argv)
    if args.trials < 1 or (args.long is not None and args.long < 1) or args.workers < 1:
        raise UsageError("--trials, --long and --workers must be >= 1")
    out = Path(args.out if args.protocol == DEFAULT_PROTOCOL else f"{args.out}-{args.protocol}")  # sim is labelled
    t0 = time.perf_counter()
    try:
        with FolderLock(out):
            prepare_folder(out, resume=False, overwrite=True)
        cfgs = [_cfg(METHODS, law, "identical", args.trials, args.seed, args.limits, args.workers, law, args.protocol)
                for law in LAWS]
        df, status = _run(cfgs, out, args.quiet)
        config = {"command": "reproduce", "trials": args.trials, "seed": args.seed, "limits": args.limits,
                  "protocol": args.protocol,
                  "env_kwargs": {law: c["env_kwargs"] for law, c in zip(LAWS, cfgs)}, "methods": list(METHODS),
                  "provenance": __import__("dolc_gym.results.provenance", fromlist=["provenance"]).provenance()}
        _, table, files = write_report(df, out, config, reference=None, marks=MARKS, plots=False,
                                       title=f"Paper Sec. 4, nominal task, seed {args.seed}, {args.limits} limits",
                                       legend="Methods:\n" + method_legend(list(METHODS)))
        if not args.no_plots:
            for law in LAWS:
                plot_fig4(df, law, out / f"fig4_{law}.png")
                log = series_of_rlc(law, args.trials, args.seed, args.limits)
                plot_surface(log, "x_err", 1e3, "mm", f"Cartesian position error (cf. Fig. 5), {law} law, eq. 16",
                             out / f"fig5_{law}.png")
                plot_surface(log, "dx_err", 1e3, "mm/s", f"Cartesian velocity error (cf. Fig. 6), {law} law, eq. 16",
                             out / f"fig6_{law}.png")
                files += [f"fig4_{law}.png", f"fig5_{law}.png", f"fig6_{law}.png"]
        print(table)
        if args.long:
            long_out = out / "long"
            with FolderLock(long_out):
                prepare_folder(long_out, resume=False, overwrite=True)
            cfgs = [_cfg(methods, law, reset, args.long, args.seed, args.limits, args.workers, f"{law}_{reset}",
                         args.protocol) for law in LAWS for reset, methods in LONG_VARIANTS]
            ldf, st = _run(cfgs, long_out, args.quiet)
            status = max(status, st)
            ldf["method"] = ldf["method"] + np.where(ldf["reset_mode"] == "continuous", " (continuous)", "")
            _, ltable, _ = write_report(ldf, long_out, {**config, "long": args.long}, marks=LONG_MARKS, plots=False,
                                        title=f"Long runs, {args.long} trials, {args.limits} limits")
            if not args.no_plots:
                plot_long(ldf, out / "fig_long.png", args.limits)
                files.append("fig_long.png")
            files.append("long/")
            print("\n" + ltable)
    except FolderError as exc:
        raise UsageError(str(exc)) from None
    print(f"\nwrote {', '.join(files)} to {out}/ in {time.perf_counter() - t0:.1f} s ({args.limits} limits)")
    return status


if __name__ == "__main__":
    sys.exit(main())

"""Reproduce the paper's Sec. 4: 20 trials of the circle with feedback + DOB + repetitive learning.

Usage::

    python -m baselines.reproduce [--out results/reproduce] [--trials 20] [--seed 0] [--long [N]]

For both time laws (``smooth``, ``constant``) it runs, on identical trials of the nominal task:

* ``rlc``: feedback + DOB + the learning law eq. (16) (Kl = 20, eq. 50);
* ``fb_dob``: feedback + DOB with zero feed-forward (the paper's first trial, repeated);
* ``fb_only``: feedback alone (no DOB).

and writes to ``--out``: ``table.md`` and ``table.csv`` (per-trial Cartesian RMS, mean and max
error), ``fig4_<law>.png`` (RMS and mean error vs iteration, as Fig. 4), ``fig5_<law>.png``
(Cartesian X/Y position error over time and iteration, 3-D, as Fig. 5), ``fig6_<law>.png`` (the
same for velocity error, as Fig. 6) and ``config.json``. ``--long N`` (default 300) adds an
N-trial run of the learning controller with and without the zero-phase memory filter
(``long.csv``, ``fig_long.png``) to expose long-term stability.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import dolc_gym

from .rlc import RepetitiveLearningController
from .runner import TrialLog, run_trials
from .simple import ZeroFeedforward

LAWS = ("smooth", "constant")
METHODS = {
    "rlc": ("feedback + DOB + learning (eq. 16)", {}),
    "fb_dob": ("feedback + DOB, zero feed-forward", {}),
    "fb_only": ("feedback only (no DOB)", {"dob": False}),
}
TABLE_TRIALS = (1, 2, 5, 10, 20)
#: Memory-filter cutoff (Hz) of the filtered learning controller in the long run.
LONG_FILTER_HZ = 20.0


def _agent(method: str, **kw: Any):
    return RepetitiveLearningController(**kw) if method == "rlc" else ZeroFeedforward()


def run_all(n_trials: int, seed: int, progress: bool = True) -> dict[tuple[str, str], TrialLog]:
    """Run every method for both laws; returns ``{(law, method): TrialLog}`` with time series."""
    logs = {}
    for law in LAWS:
        for method, (_, env_kw) in METHODS.items():
            env = gym.make(dolc_gym.ENV_ID, time_law=law, **env_kw)
            logs[law, method] = run_trials(env, _agent(method), n_trials, seed=seed, record_series=(method == "rlc"),
                                           progress=progress, desc=f"{law}/{method}")
            env.close()
    return logs


#: Long-run variants: (name, controller settings, env settings, legend label).
LONG_VARIANTS = (
    ("rlc", {}, {}, "no filter"),
    ("rlc_filtered", {"memory_filter_hz": LONG_FILTER_HZ}, {}, f"memory filter {LONG_FILTER_HZ:g} Hz"),
    ("rlc_filtered_continuous", {"memory_filter_hz": LONG_FILTER_HZ}, {"reset_mode": "continuous"},
     f"memory filter {LONG_FILTER_HZ:g} Hz, continuous operation"),
)


def run_long(n_trials: int, seed: int, progress: bool = True) -> dict[tuple[str, str], TrialLog]:
    """The learning controller without and with the memory filter (and in continuous operation)."""
    logs = {}
    for law in LAWS:
        for name, kw, env_kw, _ in LONG_VARIANTS:
            env = gym.make(dolc_gym.ENV_ID, time_law=law, **env_kw)
            logs[law, name] = run_trials(env, RepetitiveLearningController(**kw), n_trials, seed=seed,
                                         progress=progress, desc=f"long {law}/{name}")
            env.close()
    return logs


def markdown_table(logs: dict[tuple[str, str], TrialLog], trials=TABLE_TRIALS) -> str:
    """Cartesian RMS and mean error (mm) at the given trials, one row per law and method."""
    n = len(next(iter(logs.values())).metrics)
    trials = list(dict.fromkeys(t for t in trials if t <= n))
    head = "| law | method | " + " | ".join(f"RMS@{t}" for t in trials) + " | " + \
        " | ".join(f"mean@{t}" for t in trials) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(trials))]
    for (law, method), log in logs.items():
        rms = 1e3 * log.column("cartesian_rms_m")
        mean = 1e3 * log.column("cartesian_mean_m")
        label = METHODS[method][0] if method in METHODS else method
        lines.append(f"| {law} | {label} | " + " | ".join(f"{rms[t - 1]:.3f}" for t in trials) + " | "
                     + " | ".join(f"{mean[t - 1]:.3f}" for t in trials) + " |")
    return "\n".join(lines)


def write_csv(logs: dict[tuple[str, str], TrialLog], path: Path) -> None:
    """Long-format CSV: one row per law, method and trial with every metric."""
    rows = []
    for (law, method), log in logs.items():
        for row in log.rows():
            rows.append({"law": law, "method": method, **row})
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def plot_fig4(logs, law: str, path: Path) -> None:
    """RMS and mean Cartesian error vs iteration (paper Fig. 4)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for method, (label, _) in METHODS.items():
        log = logs[law, method]
        it = np.arange(1, len(log.metrics) + 1)
        axes[0].semilogy(it, 1e3 * log.column("cartesian_rms_m"), "o-", ms=3, label=label)
        axes[1].semilogy(it, 1e3 * log.column("cartesian_mean_m"), "o-", ms=3, label=label)
    from matplotlib.ticker import MaxNLocator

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


def plot_surface(log: TrialLog, key: str, unit_scale: float, unit: str, title: str, path: Path) -> None:
    """X and Y error over time (s) and iteration as 3-D surfaces (paper Fig. 5/6)."""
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


def plot_long(long_logs, path: Path) -> None:
    """Long-run RMS error vs trial, with and without the memory filter."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    labels = {name: label for name, _, _, label in LONG_VARIANTS}
    styles = {"smooth": "-", "constant": "--"}
    for (law, name), log in long_logs.items():
        label = f"{law}, {labels[name]}"
        ax.semilogy(np.arange(1, len(log.metrics) + 1), 1e3 * log.column("cartesian_rms_m"), styles[law], label=label)
    ax.set_xlabel("trial")
    ax.set_ylabel("Cartesian RMS error (mm)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Repetitive learning over many trials")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point (see the module docstring)."""
    ap = argparse.ArgumentParser(description="Reproduce the paper's Sec. 4 (Fig. 4-6).")
    ap.add_argument("--out", default="results/reproduce", help="output directory")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--long", type=int, nargs="?", const=300, default=None,
                    help="also run N trials (default 300) with and without the memory filter")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    if args.trials < 1:
        ap.error("--trials must be >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    logs = run_all(args.trials, args.seed, progress=not args.quiet)
    table = markdown_table(logs)
    (out / "table.md").write_text(table + "\n")
    write_csv(logs, out / "table.csv")
    files = ["table.md", "table.csv"]
    if not args.no_plots:
        for law in LAWS:
            plot_fig4(logs, law, out / f"fig4_{law}.png")
            plot_surface(logs[law, "rlc"], "x_err", 1e3, "mm",
                         f"Cartesian position error (cf. Fig. 5), {law} law, learning controller", out / f"fig5_{law}.png")
            plot_surface(logs[law, "rlc"], "dx_err", 1e3, "mm/s",
                         f"Cartesian velocity error (cf. Fig. 6), {law} law, learning controller", out / f"fig6_{law}.png")
            files += [f"fig4_{law}.png", f"fig5_{law}.png", f"fig6_{law}.png"]
    if args.long:
        long_logs = run_long(args.long, args.seed, progress=not args.quiet)
        write_csv(long_logs, out / "long.csv")
        files.append("long.csv")
        if not args.no_plots:
            plot_long(long_logs, out / "fig_long.png")
            files.append("fig_long.png")
        print(markdown_table(long_logs, trials=(1, 20, 50, 100, 200, 300, args.long)))
    config = {"trials": args.trials, "seed": args.seed, "long": args.long, "laws": list(LAWS),
              "methods": {k: v[0] for k, v in METHODS.items()}, "long_filter_hz": LONG_FILTER_HZ,
              "dolc_gym": dolc_gym.__version__, "numpy": np.__version__, "python": platform.python_version()}
    (out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    print(table)
    print(f"\nwrote {', '.join(files)} to {out}/ in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()

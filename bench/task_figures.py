"""Figures and the table of the task suite's reference families (``docs/tasks.md``), from a real run.

For each task of :data:`dolc_gym.task.TASKS` with its defaults: the paper's learning controller
(eq. 16, ``Kl = 20``) runs ``--trials`` trials on the nominal arm; the figure shows the desired tip
path and the traced one at trial 1 (feedback + DOB alone: the memory is empty) and at the last
trial, and the tip error over time at both. The table gives each task's period, its peak joint
speed and inverse-dynamics torque, and the RMS error at trial 1 and at the last trial. Usage::

    python -m bench.task_figures --out docs/figures --table results/docs-tasks/table.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["task_rows", "main"]


def _run(name: str, trials: int) -> tuple[dict, dict, list[float]]:
    import dolc_gym
    from baselines import controller
    from baselines.runner import run_trials

    env = dolc_gym.make_env(task=name, record=True)
    log = run_trials(env, controller("rlc").build(env), trials, seed=0, record_series=True)
    env.close()
    return log.series[0], log.series[-1], [float(m["cartesian_rms_m"]) for m in log.metrics]


def _figure(name: str, label: str, first: dict, last: dict, trials: int, out: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2), gridspec_kw={"width_ratios": [1, 1.4]})
    xd = first["x_d"]
    ax.plot(xd[:, 0], xd[:, 1], "k--", lw=1, label="desired")
    for s, style, what in ((first, "C3", "trial 1"), (last, "C0", f"trial {trials}")):
        x = s["x_d"] + s["x_err"]
        ax.plot(x[:, 0], x[:, 1], color=style, lw=1, label=what)
        bx.plot(s["time_s"], 1e3 * np.linalg.norm(s["x_err"], axis=1), color=style, lw=1, label=what)
    ax.plot(*xd[0], "ko", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{label}: tip path")
    ax.legend(fontsize=8)
    bx.set_yscale("log")
    bx.set_ylim(bottom=1e-3)
    bx.set_xlabel("time in trial (s)")
    bx.set_ylabel("|x - x_d| (mm)")
    bx.set_title("tip error, eq. (16) with Kl = 20, nominal arm")
    bx.grid(True, which="both", alpha=0.3)
    bx.legend(fontsize=8)
    fig.tight_layout()
    path = out / f"task_{name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name


def task_rows(trials: int, out: Path | None) -> list[dict[str, str]]:
    """One row per task (module docstring); with ``out`` the figures are written there."""
    from dolc_gym.physics import ArmParams
    from dolc_gym.task import TASKS, make_task, torque_peaks

    rows = []
    for name in TASKS:
        task = make_task(name)
        p = ArmParams()
        _, dq, _ = task.joint(p, np.linspace(0.0, task.period_s, 4001))
        peaks = torque_peaks(task, p)
        first, last, rms = _run(name, trials)
        if out is not None:
            _figure(name, task.label, first, last, trials, out)
        rows.append({"task": f"`{name}`", "T (s)": f"{task.period_s:g}",
                     "peak speed (rad/s)": ", ".join(f"{v:.2f}" for v in np.abs(dq).max(axis=0)),
                     "peak torque (N m)": ", ".join(f"{v:.1f}" for v in peaks),
                     "RMS@1 (mm)": f"{1e3 * rms[0]:.3g}", f"RMS@{trials} (mm)": f"{1e3 * rms[-1]:.3g}"})
    return rows


def main(argv: list[str] | None = None) -> int:
    """Write the figures and the table (module docstring); returns the exit status."""
    import pandas as pd

    from dolc_gym.io import write_atomic

    ap = argparse.ArgumentParser(prog="task-figures", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="folder of the figures task_<name>.png (default: none)")
    ap.add_argument("--table", default=None, help="also write the table (Markdown) to this file")
    ap.add_argument("--trials", type=int, default=10)
    args = ap.parse_args(argv)
    out = Path(args.out) if args.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    rows = task_rows(args.trials, out)
    table = pd.DataFrame(rows).to_markdown(index=False, colalign=["left"] + ["right"] * (len(rows[0]) - 1),
                                           disable_numparse=True)
    print(table)
    if args.table:
        Path(args.table).parent.mkdir(parents=True, exist_ok=True)
        write_atomic(Path(args.table), table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

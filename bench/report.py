"""Aggregation of benchmark results into the table, CSV, JSON summary and figures."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from baselines.runner import flatten_metrics

from .methods import METHODS

__all__ = ["Results", "write_json_atomic", "markdown_table", "write_per_trial_csv", "summary", "plot_all"]

#: Results keyed by (method, scenario, seed): the per-trial metric dicts.
Results = dict[tuple[str, str, int], list[dict[str, Any]]]

#: Threshold of the "trials to 1 mm" column (m).
TARGET_M = 1e-3


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file and an atomic rename (no half-written files)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(_jsonable(data), indent=1, allow_nan=True) + "\n")
    os.replace(tmp, path)


def _table_trials(n_trials: int) -> list[int]:
    trials = [t for t in (1, 5, 20) if t <= n_trials]
    if n_trials not in trials:
        trials.append(n_trials)
    return trials


def _rows(results: Results, methods: list[str], scenarios: list[str]):
    for scenario in scenarios:
        for method in methods:
            per_seed = {seed: m for (mm, sc, seed), m in results.items() if mm == method and sc == scenario}
            if per_seed:
                yield method, scenario, per_seed


def summary(results: Results, methods: list[str], scenarios: list[str]) -> list[dict[str, Any]]:
    """One record per method and scenario: seed means and standard deviations of every table entry."""
    out = []
    for method, scenario, per_seed in _rows(results, methods, scenarios):
        seeds = sorted(per_seed)
        n = min(len(per_seed[s]) for s in seeds)
        rms = np.array([[per_seed[s][t]["cartesian_rms_m"] for t in range(n)] for s in seeds])  # (S, n)
        last = [per_seed[s][n - 1] for s in seeds]
        mean_curve = rms.mean(axis=0)
        reach = np.flatnonzero(mean_curve <= TARGET_M)
        out.append({
            "method": method, "scenario": scenario, "seeds": seeds, "n_trials": n,
            "rms_mean_m": mean_curve.tolist(), "rms_std_m": rms.std(axis=0).tolist(),
            "last_mean_error_m": float(np.mean([m["cartesian_mean_m"] for m in last])),
            "last_max_error_m": float(np.mean([m["cartesian_max_m"] for m in last])),
            "last_torque_rms_nm": np.mean([m["torque_rms_nm"] for m in last], axis=0).tolist(),
            "trials_to_1mm": int(reach[0] + 1) if reach.size else None,
            "diverged": bool(any(m["diverged"] for s in seeds for m in per_seed[s][:n])),
        })
    return out


def _mm(x_m: float) -> str:
    """A length in m as mm with a precision that suits its size."""
    mm = 1e3 * x_m
    if not np.isfinite(mm):
        return "nan"
    if mm == 0 or abs(mm) >= 0.01:
        return f"{mm:.{3 if abs(mm) < 10 else 2 if abs(mm) < 100 else 1}f}"
    return f"{mm:.1e}"


def _pm(mean: float, std: float) -> str:
    if std <= 1e-9 * abs(mean):  # identical seeds: the rest is rounding in the mean
        std = 0.0
    return f"{_mm(mean)} ± {_mm(std)}"


def markdown_table(records: list[dict[str, Any]]) -> str:
    """The comparison table (mm unless stated; mean ± std over seeds)."""
    if not records:
        return "(no results)"
    n_trials = max(r["n_trials"] for r in records)
    trials = _table_trials(n_trials)
    head = (["method", "scenario"] + [f"RMS@{t}" for t in trials]
            + [f"mean@{n_trials}", f"max@{n_trials}", "torque RMS (N m)", "trials to 1 mm", "diverged"])
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 3) + [":---:"]) + "|"]
    for r in records:
        cells = [r["method"], r["scenario"]]
        for t in trials:
            cells.append(_pm(r["rms_mean_m"][t - 1], r["rms_std_m"][t - 1]) if t <= r["n_trials"] else "")
        tq = r["last_torque_rms_nm"]
        cells += [_mm(r["last_mean_error_m"]), _mm(r["last_max_error_m"]),
                  f"{tq[0]:.1f}, {tq[1]:.1f}", str(r["trials_to_1mm"]) if r["trials_to_1mm"] else "—",
                  "yes" if r["diverged"] else "no"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_per_trial_csv(results: Results, path: Path) -> None:
    """One row per method, scenario, seed and trial with every metric."""
    rows = []
    for (method, scenario, seed), metrics in sorted(results.items()):
        for t, m in enumerate(metrics, start=1):
            rows.append({"method": method, "scenario": scenario, "seed": seed, "trial": t,
                         **flatten_metrics({k: np.asarray(v) if isinstance(v, list) else v for k, v in m.items()})})
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def plot_all(records: list[dict[str, Any]], out: Path) -> list[str]:
    """Learning curves per scenario (seed mean, min-max band) and a bar chart of the final RMS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    files = []
    scenarios = list(dict.fromkeys(r["scenario"] for r in records))
    for scenario in scenarios:
        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        for r in (r for r in records if r["scenario"] == scenario):
            mean = 1e3 * np.asarray(r["rms_mean_m"])
            std = 1e3 * np.asarray(r["rms_std_m"])
            t = np.arange(1, len(mean) + 1)
            line, = ax.semilogy(t, mean, label=r["method"])
            ax.fill_between(t, np.maximum(mean - std, 1e-6), mean + std, color=line.get_color(), alpha=0.2)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("trial")
        ax.set_ylabel("Cartesian RMS error (mm)")
        ax.set_title(f"Learning curves, scenario {scenario} (mean ± std over seeds)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        name = f"learning_curves_{scenario.replace('+', '_')}.png"
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        files.append(name)
    methods = list(dict.fromkeys(r["method"] for r in records))
    fig, ax = plt.subplots(figsize=(max(7.0, 0.9 * len(methods) * len(scenarios) / 2), 4.5))
    width = 0.8 / max(1, len(scenarios))
    for k, scenario in enumerate(scenarios):
        vals, errs = [], []
        for m in methods:
            r = next((r for r in records if r["method"] == m and r["scenario"] == scenario), None)
            vals.append(1e3 * r["rms_mean_m"][-1] if r else np.nan)
            errs.append(1e3 * r["rms_std_m"][-1] if r else 0.0)
        ax.bar(np.arange(len(methods)) + (k - (len(scenarios) - 1) / 2) * width, vals, width, yerr=errs,
               label=scenario, capsize=2)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(methods)))
    ax.set_xticklabels(methods, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("final-trial Cartesian RMS error (mm)")
    ax.set_title("Final RMS error by method and scenario")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "final_rms.png", dpi=120)
    plt.close(fig)
    files.append("final_rms.png")
    return files


def method_labels(methods: list[str]) -> str:
    """A Markdown legend of the method names."""
    return "\n".join(f"- `{m}`: {METHODS[m].label}" for m in methods)

"""The task suite's aggregate view: many tasks and scenarios (*tracks*), one table per question.

From the per-trial rows of a run over several tracks (:func:`dolc_gym.results.report.per_trial_frame`):

* **RMS@k per track**: the interquartile mean over seeds of each method's executed Cartesian RMS
  (mm) at trial ``k``, one row per task and scenario.
* **Normalised score** of a run (one seed on one track): ``1 - RMS_method@k / RMS_baseline@k``,
  the fraction of the baseline's error (feedback + DOB, ``fb_dob``, on the same track, seed and
  trial) that the method removes: 1 is perfect tracking, 0 no better than feedback + DOB, below 0
  worse. Its **IQM over all runs of all tracks** with a 95 % stratified-bootstrap CI (seeds
  resampled within each track, as rliable's ``get_interval_estimates``).
* **Performance profile**: the fraction of runs (seeds x tracks) whose RMS@k is at or below a
  threshold, for thresholds from 1 um to 100 mm, with its stratified-bootstrap CI (rliable's
  ``create_performance_profile`` on the negated errors); the table gives it at 1 mm and 0.1 mm.
* **Probability of improvement** ``P(X > Y)`` between two methods' normalised scores, averaged over
  tracks (the Mann-Whitney U statistic over seed pairs, rliable's ``probability_of_improvement``).

The statistics are :mod:`dolc_gym.results.stats`: rliable's methods, and its draws: one
``RandomState(0)`` feeds the profiles (method by method) and then the score CIs, in the order of the
rliable calls this module made under NumPy's global seed 0.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dolc_gym.io import write_atomic, write_json_atomic

from . import stats
from .report import BOOTSTRAP_REPS, _mm

__all__ = ["BASELINE", "PROFILE_THRESHOLDS_M", "suite_summary", "suite_parts", "write_suite"]

#: The method whose error the normalised score is relative to (by name, any rate).
BASELINE = "fb_dob"
#: Thresholds of the performance profile (m), log-spaced from 1 um to 100 mm.
PROFILE_THRESHOLDS_M = np.logspace(-6, -1, 51)
_MARKS_M = (1e-3, 1e-4)


def _tracks(df) -> list[tuple[str, str]]:
    return list(dict.fromkeys(zip(df["task"], df["scenario"])))


def _rms_matrix(df, method: str, tracks: list[tuple[str, str]], seeds: list[int], trial: int) -> np.ndarray:
    """``(seeds, tracks)`` executed RMS (m) of ``method`` at ``trial``; NaN where missing."""
    g = df[(df["method"] == method) & (df["trial"] == trial)]
    table = g.set_index(["seed", "task", "scenario"])["executed_cartesian_rms_m"]
    out = np.full((len(seeds), len(tracks)), np.nan)
    for j, (task, scenario) in enumerate(tracks):
        for i, s in enumerate(seeds):
            out[i, j] = table.get((s, task, scenario), np.nan)
    return out


def _limited(df, method: str, tracks: list[tuple[str, str]], trial: int) -> list[int]:
    """Per track: the seeds whose trial ``trial`` of ``method`` a limit, stop or rollback touched."""
    g = df[(df["method"] == method) & (df["trial"] == trial)]
    return [int(g[(g["task"] == task) & (g["scenario"] == scenario)]["limited"].sum()) for task, scenario in tracks]


def suite_summary(df, trial: int | None = None, baseline: str = BASELINE) -> dict[str, Any]:
    """The suite's numbers (module docstring) at ``trial`` (default: the last every run has).

    Returns a JSON-serialisable dict: ``trial``, ``tracks``, ``methods``, ``seeds``, ``baseline``
    (the label used, or ``None``), ``rms_iqm_m`` and ``limited_seeds`` per method and track, ``score`` per method
    (``iqm``, ``ci_low``, ``ci_high``; absent without a baseline), ``profile`` per method
    (``thresholds_m``, ``fraction``, ``ci_low``, ``ci_high``) and ``p_improvement``
    ``{x: {y: P(score_x > score_y)}}``.
    """
    tracks = _tracks(df)
    methods = list(dict.fromkeys(df["method"]))
    if trial is None:
        trial = int(df.groupby(["method", "task", "scenario", "seed"])["trial"].max().min())
    seeds = sorted(set.intersection(*(set(g["seed"]) for _, g in df.groupby(["method", "task", "scenario"]))))
    if not seeds:
        raise ValueError("no seed that every method ran on every track")
    rms = {m: _rms_matrix(df, m, tracks, seeds, trial) for m in methods}
    full = {m: x for m, x in rms.items() if np.all(np.isfinite(x))}  # methods that ran every track
    base = next((m for m in methods if m.split("@")[0] == baseline and m in full), None)
    out: dict[str, Any] = {
        "trial": trial, "tracks": [list(t) for t in tracks], "methods": methods, "seeds": seeds, "baseline": base,
        "limited_seeds": {m: _limited(df, m, tracks, trial) for m in methods},
        "complete": list(full), "rms_iqm_m": {m: [float(stats.iqm_columns(x[:, j][:, None])[0]) if np.isfinite(x[:, j]).all()
                                                  else None for j in range(len(tracks))] for m, x in rms.items()},
    }
    rng = np.random.RandomState(0)  # one stream: the profiles, then the score CIs (module docstring)
    tau = -PROFILE_THRESHOLDS_M
    out["profile"] = {}
    for m, x in full.items():
        # the fraction with -rms > -tau is the fraction with rms < tau
        prof, prof_ci = stats.performance_profile(-x, tau, BOOTSTRAP_REPS, rng)
        out["profile"][m] = {"thresholds_m": PROFILE_THRESHOLDS_M.tolist(), "fraction": prof.tolist(),
                             "ci_low": prof_ci[0].tolist(), "ci_high": prof_ci[1].tolist()}
    if base is not None:
        scores = {m: 1.0 - x / full[base] for m, x in full.items() if m != base}
        out["score"] = {}
        for m, x in scores.items():
            point, ci = stats.interval_estimate(x, lambda s: np.array([stats.iqm(s)]), BOOTSTRAP_REPS, rng)
            out["score"][m] = {"iqm": float(point[0]), "ci_low": float(ci[0, 0]), "ci_high": float(ci[1, 0])}
        out["p_improvement"] = {x: {y: stats.probability_of_improvement(scores[x], scores[y])
                                    for y in scores if y != x} for x in scores}
    return out


def _fraction_at(summary: dict[str, Any], method: str, threshold_m: float) -> float | None:
    p = summary["profile"].get(method)
    if p is None:
        return None
    k = int(np.argmin(np.abs(np.log(PROFILE_THRESHOLDS_M / threshold_m))))
    return float(p["fraction"][k])


def suite_parts(summary: dict[str, Any]) -> list[tuple[str, list[dict[str, str]], list[str], list[str]]]:
    """The suite's tables as ``(heading, rows, alignment, legend lines)``, for Markdown and HTML."""
    k, methods, base = summary["trial"], summary["methods"], summary["baseline"]
    per_track = []
    for j, (task, scenario) in enumerate(summary["tracks"]):
        row = {"task": task, "scenario": scenario}
        row.update({m: _mm(summary["rms_iqm_m"][m][j]) + (" †" if summary["limited_seeds"][m][j] else "")
                    for m in methods})
        per_track.append(row)
    parts = [(f"RMS@{k} per track (mm, IQM over seeds)", per_track, ["left", "left"] + ["right"] * len(methods),
              [f"Executed Cartesian RMS error of trial {k}, interquartile mean over {len(summary['seeds'])} seeds; "
               "† a limit, stop or memory rollback touched that trial for at least one seed."])]
    agg = []
    for m in summary["complete"]:
        row = {"method": m}
        sc = summary.get("score", {}).get(m)
        row["score IQM [95 % CI]"] = ("baseline" if m == base else
                                      f"{sc['iqm']:.3f} [{sc['ci_low']:.3f}, {sc['ci_high']:.3f}]" if sc else "n/a")
        for t in _MARKS_M:
            f = _fraction_at(summary, m, t)
            row[f"runs <= {1e3 * t:g} mm"] = "n/a" if f is None else f"{f:.2f}"
        agg.append(row)
    legend = [f"score: 1 - RMS@{k} / RMS@{k} of {base or 'fb_dob (absent from this run)'} on the same track, seed "
              f"and trial (1 = perfect, 0 = no better than feedback + DOB, < 0 worse); IQM over all "
              f"{len(summary['seeds'])} seeds x {len(summary['tracks'])} tracks, 95 % stratified-bootstrap CI "
              f"(percentile, {BOOTSTRAP_REPS} reps, as rliable). runs <= x: the performance profile, the fraction of those runs "
              "whose RMS is at or below x."]
    parts.append((f"Aggregate over {len(summary['tracks'])} tracks at trial {k}", agg,
                  ["left"] + ["right"] * (len(agg[0]) - 1 if agg else 0), legend))
    pi = summary.get("p_improvement")
    if pi:
        names = list(pi)
        rows = [{"P(row > column)": x, **{y: ("" if x == y else f"{pi[x][y]:.2f}") for y in names}} for x in names]
        parts.append(("Probability of improvement (normalised score)", rows, ["left"] + ["right"] * len(names),
                      ["P(X > Y): the probability that method X's normalised score on a track beats method Y's, "
                       "over seed pairs, averaged over tracks (Mann-Whitney U, as rliable)."]))
    return parts


def plot_profiles(summary: dict[str, Any], out: Path) -> str:
    """The performance profiles (fraction of runs at or below each RMS threshold) as ``suite_profiles.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.8))
    for m, p in summary["profile"].items():
        x = 1e3 * np.asarray(p["thresholds_m"])
        line, = ax.semilogx(x, p["fraction"], label=m)
        ax.fill_between(x, p["ci_low"], p["ci_high"], color=line.get_color(), alpha=0.15, linewidth=0)
    ax.set_xlabel(f"RMS@{summary['trial']} threshold (mm)")
    ax.set_ylabel("fraction of runs at or below")
    ax.set_title(f"Performance profiles over {len(summary['tracks'])} tracks x {len(summary['seeds'])} seeds, 95 % CI")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "suite_profiles.png", dpi=120)
    plt.close(fig)
    return "suite_profiles.png"


def write_suite(df, out: str | Path, trial: int | None = None,
                plots: bool = True) -> tuple[dict[str, Any], list[tuple[str, list[dict[str, str]], list[str], list[str]]], list[str]]:
    """Write ``suite.md`` and ``suite.json`` (and ``suite_profiles.png``) to ``out``; returns the
    summary, the table parts and the files written."""
    import pandas as pd

    out = Path(out)
    summary = suite_summary(df, trial)
    parts = suite_parts(summary)
    text = "\n\n".join(f"## {h}\n\n" + pd.DataFrame(rows).to_markdown(index=False, colalign=align, disable_numparse=True)
                       + "\n\n" + "\n".join(legend) for h, rows, align, legend in parts if rows)
    write_atomic(out / "suite.md", "# Task suite\n\n" + text + "\n")
    write_json_atomic(out / "suite.json", summary)
    files = ["suite.md", "suite.json"]
    if plots:
        files.append(plot_profiles(summary, out))
    return summary, parts, files

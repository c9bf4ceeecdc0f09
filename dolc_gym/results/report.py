"""The one report pipeline: per-trial rows -> summary (IQM + bootstrap CI) -> table, CSV, JSON, plots.

Every comparison of the project (``dolc-bench``, the paper reproduction, ``train.evaluate
--compare``) hands its per-trial results to :func:`write_report`, which writes one folder layout:

==================  ==========================================================================
``per_trial.csv``   one row per method, scenario, seed and trial (:func:`per_trial_frame`), no wall times
``summary.json``    one record per method and scenario (:func:`summarise`) and the definitions
``table.md``        the comparison table (:func:`markdown_table`) and its legend
``config.json``     the run's settings and :func:`dolc_gym.results.provenance.provenance`
``report.html``     the table, learning curves (inline SVG), definitions, provenance (:mod:`.report_html`)
``*.png``           the same learning curves (:func:`plot_curves`) and the final-trial bar chart
==================  ==========================================================================

Definitions (also written into ``summary.json``):

* **Executed and greedy.** ``executed_cartesian_rms_m`` (= ``cartesian_rms_m``) is the trial the arm
  actually ran, exploration noise included: tables headline it. ``executions`` counts the plant
  executions a method used up to and including that trial (its replays, probing or adjoint
  experiments, privileged copies under ``sim``: ``docs/protocol.md``). ``greedy_cartesian_rms_m`` is
  an *evaluation* that was never executed: the method's deterministic policy on a shadow copy of
  the same trial (:mod:`train.callbacks`); for methods that act without noise it equals the
  executed value. The ``protocol`` and ``reward_source`` of each row are columns too.
* **Statistics** (:mod:`dolc_gym.results.stats`, rliable's methods and, draw for draw, its numbers).
  Over seeds: the interquartile mean (IQM) with a 95 % stratified-bootstrap confidence interval
  (percentile method, :data:`BOOTSTRAP_REPS` replications, ``RandomState(0)``; each trial's column
  resampled on its own, as rliable's ``get_interval_estimates``) and the probability that the
  method's executed RMS is below the reference method's over seed pairs (the Mann-Whitney U
  statistic, rliable's ``probability_of_improvement`` on negated errors). A method whose curves are
  identical for every seed (deterministic on identical trials) reports "one realisation" instead of
  an interval.
* **Limited.** A trial is *limited* if a limit or stop touched it: the feed-forward clip
  (``ff_saturated_steps > 0``), the actuator limit (``torque_saturated_steps > 0``), a stop of the
  simulation (``terminated``: non-finite state, or a joint error or speed bound) or a rollback of
  the learner's memory (``memory_restored``), in the executed or the greedy trial. Cells computed
  from a limited trial carry a dagger (†).
* **Diverged.** Per seed, *simulation* divergence: some trial was terminated; *learning*
  divergence: the last executed trial's RMS exceeds :data:`LEARNING_DIVERGENCE` ``vs_best`` times
  the seed's best trial, or ``vs_first`` times its first trial.
* A trial that stopped before its first sample reports the error of the state it stopped in
  (``n_samples = 0``, ``terminated = True``): metrics are never NaN.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from dolc_gym.io import write_atomic, write_json_atomic

from . import stats
from .report_html import write_html

__all__ = ["per_trial_frame", "summarise", "markdown_table", "write_report", "plot_curves", "report_trials",
           "table_parts", "LIMIT_COLUMNS", "LEARNING_DIVERGENCE", "BOOTSTRAP_REPS", "DEFINITIONS", "rate_label",
           "TARGET_M", "curve_figure", "curve_styles", "family", "COLOURS", "DASHES", "SYMBOLS"]

#: Columns whose non-zero value marks a trial as limited (see the module docstring).
LIMIT_COLUMNS = ("ff_saturated_steps", "torque_saturated_steps", "terminated", "memory_restored",
                 "greedy_ff_saturated_steps", "greedy_torque_saturated_steps", "greedy_terminated")
#: Learning divergence: last trial above ``vs_best`` x the best trial or ``vs_first`` x the first.
LEARNING_DIVERGENCE = {"vs_best": 10.0, "vs_first": 2.0}
#: Wall-time columns: used for the summary's "s/trial", left out of per_trial.csv so that the same
#: seeds give a byte-identical file whatever the machine, its load or the worker count.
TIMING_COLUMNS = ("wall_s_per_trial",)
#: Bootstrap replications of the confidence intervals.
BOOTSTRAP_REPS = 2000
#: Threshold of the "trials to 1 mm" column (m).
TARGET_M = 1e-3
#: Definitions written into summary.json.
DEFINITIONS = {
    "rms": "Cartesian RMS error |x - x_d| over the trial's samples (m), true (noise-free) positions",
    "executed": "the trial the arm ran (exploration included); tables headline it",
    "executions": "plant executions used up to and including the trial (replays, probes and privileged copies "
                  "included; docs/protocol.md); 'executions to 1 mm' counts them (median over seeds)",
    "greedy": "an evaluation, never executed: the deterministic policy on a shadow copy of the same trial; equal "
              "to the executed value for methods that act without noise",
    "protocol": "hardware: learns only from its own executions and measured signals; sim: privileged copies of "
                "the plant allowed, each counted as an execution (docs/protocol.md)",
    "reward_source": "measured: the RL reward from the forward kinematics of the measured joint angles; true: "
                     "from the true tip position (privileged under sensor noise)",
    "iqm": "interquartile mean over seeds, 95 % stratified-bootstrap CI (percentile, "
           f"{BOOTSTRAP_REPS} reps, numpy RandomState(0); rliable's method and draws, dolc_gym.results.stats)",
    "p_beats_reference": "P(method's executed RMS < reference's) over seed pairs (Mann-Whitney U / pairs, "
                         "rliable's probability of improvement; dolc_gym.results.stats)",
    "limited": "a limit or stop touched the trial: " + ", ".join(LIMIT_COLUMNS) + " non-zero",
    "diverged_simulation": "seeds with a terminated trial (non-finite state or a stop bound)",
    "diverged_learning": f"seeds whose last executed RMS > {LEARNING_DIVERGENCE['vs_best']:g} x best or > "
                         f"{LEARNING_DIVERGENCE['vs_first']:g} x first trial",
}

_KEYS = ("method", "task", "scenario", "time_law")


def rate_label(control_rate_hz: float) -> str:
    """``1000.0 -> "1kHz"``, ``100.0 -> "100Hz"``."""
    hz = float(control_rate_hz)
    if hz >= 1000 and (hz / 1000).is_integer():
        return f"{hz / 1000:g}kHz"
    return f"{hz:g}Hz"


def per_trial_frame(rows: Iterable[dict[str, Any]]):
    """A pandas DataFrame of per-trial rows, completed with the derived columns.

    Each row needs ``method``, ``scenario``, ``seed``, ``trial``, ``executions`` and the flat trial
    metrics (``cartesian_rms_m``, ...; per-joint metrics as ``name_1``, ``name_2``). Adds
    ``executed_cartesian_rms_m`` (the executed trial's, the headline), ``greedy_cartesian_rms_m``
    (the executed value where absent: noise-free methods), ``protocol`` and ``reward_source`` (where
    absent: ``"unstated"``), ``terminated`` (from ``diverged``, the simulation's stop),
    ``memory_restored`` (False where absent) and ``limited``; sorts by the key columns.
    """
    import pandas as pd

    df = pd.DataFrame(list(rows))
    if df.empty:
        raise ValueError("no per-trial rows to report")
    for need in ("method", "scenario", "seed", "trial", "cartesian_rms_m", "executions"):
        if need not in df or df[need].isna().any():
            raise ValueError(f"per-trial rows need a {need!r} column, in every row")
    if "time_law" not in df:
        df["time_law"] = "smooth"
    df["task"] = df["task"].fillna("circle") if "task" in df else "circle"  # the paper's circle, before tasks had names
    for col in ("protocol", "reward_source"):
        df[col] = df[col].fillna("unstated") if col in df else "unstated"
    df["executed_cartesian_rms_m"] = df["cartesian_rms_m"]
    df["executions"] = df["executions"].astype(np.int64)
    if "diverged" in df and "terminated" not in df:
        df = df.rename(columns={"diverged": "terminated"})
    for col in ("terminated", "memory_restored"):
        df[col] = df[col].fillna(False).astype(bool) if col in df else False
    if "greedy_diverged" in df:
        df = df.rename(columns={"greedy_diverged": "greedy_terminated"})
    if "greedy_cartesian_rms_m" not in df:
        df["greedy_cartesian_rms_m"] = np.nan
    df["greedy_cartesian_rms_m"] = df["greedy_cartesian_rms_m"].fillna(df["cartesian_rms_m"])
    limited = np.zeros(len(df), dtype=bool)
    for col in LIMIT_COLUMNS:
        if col in df:
            limited |= df[col].fillna(0).astype(float).to_numpy() != 0
    df["limited"] = limited
    first = ["method", "task", "scenario", "time_law", "protocol", "reward_source", "seed", "trial", "executions",
             "executed_cartesian_rms_m", "greedy_cartesian_rms_m", "cartesian_rms_m", "limited", "terminated",
             "memory_restored"]
    cols = first + [c for c in df.columns if c not in first]
    df = df[cols]
    # scenarios, laws and methods keep the order of their first appearance (the run's configuration)
    rank = {c: {v: i for i, v in enumerate(dict.fromkeys(df[c]))} for c in ("task", "scenario", "time_law", "method")}
    return df.sort_values(["task", "scenario", "time_law", "method", "seed", "trial"], kind="stable",
                          key=lambda col: col.map(rank[col.name]) if col.name in rank else col).reset_index(drop=True)


def report_trials(n_trials: int, marks: Iterable[int] = (1, 5, 20)) -> list[int]:
    """The trials a table reports: ``marks`` up to ``n_trials``, and the last trial."""
    trials = sorted({t for t in marks if t <= n_trials} | {n_trials})
    return trials


#: The IQM of each column (trial) of a ``(seeds, trials)`` matrix: :func:`dolc_gym.results.stats.iqm_columns`.
_iqm_axis0 = stats.iqm_columns


def _interval(scores: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM per column of ``scores (S, T)`` and its 95 % stratified-bootstrap CI (:mod:`~dolc_gym.results.stats`:
    each column resampled on its own, ``RandomState(seed)``; rliable's draws)."""
    point = stats.iqm_columns(scores)
    if scores.shape[0] < 2 or np.all(np.ptp(scores, axis=0) == 0):
        return point, point.copy(), point.copy()
    ci = stats.stratified_bootstrap_ci(scores, stats.iqm_columns, BOOTSTRAP_REPS, np.random.RandomState(seed))
    return point, ci[0], ci[1]


def _p_beats(x: np.ndarray, y: np.ndarray) -> float:
    """P(x < y) for errors over seed pairs (the probability of improvement of the negated errors)."""
    return stats.probability_of_improvement(-x[:, None], -y[:, None])


def _scores(g, column: str) -> tuple[list[int], np.ndarray]:
    wide = g.pivot(index="seed", columns="trial", values=column).sort_index()
    n = int(wide.notna().all(axis=0).to_numpy().cumprod().sum())  # trials every seed has
    return [int(s) for s in wide.index], wide.to_numpy(dtype=np.float64)[:, :n]


def summarise(df, reference: str | None = None, marks: Iterable[int] = (1, 5, 20)) -> list[dict[str, Any]]:
    """One record per method, task, scenario and time law (see the module docstring for the definitions).

    Args:
        df: :func:`per_trial_frame` output.
        reference: method label the ``p_beats_reference`` entries compare against (same task, scenario
            and time law); ``None`` for none.
        marks: trials to report (plus the last).
    """
    out = []
    groups = {k: g for k, g in df.groupby(list(_KEYS), sort=False)}
    for key, g in groups.items():
        method, task, scenario, law = key
        seeds, executed = _scores(g, "executed_cartesian_rms_m")
        _, greedy = _scores(g, "greedy_cartesian_rms_m")
        _, execs = _scores(g, "executions")
        n = executed.shape[1]
        if n == 0:
            continue
        lim = g.pivot(index="seed", columns="trial", values="limited").sort_index().to_numpy()[:, :n].astype(bool)
        term = g.pivot(index="seed", columns="trial", values="terminated").sort_index().to_numpy()[:, :n].astype(bool)
        greedy = greedy[:, :n]
        execs = execs[:, :n]
        stochastic = bool(not np.array_equal(greedy, executed))
        one = bool(len(seeds) > 1 and np.all(np.ptp(greedy, axis=0) == 0) and np.all(np.ptp(executed, axis=0) == 0))
        point, lo, hi = _interval(executed)
        curve = {"iqm": point.tolist(), "ci_low": lo.tolist(), "ci_high": hi.tolist()}
        greedy_curve = None
        if stochastic:
            gp, glo, ghi = _interval(greedy)
            greedy_curve = {"iqm": gp.tolist(), "ci_low": glo.tolist(), "ci_high": ghi.tolist()}
        exec_median = np.median(execs, axis=0)
        ref = None
        if reference is not None and reference != method:
            r = groups.get((reference, task, scenario, law))
            if r is not None:
                ref = _scores(r, "executed_cartesian_rms_m")[1]
        trials = {}
        for t in report_trials(n, marks):
            c = t - 1
            cell = {"iqm": float(point[c]), "ci_low": float(lo[c]), "ci_high": float(hi[c]),
                    "executions": float(exec_median[c]),
                    "limited": bool(lim[:, c].any()), "limited_seeds": int(lim[:, c].sum())}
            if greedy_curve is not None:
                cell.update(greedy_iqm=greedy_curve["iqm"][c], greedy_ci_low=greedy_curve["ci_low"][c],
                            greedy_ci_high=greedy_curve["ci_high"][c])
            if ref is not None and ref.shape[1] > c:
                cell["p_beats_reference"] = _p_beats(executed[:, c], ref[:, c])
            trials[str(t)] = cell
        learning = 0
        if n >= 2:
            last, best, first = executed[:, -1], executed.min(axis=1), executed[:, 0]
            learning = int(np.sum((last > LEARNING_DIVERGENCE["vs_best"] * best)
                                  | (last > LEARNING_DIVERGENCE["vs_first"] * first)))
        reach = np.flatnonzero(point <= TARGET_M)
        last_rows = g[g["trial"] == n]
        tq = [float(last_rows[c].mean()) for c in ("torque_rms_nm_1", "torque_rms_nm_2") if c in last_rows]
        wall = float(g["wall_s_per_trial"].mean()) if "wall_s_per_trial" in g else None
        rec = {
            "method": method, "task": task, "scenario": scenario, "time_law": law,
            "protocol": str(g["protocol"].iloc[0]), "reward_source": str(g["reward_source"].iloc[0]),
            "seeds": seeds, "n_seeds": len(seeds),
            "n_trials": n, "stochastic_acting": stochastic, "one_realisation": one, "curve": curve,
            "greedy_curve": greedy_curve, "executions_curve": exec_median.tolist(), "trials": trials,
            "reference": reference if ref is not None else None,
            "limited_trials": int(lim.sum()), "total_trials": int(lim.size),
            "diverged": {"simulation": int(term.any(axis=1).sum()), "learning": learning},
            "trials_to_1mm": int(reach[0] + 1) if reach.size else None,
            "executions_to_1mm": float(exec_median[reach[0]]) if reach.size else None,
            "last": {"mean_error_m": float(last_rows["cartesian_mean_m"].mean()) if "cartesian_mean_m" in g else None,
                     "max_error_m": float(last_rows["cartesian_max_m"].mean()) if "cartesian_max_m" in g else None,
                     "torque_rms_nm": tq},
            "wall_s_per_trial": wall,
        }
        out.append(rec)
    return out


def _mm(x_m: float | None) -> str:
    """A length in m as mm with a precision that suits its size."""
    if x_m is None or not np.isfinite(x_m):
        return "n/a"
    mm = 1e3 * x_m
    if mm == 0 or abs(mm) >= 0.01:
        return f"{mm:.{3 if abs(mm) < 10 else 2 if abs(mm) < 100 else 1}f}"
    return f"{mm:.1e}"


def _cell(c: dict[str, Any], one: bool, prefix: str = "") -> str:
    v = _mm(c[f"{prefix}iqm"])
    lo, hi = c[f"{prefix}ci_low"], c[f"{prefix}ci_high"]
    s = v if one or lo == hi else f"{v} [{_mm(lo)}, {_mm(hi)}]"
    return s + (" †" if c["limited"] else "")


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def markdown_table(records: list[dict[str, Any]], marks: Iterable[int] = (1, 5, 20)) -> str:
    """The comparison table (mm; see the module docstring), followed by its legend."""
    import pandas as pd

    if not records:
        return "(no results)"
    rows, align, legend = table_parts(records, marks)
    table = pd.DataFrame(rows).to_markdown(index=False, colalign=align, disable_numparse=True)
    return table + "\n" + "\n".join(legend)


def table_parts(records: list[dict[str, Any]],
                marks: Iterable[int] = (1, 5, 20)) -> tuple[list[dict[str, str]], list[str], list[str]]:
    """The comparison table as ``(rows, alignment, legend lines)``: each row maps a column name to its
    cell text; one formatting for :func:`markdown_table` and the HTML page (:mod:`dolc_gym.results.report_html`)."""
    if not records:
        return [], [], []
    n_max = max(r["n_trials"] for r in records)
    trials = report_trials(n_max, marks)
    p_at = 20 if n_max >= 20 else n_max
    laws = {r["time_law"] for r in records}
    tasks = {r.get("task", "circle") for r in records} != {"circle"}  # a task column unless all are the paper's circle
    reference = next((r["reference"] for r in records if r["reference"]), None)
    rows = []
    for r in records:
        row = {"method": r["method"]}
        if tasks:
            row["task"] = r["task"]
        row.update(scenario=r["scenario"], protocol=_protocol_label(r))
        if len(laws) > 1:
            row["time law"] = r["time_law"]
        row["seeds"] = f"{r['n_seeds']}" + (" (one realisation)" if r["one_realisation"] else "")
        for t in trials:
            c = r["trials"].get(str(t))
            row[f"RMS@{t}"] = _cell(c, r["one_realisation"]) if c else ""
        last = r["trials"][str(r["n_trials"])]
        row[f"greedy@{n_max}"] = (_cell(last, r["one_realisation"], "greedy_") if r["stochastic_acting"]
                                  else "= executed")
        row[f"executions@{n_max}"] = f"{last['executions']:g}"
        if reference:
            c = r["trials"].get(str(p_at))
            p = c.get("p_beats_reference") if c else None
            row[f"P(beats {reference})@{p_at}"] = "" if p is None else f"{p:.2f}"
        tq = r["last"]["torque_rms_nm"]
        row[f"torque RMS@{n_max} (N m)"] = ", ".join(f"{x:.1f}" for x in tq)
        row["executions to 1 mm"] = f"{r['executions_to_1mm']:g}" if r["executions_to_1mm"] else "—"
        row["limited trials"] = f"{r['limited_trials']}/{r['total_trials']}"
        d = r["diverged"]
        parts = [f"sim {d['simulation']}/{r['n_seeds']}"] if d["simulation"] else []
        parts += [f"learning {d['learning']}/{r['n_seeds']}"] if d["learning"] else []
        row["diverged"] = ", ".join(parts) or "no"
        row["s/trial"] = "" if r["wall_s_per_trial"] is None else f"{r['wall_s_per_trial']:.3g}"
        rows.append(row)
    n_keys = 3 + (len(laws) > 1) + tasks
    align = ["left"] * n_keys + ["right"] * (len(rows[0]) - n_keys)
    legend = [
        "",
        f"RMS@k: Cartesian RMS error (mm, true tip positions) of the k-th reported trial as the arm executed it "
        f"(exploration included), interquartile mean over seeds with its 95 % stratified-bootstrap CI in brackets "
        f"(percentile, {BOOTSTRAP_REPS} reps, as rliable); \"one realisation\": every seed gave the same numbers. protocol: "
        f"hardware (learns only from its own executions and measured signals) or sim (privileged copies of the "
        f"plant, each counted), with the RL reward's source (docs/protocol.md). greedy@{n_max}: an evaluation never "
        f"executed (the deterministic policy on a shadow copy of trial {n_max}) for methods that explore. "
        f"executions@{n_max}: plant executions used up to trial {n_max} (median over seeds; replays and probes "
        f"included). † a limit, stop or memory rollback touched that trial for at least one seed; \"limited "
        f"trials\": such trials over all seeds x trials. diverged: seeds with a stopped simulation (sim) or whose "
        f"last trial is > {LEARNING_DIVERGENCE['vs_best']:g}x their best or > "
        f"{LEARNING_DIVERGENCE['vs_first']:g}x their first (learning). executions to 1 mm: executions up to the "
        f"first trial whose IQM is <= 1 mm. s/trial: wall time per reported trial and seed.",
    ]
    if reference:
        legend.append(f"P(beats {reference})@{p_at}: probability that the method's trial-{p_at} RMS is below "
                      f"{reference}'s, over seed pairs (Mann-Whitney U, as rliable's probability of improvement).")
    return rows, align, legend


def _protocol_label(r: dict[str, Any]) -> str:
    """``hardware``, ``sim``, plus ``, true reward`` for an RL reward from the true tip position."""
    label = r.get("protocol", "unstated")
    return label + (", true reward" if r.get("reward_source") == "true" else "")


#: Line colours (matplotlib's default cycle, tab10), cycled over the methods of a figure.
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")
#: Line styles of a family's executed curves, in method order (:func:`curve_styles`), as matplotlib dash
#: patterns in points, ``(offset, (on, off, ...))``; dotted (:data:`GREEDY_DASH`) is left to the greedy
#: evaluations. The first member is solid; the second and third dash in turn along an 18 pt period (6 pt of
#: the second, 6 pt of the third, 6 pt gap): three curves drawn exactly on top of each other show as a line of
#: their three colours in turn, and each shows beside its marker in the legend's sample.
DASHES: tuple[Any, ...] = ("solid", (0, (6, 12)), (12, (6, 12)), (0, (15, 5)), (0, (15, 4, 3, 4)), (0, (9, 3, 3, 3)),
                           (0, (12, 3, 3, 3, 3, 3)))
#: The greedy evaluations' line (thin, dotted).
GREEDY_DASH = (0, (1, 2))
#: Marker symbols of the same members, drawn open (equal markers on top of each other both show); none for
#: the first member.
SYMBOLS = (None, "s", "D", "^", "x", "+", "*")
#: Markers drawn per curve at most: a few, evenly spread.
MAX_MARKERS = 12
#: Resolution of the PNG figures (dots per inch); report.html shows the same figures at the same size.
PNG_DPI = 120
#: Legend entries beyond which the legend goes outside the plot area (on its right).
LEGEND_INSIDE = 5


def _rc():
    """matplotlib's settings of every figure, drawn and saved (a context): dashes in points whatever the line
    width; SVG text as text (crisp, searchable, the browser's font) and reproducible ids (no random salt)."""
    import matplotlib

    return matplotlib.rc_context({"lines.scale_dashes": False, "svg.fonttype": "none", "svg.hashsalt": "dolc_gym",
                                  "font.size": 9})


def family(method: str) -> str:
    """A method's family: its name before the first ``_`` or ``@`` (``rlc_filtered@1kHz`` -> ``rlc``)."""
    return re.split(r"[_@]", method, maxsplit=1)[0]


def curve_styles(methods: list[str]) -> list[int]:
    """The style (an index into :data:`DASHES` and :data:`SYMBOLS`) of each of ``methods`` (a figure's, in
    order; the k-th has colour ``COLOURS[k % len(COLOURS)]``): the method's rank in its :func:`family`,
    moved on to the next style while an earlier method has the same colour and style (colours repeat
    after ten methods), so no two curves of a figure look alike."""
    seen: dict[str, int] = {}
    used: set[tuple[int, int]] = set()
    out = []
    for k, m in enumerate(methods):
        f = family(m)
        style = seen.get(f, 0)
        seen[f] = style + 1
        while (k % len(COLOURS), style % len(DASHES)) in used and len(used) < len(COLOURS) * len(DASHES):
            style += 1
        used.add((k % len(COLOURS), style % len(DASHES)))
        out.append(style % len(DASHES))
    return out


def _text(s: str) -> str:
    """A run's name as matplotlib text: a ``$`` stays a dollar sign (never mathtext)."""
    return s.replace("$", r"\$")


def _mm_log(values: Iterable[float]) -> np.ndarray:
    """Metres -> mm; non-finite and non-positive values -> NaN, a gap (a log axis cannot show them)."""
    mm = 1e3 * np.asarray(values, dtype=np.float64)
    return np.where(np.isfinite(mm) & (mm > 0), mm, np.nan)


def curve_figure(group: list[dict[str, Any]], title: str, x_axis: str = "trial"):
    """One learning-curve figure (a :class:`matplotlib.figure.Figure`) of ``group``, the records of one task,
    scenario and time law in method order: each method's executed IQM over seeds (its :func:`curve_styles`
    line and open markers) with its 95 % CI band, and a dotted line for the greedy evaluation (never executed)
    of methods that explore; log y axis in mm, against trials or (``x_axis="executions"``) plant executions.
    Call it under :func:`_rc`. Artists carry ids for the SVG: ``curve-k``, ``band-k``,
    ``greedy-k`` (k: the method's index)."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    entries = sum(1 + (r["greedy_curve"] is not None) for r in group)
    outside = entries > LEGEND_INSIDE
    fig = Figure(figsize=(8.0, max(4.8, 1.0 + 0.19 * entries) if outside else 4.8))
    ax = fig.subplots()
    for k, (r, style) in enumerate(zip(group, curve_styles([r["method"] for r in group]))):
        colour = COLOURS[k % len(COLOURS)]
        t = np.arange(1, r["n_trials"] + 1) if x_axis == "trial" else np.asarray(r["executions_curve"])
        c = r["curve"]
        lo, hi = _mm_log(c["ci_low"]), _mm_log(c["ci_high"])
        if not np.array_equal(lo, hi, equal_nan=True):
            ax.fill_between(t, lo, hi, color=colour, alpha=0.2, linewidth=0, gid=f"band-{k}")
        step = max(1, -(-len(t) // MAX_MARKERS))  # a marker every `step` trials, staggered along the family
        markers: dict[str, Any] = {} if SYMBOLS[style] is None else {
            "marker": SYMBOLS[style], "markersize": 6, "markerfacecolor": "none", "markeredgewidth": 1.2,
            "markevery": ((style - 1) % step, step)}
        ax.plot(t, _mm_log(c["iqm"]), color=colour, linewidth=1.5, linestyle=DASHES[style], label=_text(r["method"]),
                gid=f"curve-{k}", **markers)
        if r["greedy_curve"] is not None:
            ax.plot(t, _mm_log(r["greedy_curve"]["iqm"]), color=colour, linewidth=1, linestyle=GREEDY_DASH,
                    label=_text(f"{r['method']} (greedy, not executed)"), gid=f"greedy-{k}")
    ax.set_yscale("log")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("trial" if x_axis == "trial" else "plant executions (median over seeds; replays included)")
    ax.set_ylabel("Cartesian RMS error (mm)")
    ax.set_title(_text(f"{title}: executed trials, IQM over seeds, 95 % CI"))
    ax.grid(True, which="both", alpha=0.3)
    if outside:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    else:
        ax.legend(fontsize=8)
    return fig


def _svg(fig, prefix: str) -> str:
    """``fig`` as an inline ``<svg>`` element (no XML prolog) of the PNG's size in pixels (:data:`PNG_DPI`),
    whose ids, and the references to them, start with ``prefix``: unique in a page of several figures. Only
    tags are rewritten (text has no raw ``<``)."""
    import io

    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    svg = buf.getvalue()
    svg = svg[svg.index("<svg"):]
    svg = re.sub(r'(?<=\s)(width|height)="([0-9.]+)pt"', lambda m: f'{m[1]}="{float(m[2]) * PNG_DPI / 72:.0f}"', svg,
                 count=2)
    ids = re.compile(r'(\sid="|url\(#|href="#)')
    return re.sub(r"<[^<>]+>", lambda m: ids.sub(lambda i: i.group(1) + prefix, m.group(0)), svg)


def plot_curves(records: list[dict[str, Any]], out: Path | None = None) -> tuple[list[tuple[str, str]], list[str]]:
    """Draw the figures once, with matplotlib, for both outputs.

    Returns ``(svgs, files)``: ``svgs``, the learning curves (:func:`curve_figure`) per task, scenario and time
    law against trials as ``(title, inline <svg>)`` for ``report.html``; ``files``, the PNG files written to
    ``out`` (none when ``out`` is ``None``): those same figures, the curves against executions too where a
    method used more than one execution per trial, and a final-trial bar chart.
    """
    from matplotlib.figure import Figure

    key = lambda r: (r["task"], r["scenario"], r["time_law"])  # noqa: E731
    groups = list(dict.fromkeys(key(r) for r in records))
    multi_law = len({law for _, _, law in groups}) > 1
    tasks = {task for task, _, _ in groups} != {"circle"}  # name the task unless every row is the paper's circle
    replaying = any(r["executions_curve"] != list(range(1, r["n_trials"] + 1)) for r in records)

    def group_name(task: str, scenario: str, law: str) -> str:
        return f"{f'{task}, ' if tasks else ''}{scenario}{f', {law} law' if multi_law else ''}"

    svgs: list[tuple[str, str]] = []
    files: list[str] = []
    with _rc():
        for g in groups:
            group = [r for r in records if key(r) == g]
            stem = re.sub(r"[^A-Za-z0-9._-]+", "_", f"{f'{g[0]}_' if tasks else ''}{g[1].replace('+', '_')}")
            stem = f"learning_curves_{stem}{f'_{g[2]}' if multi_law else ''}"
            for x_axis in ("trial", "executions") if replaying and out is not None else ("trial",):
                fig = curve_figure(group, group_name(*g), x_axis)
                if x_axis == "trial":
                    svgs.append((group_name(*g), _svg(fig, f"c{len(svgs)}-")))
                if out is not None:
                    name = f"{stem}{'_vs_executions' if x_axis == 'executions' else ''}.png"
                    fig.savefig(out / name, dpi=PNG_DPI, bbox_inches="tight")
                    files.append(name)
        if out is None:
            return svgs, files
        methods = list(dict.fromkeys(r["method"] for r in records))
        fig = Figure(figsize=(max(7.0, 0.55 * len(methods) * len(groups)), 4.5))
        ax = fig.subplots()
        width = 0.8 / max(1, len(groups))
        for k, (task, scenario, law) in enumerate(groups):
            vals: list[float] = []
            err: list[list[float]] = [[], []]
            for m in methods:
                rec = next((r for r in records if (r["method"], *key(r)) == (m, task, scenario, law)), None)
                c = rec["trials"][str(rec["n_trials"])] if rec else None
                v = 1e3 * c["iqm"] if c else np.nan
                vals.append(v)
                err[0].append(v - 1e3 * c["ci_low"] if c else 0.0)
                err[1].append(1e3 * c["ci_high"] - v if c else 0.0)
            ax.bar(np.arange(len(methods)) + (k - (len(groups) - 1) / 2) * width, vals, width, yerr=err, capsize=2,
                   label=_text(group_name(task, scenario, law)))
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(methods)))
        ax.set_xticklabels([_text(m) for m in methods], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("last-trial Cartesian RMS error (mm)")
        ax.set_title("Last trial as executed, IQM over seeds and 95 % CI")
        ax.legend(fontsize=8)
        ax.grid(True, axis="y", which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "final_rms.png", dpi=PNG_DPI)
    files.append("final_rms.png")
    return svgs, files


def write_report(df, out: str | os.PathLike, config: dict[str, Any], reference: str | None = None,
                 marks: Iterable[int] = (1, 5, 20), plots: bool = True, title: str | None = None,
                 legend: str = "", suite: list | None = None) -> tuple[list[dict[str, Any]], str, list[str]]:
    """Write ``per_trial.csv``, ``summary.json``, ``table.md``, ``config.json`` (and plots) to ``out``.

    Args:
        df: :func:`per_trial_frame` output.
        out: the results folder (must exist).
        config: the run's settings and provenance, written as ``config.json`` and into ``summary.json``.
        reference: method label of the ``P(beats ...)`` column.
        marks: trials the table reports (plus the last).
        plots: also write the PNG figures (:func:`plot_curves`; ``report.html`` shows the same learning curves,
            drawn once, as inline SVG either way).
        title: a heading for ``table.md``.
        legend: extra Markdown after the table (e.g. the method names).
        suite: the task suite's table parts (:func:`dolc_gym.results.suite.write_suite`) for the HTML page.

    Returns:
        ``(records, table, files)``: the summary records, the table's Markdown and the files written.
    """
    out = Path(out)
    records = summarise(df, reference, marks)
    table = markdown_table(records, marks)
    rows = df.drop(columns=[c for c in TIMING_COLUMNS if c in df])
    write_atomic(out / "per_trial.csv", lambda tmp: rows.to_csv(tmp, index=False, float_format="%.17g"))
    write_json_atomic(out / "summary.json", {"config": config, "reference": reference, "definitions": DEFINITIONS,
                                             "records": records})
    text = (f"# {title}\n\n" if title else "") + table + ("\n\n" + legend if legend else "") + "\n"
    write_atomic(out / "table.md", text)
    write_json_atomic(out / "config.json", config)
    files = ["per_trial.csv", "summary.json", "table.md", "config.json"]
    svgs, pngs = plot_curves(records, out if plots else None)
    files.append(write_html(svgs, config, out / "report.html", table_parts(records, marks), DEFINITIONS,
                            title=title, legend=legend, suite=suite or []).name)
    return records, table, files + pngs


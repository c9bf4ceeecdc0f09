"""The atlas's statistics: per-configuration outcome of the simulated trials, the divergence call
scored against it, measured over predicted growth, and the atlas frame (definitions:
``docs/convergence.md``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from baselines.convergence import GROWTH_TOL

from .grid import PD_LP_PER_KL

__all__ = ["trial_statistics", "divergence_scores", "growth_by_prediction", "analyse", "PRED_GROWTH_BINS"]

#: Observation definitions (docs/convergence.md): RMS rise that counts as diverging, last-window
#: length of the growth fit, RMS (mm) beyond which the fit stops (large-error, nonlinear regime),
#: shortest post-minimum stretch fitted on its own.
DIVERGE_FACTOR = 10.0
RISE_FACTOR = 1.5
GROWTH_WINDOW = 50
LINEAR_CAP_MM = 10.0
MIN_FIT = 10
#: Upper edges of the predicted-growth bins of :func:`growth_by_prediction` (per-trial factor; the
#: last bin is everything above, including ``inf``: a loop unstable within a trial).
PRED_GROWTH_BINS = (1.0, 1.0 + GROWTH_TOL, 1.01, 1.03, 1.1, 1.3)


def trial_statistics(rms_mm: np.ndarray, terminated: np.ndarray, window: int = GROWTH_WINDOW,
                     cap_mm: float = LINEAR_CAP_MM, min_fit: int = MIN_FIT) -> dict[str, Any]:
    """Per-configuration statistics of a run's per-trial Cartesian RMS (mm); trials numbered from 1.

    * ``best_mm``/``best_trial``: the minimum over the trials that ran to the end.
    * ``first_diverging_trial``: the first terminated trial or the first whose RMS exceeds
      :data:`DIVERGE_FACTOR` x the best of the earlier trials (``None``: neither).
    * ``growth``: ``exp`` of the least-squares slope of ``ln RMS`` vs trial over the growth window:
      the last ``window`` trials before the first terminated trial and before the RMS passes
      ``cap_mm`` after the minimum (large errors: the nonlinear regime), starting after the minimum if
      at least ``min_fit`` trials follow it (else the window may include the approach to the minimum).
    * ``observed_diverges``: a first diverging trial, or ``growth > 1 + GROWTH_TOL`` with the RMS at
      the window's end at least :data:`RISE_FACTOR` x the best.
    """
    rms = np.asarray(rms_mm, dtype=np.float64)
    term = np.asarray(terminated, dtype=bool)
    n = len(rms)
    valid = ~term & np.isfinite(rms)
    t_idx = np.flatnonzero(term)
    k_end = int(t_idx[0]) if len(t_idx) else n
    out: dict[str, Any] = {"trials": n, "rms_first_mm": float(rms[0]), "rms_final_mm": float(rms[-1]),
                           "final_terminated": bool(term[-1]),
                           "first_terminated_trial": int(k_end + 1) if len(t_idx) else None,
                           "n_terminated": int(term.sum())}
    if valid.any():
        kb_all = int(np.flatnonzero(valid)[np.argmin(rms[valid])])
        out["best_mm"], out["best_trial"] = float(rms[kb_all]), kb_all + 1
    else:
        out["best_mm"], out["best_trial"] = math.nan, None
    first_div = None
    run_min = math.inf
    for k in range(n):
        if term[k] or (rms[k] > DIVERGE_FACTOR * run_min):
            first_div = k + 1
            break
        if valid[k]:
            run_min = min(run_min, rms[k])
    out["first_diverging_trial"] = first_div
    growth, start, stop = math.nan, 0, 0
    if k_end >= 2:
        kb = int(np.argmin(rms[:k_end]))
        stop = k_end
        above = np.flatnonzero(rms[kb + 1:k_end] > cap_mm)
        if len(above):
            stop = kb + 1 + int(above[0])
        start = max(stop - window, kb + 1) if stop - (kb + 1) >= min_fit else max(0, stop - window)
        if stop - start >= 3:
            t = np.arange(start, stop)
            growth = float(np.exp(np.polyfit(t, np.log(rms[start:stop]), 1)[0]))
    out["growth"] = growth
    out["growth_window"] = f"{start + 1}-{stop}" if stop - start >= 3 else ""
    out["_window_end"] = stop
    risen = stop >= 1 and valid.any() and rms[stop - 1] >= RISE_FACTOR * out["best_mm"]
    out["observed_diverges"] = bool(first_div is not None or (growth > 1.0 + GROWTH_TOL and risen))
    return out


def divergence_scores(predicted: Any, observed: Any) -> dict[str, Any]:
    """Scores of a divergence call against the simulated outcome, ``"diverges"`` the positive class.

    ``predicted`` and ``observed`` hold ``"diverges"``/``"converges"`` per configuration. Returns the
    counts ``tp``, ``fp`` (false alarms), ``fn`` (missed divergences), ``tn``, and
    ``precision = tp / (tp + fp)`` (the predicted divergences that diverged), ``recall = tp / (tp + fn)``
    (the divergences that were predicted), ``false_alarm_rate = fp / (fp + tn)`` (the converging
    configurations predicted to diverge); ``nan`` where a denominator is 0.

    >>> s = divergence_scores(["diverges", "diverges", "converges"], ["diverges", "converges", "converges"])
    >>> [s[k] for k in ("tp", "fp", "fn", "tn", "precision", "recall", "false_alarm_rate")]
    [1, 1, 0, 1, 0.5, 1.0, 0.5]
    """
    pred = np.asarray(predicted) == "diverges"
    obs = np.asarray(observed) == "diverges"
    if pred.shape != obs.shape:
        raise ValueError(f"predicted and observed differ in length: {pred.shape} and {obs.shape}")
    tp, fp = int(np.sum(pred & obs)), int(np.sum(pred & ~obs))
    fn, tn = int(np.sum(~pred & obs)), int(np.sum(~pred & ~obs))

    def ratio(a: int, b: int) -> float:
        return a / b if b else math.nan

    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn, "precision": ratio(tp, tp + fp), "recall": ratio(tp, tp + fn),
            "false_alarm_rate": ratio(fp, fp + tn)}


def growth_by_prediction(df, edges: tuple[float, ...] = PRED_GROWTH_BINS) -> list[dict[str, Any]]:
    """Measured against predicted growth per trial, binned by the predicted factor ``pred_growth``.

    Every configuration falls in one bin (``(-inf, e0]``, ``(e0, e1]``, ..., ``(e_last, inf)``, and
    ``inf``: unstable within a trial), whatever either verdict. Per bin: ``n`` configurations,
    ``observed_diverging``, ``n_fit`` (with a measured growth factor), the median measured factor and
    the quartiles of ``growth / pred_growth`` (``nan`` for the ``inf`` bin or an empty fit).
    """
    pg = df["pred_growth"].to_numpy(dtype=np.float64)
    g = df["growth"].to_numpy(dtype=np.float64)
    div = (df["observed"] == "diverges").to_numpy()
    bounds = [-math.inf, *edges, math.inf]
    out = []
    for k in range(len(bounds)):
        if k < len(bounds) - 1:
            lo, hi = bounds[k], bounds[k + 1]
            sel = (pg > lo) & (pg <= hi) & np.isfinite(pg)
            label = (f"<= {hi:g}" if lo == -math.inf else f"> {lo:g}" if hi == math.inf else f"{lo:g}-{hi:g}")
        else:
            lo = hi = math.inf
            sel = ~np.isfinite(pg)
            label = "inf (unstable in a trial)"
        fit = sel & np.isfinite(g)
        r = g[fit] / pg[fit] if k < len(bounds) - 1 else np.array([])
        out.append({"pred_growth": label, "low": lo, "high": hi, "n": int(sel.sum()),
                    "observed_diverging": int((sel & div).sum()), "n_fit": int(fit.sum()),
                    "median_growth": float(np.median(g[fit])) if fit.any() else math.nan,
                    "ratio_q25": float(np.quantile(r, 0.25)) if len(r) else math.nan,
                    "ratio_median": float(np.median(r)) if len(r) else math.nan,
                    "ratio_q75": float(np.quantile(r, 0.75)) if len(r) else math.nan})
    return out


def analyse(configs: list[dict[str, Any]], results: dict[int, dict[str, Any]], freqs: dict[int, np.ndarray],
            slice_of: dict[int, int]):
    """``(atlas frame, per-trial frame)`` from the slices' results (pandas)."""
    import pandas as pd

    rows, trial_rows = [], []
    for cid, c in enumerate(configs):
        if cid not in results:
            continue
        r = results[cid]
        st = trial_statistics(r["rms_mm"], r["terminated"])
        row: dict[str, Any] = {"config": cid, **c, "slice": slice_of[cid]}
        pd_ilc = c["learner"] == "pd_ilc"
        row["pd_lp"] = PD_LP_PER_KL * c["kl"] if pd_ilc else math.nan  # pd_ilc's gains (N m/rad, N m s/rad)
        row["pd_ld"] = c["kl"] if pd_ilc else math.nan
        for k in ("trials", "rms_first_mm", "rms_final_mm", "final_terminated", "best_mm", "best_trial",
                  "first_diverging_trial", "first_terminated_trial", "growth", "growth_window"):
            row[k] = st[k]
        end = st["_window_end"]
        f_dom = float(r["dominant_hz"][end - 1]) if end >= 1 else math.nan
        row["dominant_hz"] = f_dom
        row["n_terminated"] = st["n_terminated"]
        row["n_memory_restored"] = int(np.sum(r["memory_restored"]))
        row["ff_saturated_steps"] = int(np.sum(r["ff_saturated_steps"]))
        row["torque_saturated_steps"] = int(np.sum(r["torque_saturated_steps"]))
        row["observed"] = "diverges" if st["observed_diverges"] else "converges"
        row["pred_growth"] = r["pred_growth"]
        row["pred_growth_mean"] = r["pred_growth_mean"]
        row["pred_peak_hz"] = r["pred_peak_hz"]
        row["pred_peak_t_s"] = r["pred_peak_t_s"]
        row["pred_loop_radius"] = r["pred_loop_radius"]
        f = freqs[slice_of[cid]]
        row["pred_growth_at_dominant"] = (float(r["curve"][int(np.argmin(np.abs(f - f_dom)))])
                                          if math.isfinite(f_dom) and math.isfinite(r["pred_growth"]) else math.nan)
        row["predicted"] = "diverges" if r["pred_diverges"] else "converges"
        row["agree"] = row["predicted"] == row["observed"]
        gm = r["pred_growth_mean"]
        row["predicted_mean"] = "diverges" if not (gm <= 1.0 + GROWTH_TOL) else "converges"
        row["agree_mean"] = row["predicted_mean"] == row["observed"]
        # trials the fastest predicted mode needs to grow 100-fold; a run shorter than that cannot show it
        gp = r["pred_growth"]
        row["pred_trials_x100"] = (math.log(100.0) / math.log(gp) if gp > 1.0 + GROWTH_TOL and math.isfinite(gp)
                                   else (0.0 if not math.isfinite(gp) else math.nan))
        row["decidable"] = not (row["pred_trials_x100"] > len(r["rms_mm"]))
        g, gp = row["growth"], row["pred_growth"]
        row["growth_rate_ratio"] = (math.log(g) / math.log(gp) if row["observed"] == row["predicted"] == "diverges"
                                    and math.isfinite(g) and math.isfinite(gp) and g > 1 and gp > 1 else math.nan)
        rows.append(row)
        for k in range(len(r["rms_mm"])):
            trial_rows.append({"config": cid, "trial": k + 1, "rms_mm": float(r["rms_mm"][k]),
                               "terminated": bool(r["terminated"][k]), "memory_restored": bool(r["memory_restored"][k]),
                               "ff_saturated_steps": int(r["ff_saturated_steps"][k]),
                               "dominant_hz": float(r["dominant_hz"][k])})
    return pd.DataFrame(rows), pd.DataFrame(trial_rows)

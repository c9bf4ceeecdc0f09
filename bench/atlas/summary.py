"""The atlas summary (``summary.md``, also printed)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from baselines.convergence import GROWTH_TOL

from .grid import DEFAULTS, KEY_ORDER, SEED, fmt_opt
from .stats import DIVERGE_FACTOR, GROWTH_WINDOW, LINEAR_CAP_MM, RISE_FACTOR, divergence_scores, growth_by_prediction

__all__ = ["summary_markdown"]


def _grid_text(grid: dict[str, Any]) -> str:
    lines = []
    for i, b in enumerate(grid["blocks"]):
        parts = [f"{k} {{{', '.join(fmt_opt(v) if not isinstance(v, (str, bool)) else str(v) for v in b[k])}}}"
                 for k in KEY_ORDER if k in b]
        lines.append(f"- block {i + 1}: " + " x ".join(parts))
    rest = ", ".join(f"{k} {fmt_opt(v) if not isinstance(v, (str, bool)) else v}" for k, v in DEFAULTS.items())
    lines.append(f"- keys a block leaves out: {rest}")
    return "\n".join(lines)


def _frac(a: int, b: int) -> str:
    """``a/b = x %``, or ``a/0 (n/a)``."""
    return f"{a}/{b} = {100.0 * a / b:.1f} %" if b else f"{a}/0 (n/a)"


def _agree_mean_text(df) -> str:
    """Agreement of the trial-averaged verdict with the simulation, ``k/n = x % agree``."""
    return _frac(int(df["agree_mean"].sum()), len(df)) + " agree"


def summary_markdown(df, grid: dict[str, Any], meta: dict[str, Any]) -> str:
    """The atlas summary (also printed)."""
    import pandas as pd

    n = len(df)
    obs_div = int((df["observed"] == "diverges").sum())
    pred_div = int((df["predicted"] == "diverges").sum())
    agree = int(df["agree"].sum())
    lines = [f"# Convergence atlas: {meta['name']}", "",
             f"{n} configurations x {meta['trials']} trials (seed {SEED}, paper-literal limits: no feed-forward "
             f"clip, no stops), {len(meta['slices'])} slices on {meta['workers']} worker(s) ({meta['backend']}); "
             f"wall time **{meta['wall_s']:.0f} s** ("
             + (f"estimated {meta['estimate_s']:.0f} s" if math.isfinite(meta["estimate_s"]) else "no estimate")
             + f"); {meta['date']}.", "",
             "## Grid", "", _grid_text(grid), "",
             "## Outcome", "",
             f"- observed: **{n - obs_div} converge, {obs_div} diverge**; predicted (the estimate): {n - pred_div} "
             f"converge, {pred_div} diverge",
             f"- **agreement of the prediction with the simulation: {agree}/{n} = {100.0 * agree / max(n, 1):.1f} %**"]
    conf = pd.crosstab(df["predicted"], df["observed"]).reindex(index=["converges", "diverges"],
                                                                columns=["converges", "diverges"], fill_value=0)
    lines += ["", "| predicted \\ observed | converges | diverges |", "|---|---:|---:|"]
    for p in conf.index:
        lines.append(f"| {p} | {conf.loc[p, 'converges']} | {conf.loc[p, 'diverges']} |")
    sc = divergence_scores(df["predicted"], df["observed"])
    scm = divergence_scores(df["predicted_mean"], df["observed"])
    lines += ["", f"- **divergence call (positive: diverges): precision {_frac(sc['tp'], sc['tp'] + sc['fp'])}, "
              f"recall {_frac(sc['tp'], sc['tp'] + sc['fn'])}; false alarms {_frac(sc['fp'], sc['fp'] + sc['tn'])} of "
              f"the configurations that converged**",
              f"- with the trial-averaged growth (pred_growth_mean, the frozen points averaged): {_agree_mean_text(df)}; "
              f"precision {_frac(scm['tp'], scm['tp'] + scm['fp'])}, recall {_frac(scm['tp'], scm['tp'] + scm['fn'])}, "
              f"false alarms {_frac(scm['fp'], scm['fp'] + scm['tn'])}",
              "- agreement by learner: " + "; ".join(f"{k} {int(v['sum'])}/{int(v['count'])}" for k, v in
                                                   df.groupby("learner")["agree"].agg(["sum", "count"]).iterrows())]
    slow = df[~df["decidable"]]
    if len(slow):
        lines.append(f"- predicted to need more than the run's {meta['trials']} trials to grow 100-fold: {len(slow)} "
                     f"configurations, of which {int((slow['observed'] == 'diverges').sum())} diverged and "
                     f"{int((slow['observed'] == 'converges').sum())} converged")

    bins = [b for b in growth_by_prediction(df) if b["n"]]
    if bins:
        lines += ["", "Measured over predicted growth per trial, by the predicted factor (all configurations; the "
                  "prediction is a frozen-time, infinite-trial estimate):", "",
                  "| predicted growth | configurations | observed diverging | with a measured growth | "
                  "median measured growth | measured / predicted: median | quartiles |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for b in bins:
            med = "-" if math.isnan(b["median_growth"]) else f"{b['median_growth']:.4f}"
            rat = "-" if math.isnan(b["ratio_median"]) else f"{b['ratio_median']:.4f}"
            qs = "-" if math.isnan(b["ratio_q25"]) else f"{b['ratio_q25']:.4f}-{b['ratio_q75']:.4f}"
            lines.append(f"| {b['pred_growth']} | {b['n']} | {b['observed_diverging']} | {b['n_fit']} | {med} | "
                         f"{rat} | {qs} |")

    def rate_ratio(pred_col: str):
        sel = df[(df["observed"] == "diverges") & (df[pred_col] > 1) & np.isfinite(df[pred_col])
                 & np.isfinite(df["growth"]) & (df["growth"] > 1)]
        return np.log(sel["growth"]) / np.log(sel[pred_col])

    parts = []
    for col, what in (("pred_growth", "the prediction (max over the reference)"),
                      ("pred_growth_mean", "the trial-averaged prediction"),
                      ("pred_growth_at_dominant", "the prediction at the error's dominant frequency")):
        rr = rate_ratio(col)
        if len(rr):
            parts.append(f"| {what} | {len(rr)} | {rr.median():.2f} | {rr.quantile(0.25):.2f}-{rr.quantile(0.75):.2f} | "
                         f"{int((np.abs(rr - 1) <= 0.25).sum())} |")
    if parts:
        lines += ["", "Growth rates of the configurations observed to diverge (with a measured and a predicted factor "
                  "above 1), measured against predicted (rate = ln of the per-trial growth factor):", "",
                  "| against | configurations | median measured/predicted rate | quartiles | within 25 % |",
                  "|---|---:|---:|---:|---:|", *parts]
    tab = df.assign(filt=df["memory_filter_hz"].map(fmt_opt)).pivot_table(
        index="kl", columns=["learner", "filt"], values="observed", aggfunc=lambda s: f"{(s == 'diverges').sum()}/{len(s)}")
    if tab.size:
        lines += ["", "Diverging / total per Kl (columns: learner, memory filter Hz):", "",
                  "| Kl | " + " | ".join(f"{a} {b}" for a, b in tab.columns) + " |",
                  "|---:|" + "---:|" * len(tab.columns)]
        for kl, row in tab.iterrows():
            lines.append(f"| {kl:g} | " + " | ".join(str(v) if isinstance(v, str) else "" for v in row) + " |")
    lines += ["", "## Limit events", "",
              f"- configurations with a terminated trial (non-finite state): {int((df['n_terminated'] > 0).sum())} "
              f"({int(df['n_terminated'].sum())} trials); memory restorations: {int(df['n_memory_restored'].sum())}",
              f"- feed-forward clipped steps: {int(df['ff_saturated_steps'].sum())}; actuator-limited steps: "
              f"{int(df['torque_saturated_steps'].sum())} (no limits under the paper's setting)"]
    dis = df[~df["agree"]]
    if len(dis):
        cols = ["config", "learner", "kl", "dob_cutoff_hz", "memory_filter_hz", "payload_kg", "sensor_noise", "sim_dt",
                "reset_mode", "best_mm", "rms_final_mm", "growth", "pred_growth", "pred_growth_mean", "pred_peak_hz",
                "decidable", "observed", "predicted"]
        shown = dis[cols].head(40).assign(memory_filter_hz=dis["memory_filter_hz"].map(fmt_opt))
        lines += ["", f"## Disagreements ({len(dis)})", "", shown.to_markdown(index=False, floatfmt=".4g")]
        if len(dis) > 40:
            lines.append(f"\n... and {len(dis) - 40} more (atlas.csv, column agree).")
    lines += ["", "## Definitions", "",
              f"- observed *diverges*: a terminated trial, an RMS above {DIVERGE_FACTOR:g}x the best so far (the first "
              f"diverging trial), or a growth above 1 + {GROWTH_TOL:g} per trial that has raised the RMS to "
              f"{RISE_FACTOR:g}x its best; growth: least-squares fit of ln RMS over the last {GROWTH_WINDOW} trials after "
              f"the minimum, before a terminated trial and before the RMS passes {LINEAR_CAP_MM:g} mm",
              f"- predicted *diverges*: the estimated trial-to-trial map of the sampled loop (linearised and frozen at "
              f"points of the reference, for an infinitely long trial) has a growth factor (spectral radius) above "
              f"1 + {GROWTH_TOL:g} at some frequency, or the loop is unstable within a trial "
              "(baselines/convergence.py, docs/convergence.md); an estimate of a time-varying loop, not a bound",
              "- precision: the predicted divergences that diverged; recall: the divergences that were predicted; "
              "false alarms: the configurations that converged but were predicted to diverge"]
    return "\n".join(lines) + "\n"

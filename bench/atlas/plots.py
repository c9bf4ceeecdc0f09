"""The atlas's figures: per-learner heat maps and measured against predicted growth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from baselines.convergence import GROWTH_TOL

from .grid import KEY_ORDER, LEARNERS, fmt_value

__all__ = ["plot_heatmaps", "plot_growth"]


def plot_heatmaps(df, out: Path) -> list[str]:
    """One PNG per learner: Kl (rows) x DOB cutoff (columns) per combination of the other settings
    that varies both; colour ``log10(final / best)``; ``D``/``C`` observed | predicted; red frame:
    disagreement; the numbers: measured / predicted growth per trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    others = [k for k in KEY_ORDER if k not in ("learner", "kl", "dob_cutoff_hz")]
    for learner in [x for x in LEARNERS if x in set(df["learner"])]:
        d = df[df["learner"] == learner]
        panels = []
        for key, g in d.groupby([d[k].map(repr) for k in others], sort=False):
            if g["kl"].nunique() >= 2 and g["dob_cutoff_hz"].nunique() >= 2:
                panels.append(g)
        if not panels:
            continue
        firsts = [g.iloc[0] for g in panels]
        vary = [k for k in others if len({repr(r[k]) for r in firsts}) > 1]
        ncol = min(len(panels), 2)
        nrow = math.ceil(len(panels) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(6.2 * ncol, 4.6 * nrow), squeeze=False, layout="constrained")
        im = None
        for ax, g in zip(axes.ravel(), panels):
            kls = sorted(g["kl"].unique())
            qs = sorted(g["dob_cutoff_hz"].unique())
            val = np.full((len(kls), len(qs)), np.nan)
            for _, row in g.iterrows():
                i, j = kls.index(row["kl"]), qs.index(row["dob_cutoff_hz"])
                ratio = row["rms_final_mm"] / row["best_mm"] if row["best_mm"] > 0 else np.nan
                val[i, j] = np.log10(max(ratio, 1.0)) if np.isfinite(ratio) else 4.0
                obs, pred = row["observed"][0].upper(), row["predicted"][0].upper()
                gm = "-" if not np.isfinite(row["growth"]) else f"{row['growth']:.3f}"
                gp = "inf" if not np.isfinite(row["pred_growth"]) else f"{row['pred_growth']:.3f}"
                ax.text(j, i, f"{obs}|{pred}\n{gm}/{gp}", ha="center", va="center", fontsize=6.5,
                        color="white" if val[i, j] > 2.0 else "black")
                if not row["agree"]:
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="red", lw=2.0))
            im = ax.imshow(val, origin="lower", aspect="auto", cmap="viridis", vmin=0.0, vmax=4.0)
            ax.set_xticks(range(len(qs)), [f"{q:g}" for q in qs])
            ax.set_yticks(range(len(kls)), [f"{k:g}" for k in kls])
            ax.set_xlabel("DOB Q-filter cutoff (Hz)")
            ax.set_ylabel("Kl" if learner == "rlc" else "Kl (Lp = 5 Kl, Ld = Kl)")
            first = g.iloc[0]
            ax.set_title(", ".join(f"{k} {fmt_value(first[k])}" for k in vary) or "all configurations", fontsize=9)
        for ax in axes.ravel()[len(panels):]:
            ax.axis("off")
        fig.suptitle(f"{learner}: log10(final / best RMS); cell: observed|predicted (C converges, D diverges), "
                     "growth per trial measured/predicted; red frame: disagreement", fontsize=9)
        fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, label="log10(final / best)")
        name = f"heatmap_{learner}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)
    return files


def plot_growth(df, out: Path) -> list[str]:
    """Measured vs predicted per-trial growth factor (and vs the prediction at the dominant frequency),
    and measured / predicted against the predicted factor, coloured by the observed outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = df[np.isfinite(df["growth"]) & np.isfinite(df["pred_growth"])]
    if d.empty:
        return []
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    for ax, col, title in ((axes[0], "pred_growth", "predicted growth (max over frequency)"),
                           (axes[1], "pred_growth_at_dominant", "predicted growth at the error's dominant frequency")):
        for learner, marker in zip(LEARNERS, ("o", "s")):
            for agree, colour in ((True, "tab:blue"), (False, "tab:red")):
                s = d[(d["learner"] == learner) & (d["agree"] == agree)]
                if len(s):
                    ax.scatter(s[col], s["growth"], marker=marker, s=16, c=colour, alpha=0.7,
                               label=f"{learner}, {'agree' if agree else 'disagree'}")
        lo = float(min(d["growth"].min(), d[col].min(), 0.5))
        hi = float(max(d["growth"].max(), d[col][np.isfinite(d[col])].max(), 1.2))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.axhline(1.0, color="grey", lw=0.5)
        ax.axvline(1.0, color="grey", lw=0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(title)
        ax.set_ylabel("measured growth per trial (Cartesian RMS)")
        ax.legend(fontsize=7)
    ax = axes[2]
    for learner, marker in zip(LEARNERS, ("o", "s")):
        for outcome, colour in (("converges", "tab:green"), ("diverges", "tab:purple")):
            s = d[(d["learner"] == learner) & (d["observed"] == outcome)]
            if len(s):
                ax.scatter(s["pred_growth"], s["growth"] / s["pred_growth"], marker=marker, s=16, c=colour, alpha=0.7,
                           label=f"{learner}, observed {outcome}")
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.axvline(1.0 + GROWTH_TOL, color="grey", lw=0.5)
    ax.set_xscale("log")
    ax.set_xlabel("predicted growth per trial (the estimate)")
    ax.set_ylabel("measured / predicted growth per trial")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "growth.png", dpi=110)
    plt.close(fig)
    return ["growth.png"]

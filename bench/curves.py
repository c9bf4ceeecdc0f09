"""Trial-by-trial comparison of two methods of a finished run: executed IQM, CI, ratio and executions.

Usage::

    python -m bench.curves results/race sac_hybrid@100Hz rlc_filtered@100Hz [--scenario nominal]

prints, for every trial, each method's executed IQM over seeds with its 95 % CI (the report's
statistics, :func:`dolc_gym.results.report.summarise`), the ratio of the two IQMs and each method's
executions (median over seeds), as a Markdown table; and how many trials are within 5 % of the
reference or better.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["curve_table", "main"]


def curve_table(run: Path, method: str, reference: str, scenario: str | None = None) -> tuple[str, dict[str, int]]:
    """The Markdown table (module docstring) and counts ``{"trials", "within_5pct", "better"}``."""
    import pandas as pd

    from dolc_gym.results.report import _mm, per_trial_frame, summarise

    df = pd.read_csv(Path(run) / "per_trial.csv")
    if scenario is not None:
        df = df[df["scenario"] == scenario]
    recs = {r["method"]: r for r in summarise(per_trial_frame(df[df["method"].isin([method, reference])].to_dict("records")))}
    missing = [m for m in (method, reference) if m not in recs]
    if missing:
        raise SystemExit(f"{run}: no rows of {missing} (methods: {sorted(set(df['method']))})")
    a, b = recs[method], recs[reference]
    n = min(a["n_trials"], b["n_trials"])
    lines = [f"| trial | {method} (mm) | {reference} (mm) | ratio | executions |", "|---:|---:|---:|---:|---:|"]
    within = better = 0
    for k in range(n):
        ra, rb = a["curve"]["iqm"][k], b["curve"]["iqm"][k]
        ratio = ra / rb
        within += ratio <= 1.05
        better += ratio < 1.0
        cell = lambda r: f"{_mm(r['curve']['iqm'][k])} [{_mm(r['curve']['ci_low'][k])}, {_mm(r['curve']['ci_high'][k])}]"  # noqa: E731
        lines.append(f"| {k + 1} | {cell(a)} | {cell(b)} | {ratio:.3f} | "
                     f"{a['executions_curve'][k]:g} / {b['executions_curve'][k]:g} |")
    return "\n".join(lines), {"trials": n, "within_5pct": int(within), "better": int(better)}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (module docstring)."""
    ap = argparse.ArgumentParser(prog="bench.curves", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="a results folder (per_trial.csv)")
    ap.add_argument("method")
    ap.add_argument("reference")
    ap.add_argument("--scenario", default=None)
    args = ap.parse_args(argv)
    table, counts = curve_table(Path(args.run), args.method, args.reference, args.scenario)
    print(table)
    print(f"\n{args.method} vs {args.reference}: executed IQM within 5 % at {counts['within_5pct']} of "
          f"{counts['trials']} trials, better at {counts['better']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

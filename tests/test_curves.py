"""bench.curves: a trial-by-trial comparison of two methods from a run's per_trial.csv, against hand values."""

import pandas as pd

from bench.curves import curve_table


def test_ratio_and_counts_by_hand(tmp_path):
    rows = []
    for seed in range(3):
        for t, (a, b) in enumerate([(2.0e-3, 2.0e-3), (1.02e-3, 1.0e-3), (0.6e-3, 0.5e-3)], start=1):
            rows.append({"method": "h", "scenario": "nominal", "seed": seed, "trial": t, "cartesian_rms_m": a,
                         "executions": 2 * t})
            rows.append({"method": "base", "scenario": "nominal", "seed": seed, "trial": t, "cartesian_rms_m": b,
                         "executions": t})
    pd.DataFrame(rows).to_csv(tmp_path / "per_trial.csv", index=False)
    table, counts = curve_table(tmp_path, "h", "base")
    assert counts == {"trials": 3, "within_5pct": 2, "better": 0}  # ratios 1.0, 1.02, 1.2
    lines = table.splitlines()
    assert lines[3].split("|")[4].strip() == "1.020" and lines[4].split("|")[5].strip() == "6 / 3"

"""The restructuring of the open benchmark (issue 20) and the task suite (issue 21) changed no number: a small grid's ``per_trial.csv``
equals the one main wrote before it (``tests/data/per_trial_before_restructuring.*``, commit 2b36dbe).

Byte for byte on the kind of CPU that wrote the file; elsewhere to 1e-12 relative (NumPy's SIMD
transcendentals may differ in the last bit between instruction sets). Rows recomputed on purpose
later (:data:`RENUMBERED`) are held to 1e-12.
"""

import json
import shlex
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from bench.cli import main as bench_main

DATA = Path(__file__).parent / "data"


def _isa() -> str:
    try:
        flags = Path("/proc/cpuinfo").read_text().split("flags", 1)[1].split("\n", 1)[0].split()
    except (OSError, IndexError):
        return "unknown"
    return "avx512f" if "avx512f" in flags else "avx2" if "avx2" in flags else "other"


#: Rows recomputed on purpose since: norm-optimal ILC one arm at a time (issue 25 item 7), ~1e-15 relative
#: in its batched rows before; now every arm's numbers are those of the arm alone.
RENUMBERED = ("ilc_norm_opt@",)


def test_per_trial_csv_is_unchanged_by_the_restructuring(tmp_path):
    meta = json.loads((DATA / "per_trial_before_restructuring.json").read_text())
    argv = shlex.split(meta["command"])[1:] + ["--results-dir", str(tmp_path), "--name", "g"]
    assert bench_main(argv) == 0
    a = pd.read_csv(tmp_path / "g" / "per_trial.csv", dtype=str)
    b = pd.read_csv(DATA / "per_trial_before_restructuring.csv", dtype=str)
    # the task suite (issue 21) added one column, the task: the paper's circle in every row of this grid
    assert (a.pop("task") == "circle").all()
    assert list(a.columns) == list(b.columns) and a[["method", "scenario", "seed", "trial"]].equals(
        b[["method", "scenario", "seed", "trial"]])
    same = ~a["method"].str.startswith(RENUMBERED)
    num = [c for c in a.columns if pd.to_numeric(b[c], errors="coerce").notna().all() and c not in ("seed", "trial")]
    if _isa() == meta["isa"] and sys.platform == "linux":
        assert a[same].equals(b[same])  # the text of every number, byte for byte
    else:
        assert a.loc[same, [c for c in a.columns if c not in num]].equals(b.loc[same, [c for c in a.columns
                                                                                          if c not in num]])
        np.testing.assert_allclose(a.loc[same, num].to_numpy(float), b.loc[same, num].to_numpy(float), rtol=1e-12)
    np.testing.assert_allclose(a.loc[~same, num].to_numpy(float), b.loc[~same, num].to_numpy(float), rtol=1e-12,
                               atol=0)

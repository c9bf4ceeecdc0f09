"""The restructuring of the open benchmark (issue 20) changed no number: a small grid's ``per_trial.csv``
equals the one main wrote before it (``tests/data/per_trial_before_restructuring.*``, commit 2b36dbe).

Byte for byte on the kind of CPU that wrote the file; elsewhere to 1e-12 relative (NumPy's SIMD
transcendentals may differ in the last bit between instruction sets).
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


def test_per_trial_csv_is_unchanged_by_the_restructuring(tmp_path):
    meta = json.loads((DATA / "per_trial_before_restructuring.json").read_text())
    argv = shlex.split(meta["command"])[1:] + ["--results-dir", str(tmp_path), "--name", "g"]
    assert bench_main(argv) == 0
    got, want = tmp_path / "g" / "per_trial.csv", DATA / "per_trial_before_restructuring.csv"
    if _isa() == meta["isa"] and sys.platform == "linux":
        assert got.read_bytes() == want.read_bytes()
        return
    a, b = pd.read_csv(got), pd.read_csv(want)
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    num = a.select_dtypes("number").columns
    assert (a.drop(columns=num) == b.drop(columns=num)).all().all()
    np.testing.assert_allclose(a[num].to_numpy(float), b[num].to_numpy(float), rtol=1e-12, atol=1e-18)

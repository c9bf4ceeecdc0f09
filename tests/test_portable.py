"""The same bits on every CPU: the CPU in the provenance, and a benchmark grid compiled for the host and for a
generic target (``NUMBA_CPU_NAME=generic``: no AVX, no FMA) that writes a byte-identical ``per_trial.csv``."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from dolc_gym.results import provenance as prov_mod
from dolc_gym.results.provenance import CPU_FEATURES, cpu, provenance
from dolc_gym.results.report_html import _provenance_html

ROOT = Path(__file__).resolve().parents[1]
#: Environment variables that pick numba's compile target; removed for the host's run.
_TARGET_ENV = ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _TARGET_ENV}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    return {**env, **extra}


def _cpu_in_subprocess(**extra: str) -> dict:
    code = "import json; from dolc_gym.results.provenance import provenance; print(json.dumps(provenance()['cpu']))"
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=_env(**extra), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_provenance_records_the_cpu():
    """One ``cpu`` key: model, LLVM name, numba's target, the enabled features among the listed ones, sorted."""
    p = provenance()
    info = p["cpu"]
    assert set(info) == {"model", "llvm_name", "target", "features"}
    assert {"versions", "git", "platform", "machine", "cpus", "time"} <= set(p)
    assert isinstance(info["llvm_name"], str) and info["llvm_name"]
    assert info["model"] is None or (isinstance(info["model"], str) and info["model"])
    assert isinstance(info["features"], list) and set(info["features"]) <= set(CPU_FEATURES)
    assert info["features"] == sorted(info["features"])
    json.dumps(p)  # written as JSON as it is
    from numba.core import config

    target = config.CPU_NAME or info["llvm_name"]
    assert info["target"] == (f"{target} {config.CPU_FEATURES}" if config.CPU_FEATURES else target)


def test_target_follows_numba_cpu_name():
    """``NUMBA_CPU_NAME=generic`` shows as the target; the host's LLVM name stays the host's."""
    host = _cpu_in_subprocess()
    generic = _cpu_in_subprocess(NUMBA_CPU_NAME="generic")
    assert host["target"] == host["llvm_name"] != "generic"
    assert generic["target"] == "generic" and generic["llvm_name"] == host["llvm_name"]
    assert generic["features"] == host["features"] and generic["model"] == host["model"]


def test_cpu_never_raises(monkeypatch):
    """Whatever fails to answer gives ``None``, not an exception."""
    import llvmlite.binding as llvm

    def boom(*_a, **_k):
        raise RuntimeError("no CPU here")

    monkeypatch.setattr(llvm, "get_host_cpu_name", boom)
    monkeypatch.setattr(llvm, "get_host_cpu_features", boom)
    monkeypatch.setattr(prov_mod, "_cpu_model", boom)
    monkeypatch.setattr(prov_mod, "_numba_target", boom)
    assert cpu() == {"model": None, "llvm_name": None, "target": None, "features": None}
    assert provenance()["cpu"]["llvm_name"] is None


def test_cpu_row_of_the_report_is_one_line():
    """report.html shows the CPU as one plain row (and copes with unknown values)."""
    prov = {"git": {"commit": "abc", "dirty": False}, "platform": "Linux-test", "cpus": 2,
            "cpu": {"model": "AMD EPYC", "llvm_name": "znver3", "target": "generic",
                    "features": ["avx", "avx2", "fma", "sse4.2"]}}
    page = _provenance_html(prov)
    assert "<tr><th>cpu</th><td>AMD EPYC (LLVM znver3); numba target generic; avx avx2 fma sse4.2</td></tr>" in page
    assert page.count("<th>cpu</th>") == 1 and "llvm_name" not in page
    none = _provenance_html({**prov, "cpu": {"model": None, "llvm_name": None, "target": None, "features": None}})
    assert "<th>cpu</th><td>unknown (LLVM unknown); numba target unknown; -</td>" in none


def _differences(a: Path, b: Path) -> str:
    """Which columns of two ``per_trial.csv`` differ, in how many rows and by how much at most."""
    da, db = pd.read_csv(a), pd.read_csv(b)
    if list(da.columns) != list(db.columns) or da.shape != db.shape:
        return f"different shapes/columns: {da.shape} {list(da.columns)} vs {db.shape} {list(db.columns)}"
    lines = []
    for col in da.columns:
        x, y = da[col], db[col]
        differ = x.astype(str) != y.astype(str)
        if not differ.any():
            continue
        if pd.api.types.is_numeric_dtype(x) and pd.api.types.is_numeric_dtype(y):
            d = (x - y).abs()
            rel = (d / y.abs().where(y != 0)).max()
            lines.append(f"{col}: {int(differ.sum())} rows, max |diff| {d.max():.3g}, max rel {rel:.3g}")
        else:
            lines.append(f"{col}: {int(differ.sum())} rows, e.g. {x[differ].iloc[0]!r} vs {y[differ].iloc[0]!r}")
    return "; ".join(lines) or "same values, different bytes (formatting)"


def test_same_bits_on_a_generic_cpu(tmp_path):
    """A small grid (two methods, nominal and sensor noise) run twice in fresh processes, each with its own
    empty numba cache: kernels compiled for the host CPU (AVX2/FMA where it has them) and for
    ``NUMBA_CPU_NAME=generic``; ``per_trial.csv`` is byte-identical and the provenance shows both targets.

    Each run compiles the kernels it needs cold: about a minute on the 2-core machine, both side by side."""
    args = ["--methods", "rlc,ilc_pd_q", "--scenarios", "nominal,sensor_noise", "--seeds", "2", "--trials", "3",
            "--workers", "1", "--quiet", "--no-plots", "--results-dir", str(tmp_path)]
    runs = {"host": {}, "generic": {"NUMBA_CPU_NAME": "generic"}}
    procs = {}
    t0 = time.monotonic()
    for name, extra in runs.items():
        cache = tmp_path / f"numba_cache_{name}"
        cache.mkdir()
        err = open(tmp_path / f"{name}.stderr", "w")
        procs[name] = (subprocess.Popen([sys.executable, "-m", "bench", *args, "--name", name], cwd=ROOT,
                                        env=_env(NUMBA_CACHE_DIR=str(cache), **extra),
                                        stdout=subprocess.DEVNULL, stderr=err), err)
    try:
        for name, (proc, err) in procs.items():
            rc = proc.wait(timeout=max(1.0, 1800 - (time.monotonic() - t0)))
            err.close()
            assert rc == 0, f"{name} run failed:\n{(tmp_path / f'{name}.stderr').read_text()[-3000:]}"
    finally:
        for proc, err in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            err.close()
    targets = {name: json.loads((tmp_path / name / "config.json").read_text())["provenance"]["cpu"]["target"]
               for name in runs}
    assert targets["generic"] == "generic" and targets["host"] not in (None, "generic"), targets
    for name in runs:  # each compiled into its own cache
        assert any((tmp_path / f"numba_cache_{name}").rglob("*.nbi")), name
    a, b = tmp_path / "host" / "per_trial.csv", tmp_path / "generic" / "per_trial.csv"
    assert len(pd.read_csv(a)) == 2 * 2 * 2 * 3
    assert a.read_bytes() == b.read_bytes(), f"host ({targets['host']}) vs generic: {_differences(a, b)}"

"""The dolc-bench command end to end: artifacts, worker independence, errors, resume."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.cli import main

TINY = ["--methods", "fb_dob,rlc", "--scenarios", "nominal,payload", "--seeds", "1", "--trials", "2",
        "--frame-skip", "10", "--quiet", "--no-plots"]


def run(tmp_path, *extra, name="run"):
    """Invoke the CLI in-process; returns the results folder."""
    assert main([*TINY, "--results-dir", str(tmp_path), "--name", name, *extra]) == 0
    return tmp_path / name


def test_cli_end_to_end_writes_every_artifact(tmp_path, capsys):
    """A tiny run writes table, CSV (one row per method/scenario/seed/trial), JSON and plots."""
    out = run(tmp_path, "--workers", "1", name="full")
    printed = capsys.readouterr().out
    table = (out / "table.md").read_text()
    assert table.split("\n\n")[0] in printed
    assert table.count("| fb_dob |") == 2 and table.count("| rlc |") == 2 and "RMS@2" in table
    rows = list(csv.DictReader(open(out / "per_trial.csv")))
    assert len(rows) == 2 * 2 * 1 * 2
    assert {"method", "scenario", "seed", "trial", "cartesian_rms_m", "torque_rms_nm_2", "diverged"} <= set(rows[0])
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["records"]) == 4 and summary["records"][0]["n_trials"] == 2
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["seeds"] == [0] and "numpy" in cfg["versions"] and "git_commit" in cfg
    assert main([*TINY[:-1], "--results-dir", str(tmp_path), "--name", "plots"]) == 0
    for png in ("learning_curves_nominal.png", "learning_curves_payload.png", "final_rms.png"):
        assert (tmp_path / "plots" / png).read_bytes()[:4] == b"\x89PNG"


def test_worker_count_does_not_change_results(tmp_path):
    """One worker and two worker processes give identical per-trial results."""
    a = run(tmp_path, "--workers", "1", name="w1")
    b = run(tmp_path, "--workers", "2", name="w2")
    assert (a / "per_trial.csv").read_text() == (b / "per_trial.csv").read_text()
    assert (a / "table.md").read_text() == (b / "table.md").read_text()


@pytest.mark.parametrize("args, valid", [(["--methods", "rlc,magic"], "ilc_norm_opt"),
                                         (["--scenarios", "nominal,wind"], "sensor_noise")])
def test_unknown_names_list_the_valid_ones(tmp_path, capsys, args, valid):
    """Unknown methods or scenarios stop the command with the list of valid names."""
    with pytest.raises(SystemExit) as exc:
        main([*args, "--results-dir", str(tmp_path)])
    assert exc.value.code == 2
    assert valid in capsys.readouterr().err


def test_existing_results_are_not_overwritten_unless_asked(tmp_path, capsys):
    """A second run into the same folder refuses; --overwrite replaces it; --resume with other settings refuses."""
    out = run(tmp_path, "--workers", "1", name="x")
    stamp = (out / "table.md").stat().st_mtime_ns
    with pytest.raises(SystemExit):
        run(tmp_path, "--workers", "1", name="x")
    assert "already exists" in capsys.readouterr().err
    assert (out / "table.md").stat().st_mtime_ns == stamp
    with pytest.raises(SystemExit):
        main([*TINY, "--trials", "3", "--results-dir", str(tmp_path), "--name", "x", "--resume"])
    assert "different" in capsys.readouterr().err
    run(tmp_path, "--workers", "1", "--overwrite", name="x")


def test_killed_run_resumes_to_the_same_tables(tmp_path):
    """A run killed (SIGKILL) after its first finished unit, then resumed, equals an uninterrupted run."""
    ref = run(tmp_path, "--workers", "1", name="ref")
    cmd = [sys.executable, "-m", "bench", *TINY, "--trials", "4", "--results-dir", str(tmp_path), "--name", "killed",
           "--workers", "1"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    units = tmp_path / "killed" / "units"
    t0 = time.time()
    while time.time() - t0 < 120 and not (units.exists() and list(units.glob("*.json"))):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = list(units.glob("*.json"))
    assert 1 <= len(done) < 4, "the kill should land between units"
    # the uninterrupted reference with 4 trials
    ref4 = run(tmp_path, "--workers", "1", "--trials", "4", name="ref4")
    assert main([*TINY, "--trials", "4", "--results-dir", str(tmp_path), "--name", "killed", "--workers", "1",
                 "--resume"]) == 0
    assert (tmp_path / "killed" / "table.md").read_text() == (ref4 / "table.md").read_text()
    assert (tmp_path / "killed" / "per_trial.csv").read_text() == (ref4 / "per_trial.csv").read_text()
    assert ref.exists()

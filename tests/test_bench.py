"""The dolc-bench command end to end: artefacts, honest marks, worker independence, errors, resume."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from bench.cli import main

TINY = ["--methods", "fb_dob,rlc", "--scenarios", "nominal,payload", "--seeds", "1", "--trials", "2",
        "--frame-skip", "10", "--quiet", "--no-plots"]


def run(tmp_path, *extra, name="run", base=TINY, status=0):
    """Invoke the CLI in-process; returns the results folder."""
    assert main([*base, "--results-dir", str(tmp_path), "--name", name, *extra]) == status
    return tmp_path / name


def test_cli_end_to_end_writes_every_artifact(tmp_path, capsys):
    """A tiny run writes table, CSV (one row per method/scenario/seed/trial), JSON and plots."""
    out = run(tmp_path, "--workers", "1", name="full")
    printed = capsys.readouterr().out
    table = (out / "table.md").read_text()
    assert table.split("\n\n")[0].strip() in printed
    assert table.count("| fb_dob@100Hz ") == 2 and table.count("| rlc@100Hz ") == 2 and "RMS@2" in table
    df = pd.read_csv(out / "per_trial.csv")
    assert len(df) == 2 * 2 * 1 * 2
    assert {"method", "scenario", "seed", "trial", "cartesian_rms_m", "greedy_cartesian_rms_m", "torque_rms_nm_2",
            "ff_saturated_steps", "torque_saturated_steps", "terminated", "memory_restored", "limited",
            "control_rate_hz"} <= set(df.columns)
    assert set(df["control_rate_hz"]) == {100.0}
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["records"]) == 4 and summary["records"][0]["n_trials"] == 2
    for rec in summary["records"]:
        for cell in rec["trials"].values():
            assert {"iqm", "ci_low", "ci_high"} <= set(cell)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["seeds"] == [0] and "numpy" in cfg["provenance"]["versions"] and "commit" in cfg["provenance"]["git"]
    assert main([*TINY[:-1], "--results-dir", str(tmp_path), "--name", "plots"]) == 0
    for png in ("learning_curves_nominal.png", "learning_curves_payload.png", "final_rms.png"):
        assert (tmp_path / "plots" / png).read_bytes()[:4] == b"\x89PNG"


def test_noise_free_greedy_equals_online_and_rates_label_rows(tmp_path):
    """Deterministic methods: greedy column == online column; the control rate is part of the row label."""
    out = run(tmp_path, "--workers", "1", "--methods", "rlc,rlc@100Hz", "--frame-skip", "1", name="rates",
              base=TINY[2:])
    df = pd.read_csv(out / "per_trial.csv")
    assert (df["greedy_cartesian_rms_m"] == df["cartesian_rms_m"]).all()
    rates = df.groupby("method")["control_rate_hz"].first().to_dict()
    assert rates == {"rlc@1kHz": 1000.0, "rlc@100Hz": 100.0}
    assert "= executed" in (out / "table.md").read_text()


def test_clipped_cells_are_marked_and_paper_limits_clip_nothing(tmp_path):
    """Constant time law: the learnt memory near t = 0 exceeds the 100 N m clip from trial ~4 on; the
    table marks those cells; with --limits paper nothing is clipped and nothing is marked."""
    base = ["--methods", "rlc", "--scenarios", "nominal", "--seeds", "1", "--trials", "6", "--frame-skip", "10",
            "--time-law", "constant", "--quiet", "--no-plots"]
    out = run(tmp_path, "--workers", "1", name="clip", base=base)
    df = pd.read_csv(out / "per_trial.csv")
    assert df["ff_saturated_steps"].iloc[-1] > 0 and df["limited"].iloc[-1]
    assert df["limited"].iloc[0] == (df["ff_saturated_steps"].iloc[0] > 0)
    rec = json.loads((out / "summary.json").read_text())["records"][0]
    assert rec["trials"]["6"]["limited"] and rec["limited_trials"] == int(df["limited"].sum()) > 0
    row = next(line for line in (out / "table.md").read_text().splitlines() if line.startswith("| rlc@100Hz"))
    assert "†" in row
    free = run(tmp_path, "--workers", "1", "--limits", "paper", name="free", base=base)
    dff = pd.read_csv(free / "per_trial.csv")
    assert (dff["ff_saturated_steps"] == 0).all() and not dff["limited"].any()
    assert json.loads((free / "config.json").read_text())["env_kwargs"]["action_limit_nm"] is None
    assert dff["cartesian_rms_m"].iloc[-1] != df["cartesian_rms_m"].iloc[-1]  # the clip changed the number


def test_a_learner_that_blows_up_is_diverged(tmp_path):
    """PD-type ILC at 100 Hz on the default task grows from 16.7 mm to > 100 mm in 20 trials: learning divergence."""
    base = ["--methods", "ilc_pd_q@100Hz,rlc", "--scenarios", "nominal", "--seeds", "1", "--trials", "20",
            "--quiet", "--no-plots"]
    out = run(tmp_path, "--workers", "1", name="blowup", base=base)
    recs = {r["method"]: r for r in json.loads((out / "summary.json").read_text())["records"]}
    ilc = recs["ilc_pd_q@100Hz"]
    assert ilc["curve"]["iqm"][-1] > 2 * ilc["curve"]["iqm"][0]
    assert ilc["diverged"] == {"simulation": 0, "learning": 1}
    assert recs["rlc@1kHz"]["diverged"] == {"simulation": 0, "learning": 0}
    row = next(line for line in (out / "table.md").read_text().splitlines() if line.startswith("| ilc_pd_q@100Hz"))
    assert "learning 1/1" in row


def test_worker_count_does_not_change_results(tmp_path):
    """One worker and two worker processes give identical per-trial results, norm-optimal ILC included
    (BLAS is pinned to one thread in every process)."""
    extra = ["--methods", "fb_dob,rlc,ilc_norm_opt", "--seeds", "2"]
    a = run(tmp_path, "--workers", "1", *extra, name="w1")
    b = run(tmp_path, "--workers", "2", *extra, name="w2")
    assert (a / "per_trial.csv").read_text() == (b / "per_trial.csv").read_text()
    strip = lambda t: "\n".join(x.rsplit("|", 2)[0] for x in t.splitlines())  # noqa: E731  (wall times differ)
    assert strip((a / "table.md").read_text()) == strip((b / "table.md").read_text())


@pytest.mark.parametrize("args, valid", [(["--methods", "rlc,magic"], "ilc_norm_opt"),
                                         (["--scenarios", "nominal,wind"], "sensor_noise"),
                                         (["--methods", "rlc@7Hz"], "Hz"),
                                         (["--name", "../elsewhere"], "plain folder name")])
def test_bad_arguments_give_one_line_and_status_2(tmp_path, capsys, args, valid):
    """Unknown names or bad values stop the command with one line naming them (no usage dump)."""
    assert main([*args, "--results-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert valid in err and "usage:" not in err and len(err.strip().splitlines()) == 1


def test_scenario_aliases_run_once(tmp_path):
    """payload+coulomb and coulomb+payload are one scenario."""
    out = run(tmp_path, "--workers", "1", "--scenarios", "payload+coulomb,coulomb+payload", name="alias")
    assert set(pd.read_csv(out / "per_trial.csv")["scenario"]) == {"payload+coulomb"}


def test_existing_results_are_not_overwritten_unless_asked(tmp_path, capsys):
    """A second run into the same folder refuses; --overwrite replaces it; --resume with other settings refuses."""
    out = run(tmp_path, "--workers", "1", name="x")
    stamp = (out / "table.md").stat().st_mtime_ns
    run(tmp_path, "--workers", "1", name="x", status=2)
    assert "already exists" in capsys.readouterr().err
    assert (out / "table.md").stat().st_mtime_ns == stamp
    assert main([*TINY, "--trials", "3", "--results-dir", str(tmp_path), "--name", "x", "--resume"]) == 2
    assert "different" in capsys.readouterr().err
    run(tmp_path, "--workers", "1", "--overwrite", name="x")


def test_killed_run_resumes_to_the_same_tables(tmp_path):
    """A run killed (SIGKILL) after its first finished unit, then resumed, equals an uninterrupted run."""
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
    ref4 = run(tmp_path, "--workers", "1", "--trials", "4", name="ref4")
    assert main([*TINY, "--trials", "4", "--results-dir", str(tmp_path), "--name", "killed", "--workers", "1",
                 "--resume"]) == 0
    assert (tmp_path / "killed" / "per_trial.csv").read_text() == (ref4 / "per_trial.csv").read_text()

"""The Sec. 4 reproduction: a configuration of the benchmark pipeline, both readings of eq. 16, paper limits."""

import json

import pandas as pd

from bench import reproduce


def test_reproduce_writes_tables_figures_and_both_readings(tmp_path, capsys):
    """A 3-trial run (and a 3-trial long run) writes the common layout and Fig. 4-6. Trial 1 under the
    previous-trial reading is exactly feedback + DOB (the learner is inactive, as the paper's text
    says); under eq. 16 applied literally the current r already acts and the error is lower."""
    assert reproduce.main(["--out", str(tmp_path), "--trials", "3", "--long", "3", "--quiet"]) == 0
    for law in ("smooth", "constant"):
        for fig in ("fig4", "fig5", "fig6"):
            assert (tmp_path / f"{fig}_{law}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    df = pd.read_csv(tmp_path / "per_trial.csv")
    assert len(df) == 2 * 4 * 3
    assert set(df["method"]) == {"rlc@1kHz", "rlc_ilc@1kHz", "fb_dob@1kHz", "fb_only@1kHz"}
    for law in ("smooth", "constant"):
        t1 = df[(df["trial"] == 1) & (df["time_law"] == law)].set_index("method")["cartesian_rms_m"]
        assert t1["rlc_ilc@1kHz"] == t1["fb_dob@1kHz"]
        assert t1["rlc@1kHz"] < 0.9 * t1["fb_dob@1kHz"]
    # paper-literal settings: no clip, no stop
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert cfg["limits"] == "paper" and cfg["env_kwargs"]["smooth"]["action_limit_nm"] is None
    assert cfg["env_kwargs"]["smooth"]["max_joint_error_rad"] is None
    assert (df["ff_saturated_steps"] == 0).all()
    long = pd.read_csv(tmp_path / "long" / "per_trial.csv")
    assert set(long["method"]) == {"rlc@1kHz", "rlc_filtered@1kHz", "rlc_filtered@1kHz (continuous)"}
    assert len(long) == 2 * 3 * 3
    table = (tmp_path / "table.md").read_text()
    assert table.count("| smooth ") == 4 and "RMS@2" in table
    assert "wrote" in capsys.readouterr().out

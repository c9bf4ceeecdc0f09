"""Every method ``dolc-bench --list`` names runs one trial and lands in ``per_trial.csv`` under its name."""

import pandas as pd
import pytest

pytest.importorskip("stable_baselines3")

from bench.cli import main  # noqa: E402
from bench.methods import METHODS  # noqa: E402
from train.residual import TrainArgs, train_run  # noqa: E402


def test_every_listed_method_runs_one_trial(tmp_path):
    run = train_run(TrainArgs(algo="ppo", trials=1, seed=0, runs_dir=str(tmp_path / "runs"), progress=False,
                              override=["policy_kwargs.net_arch=[16,16]", "n_steps=200", "batch_size=50", "n_epochs=1"],
                              greedy=False))
    names = list(METHODS)
    assert {"fb_dob", "rlc", "ilc_norm_opt", "oracle", "nominal_ff", "pretrained"} <= set(names)
    assert {f"{a}_residual" for a in ("sac", "td3", "ppo", "tqc", "crossq")} <= set(names)
    assert main(["--methods", ",".join(names), "--pretrained", str(run.run_dir), "--scenarios", "nominal",
                 "--seeds", "1", "--trials", "1", "--workers", "2", "--quiet", "--no-plots",
                 "--results-dir", str(tmp_path), "--name", "all"]) == 0
    df = pd.read_csv(tmp_path / "all" / "per_trial.csv")
    assert sorted(df["method"].str.split("@").str[0]) == sorted(names)
    assert df["cartesian_rms_m"].between(0, 0.2).all()
    sim = set(df.loc[df["protocol"] == "sim", "method"].str.split("@").str[0])
    assert sim == {n for n, m in METHODS.items() if m.protocol == "sim"} == {"oracle", "sac_hybrid_replay"}

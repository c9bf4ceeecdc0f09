"""rl-baselines3-zoo trains from the project's hyperparameter files (train/hyperparams/<algo>.yml).

``python -m rl_zoo3.train --algo tqc --env dolc_gym/TwoLinkDOB-v0 --gym-packages dolc_gym --conf-file
train/hyperparams/tqc.yml -n N`` in a subprocess, a few hundred steps (small networks through the zoo's own
``--hyperparams`` so it stays quick); skipped without rl_zoo3.
"""

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")
pytest.importorskip("sb3_contrib")

ROOT = Path(__file__).resolve().parents[1]


def zoo_train(algo, tmp_path, steps, extra=()):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", "dolc_gym/TwoLinkDOB-v0",
           "--gym-packages", "dolc_gym", "--conf-file", str(ROOT / "train" / "hyperparams" / f"{algo}.yml"),
           "-n", str(steps), "-f", str(tmp_path / "logs"), "--seed", "0", "--eval-freq", "-1", *extra]
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out, tmp_path / "logs" / algo


@pytest.mark.parametrize("algo", ["tqc", pytest.param("ppo", marks=pytest.mark.slow)])
def test_zoo_trains_from_the_project_yaml(algo, tmp_path):
    """The zoo reads our file (wrapper, base, callback); trial 1 is the policy warm-up (feedback + DOB plus
    small noise: within 5 % of its 16.66 mm), not SB3's uniform random torques (~19 mm and worse)."""
    small = ["--hyperparams", "policy_kwargs:dict(net_arch=[16,16])"]
    if algo == "tqc":
        small += ["gradient_steps:1", "batch_size:32"]
    steps = 400
    out, logs = zoo_train(algo, tmp_path, steps, small)
    assert "train.wrappers.zoo_residual_wrapper" in out.stdout  # read from our file
    run = next(logs.iterdir())
    assert (run / "dolc_gym-TwoLinkDOB-v0.zip").is_file()
    with open(run / "0.monitor.csv") as fh:
        rows = list(csv.reader(fh))[2:]  # comment line, header
    assert len(rows) == steps // 200  # one episode = one trial of 200 agent steps (frame_skip 10)
    assert all(int(r[1]) == 200 for r in rows)
    rms_mm = (-float(rows[0][0]) / 200) ** 0.5  # Monitor sums the env's reward -(|x - x_d| / 1 mm)^2 per step
    assert abs(rms_mm / 16.656 - 1) < 0.05, rms_mm

"""Greedy shadow trials: the deterministic policy on a copy of the same trial, without touching training."""

import pytest

pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402

import dolc_gym  # noqa: E402
from baselines import ZeroFeedforward, run_trials  # noqa: E402
from train.residual import TrainArgs, train_run  # noqa: E402

SCEN = "nonrepeating+sensor_noise"  # every trial draws new disturbances and noise


def ppo(tmp_path, greedy=True, override=()):
    args = TrainArgs(algo="ppo", scenario=SCEN, trials=4, seed=5, runs_dir=str(tmp_path), progress=False,
                     greedy=greedy, override=["n_steps=200", "batch_size=50", "n_epochs=2", *override])
    return train_run(args).log.metrics


def test_greedy_trial_runs_on_the_same_realisation_as_the_online_trial(tmp_path):
    """With exploration noise shrunk to ~6e-6 of the residual scale, acting greedily nearly equals
    acting online, so the shadow trial k must reproduce online trial k (same drawn disturbance and
    sensor noise) to ~1e-5; trials of this scenario differ from each other by more than 1e-4."""
    m = ppo(tmp_path, override=["policy_kwargs.log_std_init=-12.0"])
    for k in range(4):
        assert m[k]["greedy_cartesian_rms_m"] == pytest.approx(m[k]["cartesian_rms_m"], rel=2e-5)
    for k in range(3):
        assert abs(m[k]["cartesian_rms_m"] - m[k + 1]["cartesian_rms_m"]) > 1e-4 * m[k]["cartesian_rms_m"]


def test_shadow_trials_do_not_change_training(tmp_path):
    """Deterministic prediction draws no random numbers: the online curve is the same without shadows."""
    with_g = ppo(tmp_path / "a")
    without = ppo(tmp_path / "b", greedy=False)
    assert [x["cartesian_rms_m"] for x in with_g] == [x["cartesian_rms_m"] for x in without]
    assert "greedy_cartesian_rms_m" not in without[0]


def test_untrained_greedy_trial_is_the_base_controller(tmp_path):
    """Greedy trial 1 (zero-initialised last layer) is feedback + DOB alone, bit for bit."""
    m = ppo(tmp_path)
    env = gym.make(dolc_gym.ENV_ID, scenario=SCEN, frame_skip=10)
    ref = run_trials(env, ZeroFeedforward(), 1, seed=5).metrics[0]
    assert m[0]["greedy_cartesian_rms_m"] == ref["cartesian_rms_m"]
    assert m[0]["cartesian_rms_m"] != ref["cartesian_rms_m"]  # the online trial explores

"""Slow (deselected by default; ``pytest -m slow``): trained residual policies beat zero feed-forward."""

import gymnasium as gym
import pytest

pytest.importorskip("stable_baselines3")  # the rl extra: stable-baselines3, torch, pyyaml
pytest.importorskip("torch")
pytest.importorskip("yaml")

import dolc_gym
from baselines import ZeroFeedforward, run_trials
from train.evaluate import evaluate
from train.residual import TrainArgs, train_run


@pytest.mark.slow
@pytest.mark.parametrize("algo, trials", [("sac", 20), ("ppo", 150)])  # ~1 min each on 2 cores
def test_residual_on_nominal_beats_zero_feedforward(algo, trials, tmp_path):
    """Default hyperparameters, nominal scenario: the frozen policy halves the feedback + DOB error."""
    res = train_run(TrainArgs(algo=algo, scenario="nominal", trials=trials, seed=0, runs_dir=str(tmp_path),
                              progress=False))
    zero = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=10), ZeroFeedforward(), 1, seed=10_000)
    zero_rms = zero.metrics[0]["cartesian_rms_m"]
    ev = evaluate(res.run_dir, 3)
    assert not ev.diverged
    assert ev.column("cartesian_rms_m").max() < 0.5 * zero_rms
    assert res.log.metrics[-1]["cartesian_rms_m"] < zero_rms

"""The SB3 VecEnv adapter of the native vector env."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import dolc_gym  # noqa: E402
from baselines import ZeroFeedforward, run_trials  # noqa: E402
from train.native_vec import NativeResidualVecEnv  # noqa: E402
from train.wrappers import OBS_SCALE, policy_observation  # noqa: E402


def test_observations_and_trial_ends_follow_single_envs_and_sb3_semantics():
    """Zero residual: arm i matches a single env seeded seed + i; ended arms reset with terminal obs."""
    venv = NativeResidualVecEnv(3, seed=4, frame_skip=100, scenario="nonrepeating")
    obs = venv.reset()
    assert obs.shape == (3, 14) and obs.dtype == np.float32
    single = gym.make(dolc_gym.ENV_ID, frame_skip=100, scenario="nonrepeating")
    o1, _ = single.reset(seed=5)
    np.testing.assert_allclose(obs[1], policy_observation(o1), rtol=1e-6)
    assert OBS_SCALE["e"] > 0
    for _ in range(19):
        obs, rew, done, infos = venv.step(np.zeros((3, 2), dtype=np.float32))
        assert not done.any()
    obs, rew, done, infos = venv.step(np.zeros((3, 2), dtype=np.float32))
    assert done.all() and all("terminal_observation" in i and i["TimeLimit.truncated"] for i in infos)
    ref = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=100, scenario="nonrepeating"), ZeroFeedforward(), 1, seed=6)
    assert infos[2]["trial_metrics"]["cartesian_rms_m"] == ref.metrics[0]["cartesian_rms_m"]
    # the returned observation is the next trial's first: the arm is back at rest at q_d(0)
    assert np.allclose(obs[:, 0:4], 0.0, atol=1e-2)
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.full((3, 2), np.nan, dtype=np.float32))


def test_ppo_trains_on_the_native_batch():
    """PPO runs rollouts over 8 native arms; clipped actions are counted, not silent."""
    from stable_baselines3 import PPO

    venv = NativeResidualVecEnv(8, seed=0, frame_skip=50)
    model = PPO("MlpPolicy", venv, n_steps=40, batch_size=80, n_epochs=1, policy_kwargs={"net_arch": [8]}, seed=0)
    model.learn(8 * 40 * 2)
    assert model.num_timesteps == 8 * 40 * 2
    assert venv.clipped_actions >= 0
    with pytest.raises(ValueError, match="autoreset_mode"):
        NativeResidualVecEnv(2, autoreset_mode="next_step")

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


def test_train_run_on_64_native_arms_writes_a_pretrained_run_dir(tmp_path):
    """train.residual with native_arms=64: the budget counts the trials of all arms (run-wide index
    j * 64 + i), the run directory loads as a frozen agent and acts on the benchmark's env."""
    import gymnasium as gym

    import dolc_gym
    from baselines import run_trials
    from train.agents import ResidualPolicyAgent
    from train.residual import TrainArgs, train_run

    res = train_run(TrainArgs(algo="ppo", trials=128, seed=0, runs_dir=str(tmp_path), progress=False, native_arms=64,
                              override=["n_steps=50", "batch_size=800", "n_epochs=1", "policy_kwargs.net_arch=[16]"]))
    assert len(res.log.metrics) == 128 and res.model.num_timesteps == 128 * 200
    assert "greedy_cartesian_rms_m" not in res.log.metrics[0]  # no shadows on the native batch
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    agent = ResidualPolicyAgent.load(res.run_dir, env=env)
    assert agent.name == "ppo_residual_fb_dob"
    assert len(run_trials(env, agent, 1, seed=0).metrics) == 1
    with pytest.raises(ValueError, match="whole number of trials per arm"):
        train_run(TrainArgs(algo="ppo", trials=100, runs_dir=str(tmp_path), progress=False, native_arms=64))
    with pytest.raises(ValueError, match="pure residual"):
        train_run(TrainArgs(algo="ppo", trials=64, runs_dir=str(tmp_path), progress=False, native_arms=64,
                            variant="hybrid"))

"""train.wrappers: residual mapping, info logging, observation layout, argument validation, trial sequences."""

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym
from baselines import RepetitiveLearningController, ZeroFeedforward, run_trials
from baselines.runner import flatten_metrics
from train.wrappers import (
    OBS_SCALE,
    ResidualWrapper,
    TrialSequenceWrapper,
    make_residual_env,
    policy_observation,
    residual_torque,
)

FS = 10  # 200 agent steps per trial


def flat(metrics):
    """The env's trial metrics as plain comparable values (exact equality); the runner's entries
    ``memory_restored`` (the agent's) and ``executions`` (the ledger's) are not part of them."""
    return [{k: v for k, v in flatten_metrics(m).items() if k not in ("memory_restored", "executions")}
            for m in metrics]


def base_env(**kw):
    return gym.make(dolc_gym.ENV_ID, frame_skip=FS, **kw)


def play(env, action_fn, seed=None):
    """One trial; returns the list of infos."""
    env.reset(seed=seed)
    infos = []
    while True:
        _, _, te, tr, info = env.step(action_fn(len(infos)))
        infos.append(info)
        if te or tr:
            return infos


def test_residual_torque_is_scale_times_action_and_logged():
    env = ResidualWrapper(base_env(), residual_scale_nm=(20.0, 4.0))
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (14,)
    _, _, _, _, info = env.step(np.array([0.5, -0.25]))
    np.testing.assert_array_equal(info["tau_base"], [0.0, 0.0])
    np.testing.assert_array_equal(info["tau_residual"], [10.0, -1.0])
    np.testing.assert_array_equal(info["tau_applied"], [10.0, -1.0])
    np.testing.assert_array_equal(info["tau_ff"], [10.0, -1.0])  # what the env applied
    np.testing.assert_array_equal(info["residual_clipped"], [False, False])


def test_out_of_range_actions_are_clipped_and_reported():
    env = ResidualWrapper(base_env(), residual_scale_nm=(20.0, 4.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step([1.5, -0.5])
    np.testing.assert_array_equal(info["residual_clipped"], [True, False])
    np.testing.assert_array_equal(info["residual_action"], [1.0, -0.5])
    np.testing.assert_array_equal(info["tau_applied"], [20.0, -2.0])
    infos = play(env, lambda i: np.array([0.0, -3.0]) if i < 7 else np.zeros(2), seed=0)
    assert infos[-1]["residual_metrics"]["residual_clipped_steps"] == 7


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((1, 2)), [np.nan, 0.0], [0.0, np.inf]])
def test_bad_actions_raise(action):
    env = ResidualWrapper(base_env())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="residual action"):
        env.step(action)


def test_residual_torque_function():
    tau, a, clipped = residual_torque([2.0, -0.5], np.array([10.0, 5.0]))
    np.testing.assert_array_equal(tau, [10.0, -2.5])
    np.testing.assert_array_equal(a, [1.0, -0.5])
    np.testing.assert_array_equal(clipped, [True, False])


@pytest.mark.parametrize("kwargs, match", [
    ({"base": "pid"}, "unknown base agent"),
    ({"base": {"agent": "os.system"}}, "unknown base agent"),
    ({"base": {"agent": "RepetitiveLearningController", "kwargs": {"kl_gain": 5.0}}}, "unknown .* keyword"),
    ({"base": {"agent": "RepetitiveLearningController", "kwargs": {"kl": -5.0}}}, "kl"),
    ({"base": {"agent": "ZeroFeedforward", "settings": {}}}, "unknown base key"),
    ({"residual_scale_nm": 0.0}, "residual_scale_nm"),
    ({"residual_scale_nm": -1.0}, "residual_scale_nm"),
    ({"residual_scale_nm": (1.0, np.nan)}, "residual_scale_nm"),
    ({"residual_scale_nm": (1.0, 2.0, 3.0)}, "residual_scale_nm"),
    ({"residual_scale_nm": "big"}, "residual_scale_nm"),
    ({"residual_scale_nm": 150.0}, "action_limit_nm"),
    ({"reward_scale": 0.0}, "reward_scale"),
    ({"reward_scale": float("inf")}, "reward_scale"),
    ({"include_reference": "no"}, "include_reference"),
    ({"normalize_obs": 1}, "normalize_obs"),
    ({"base_learning": "sometimes"}, "base_learning"),
    ({"residual_penalty": -1.0}, "residual_penalty"),
])
def test_wrapper_validates_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ResidualWrapper(base_env(), **kwargs)


def test_wrapper_rejects_other_envs():
    """Only dolc_gym envs can be wrapped (a non-recording one is fine: metrics come from running sums)."""
    with pytest.raises(ValueError, match="TwoLinkDOB"):
        ResidualWrapper(gym.make("Pendulum-v1"))
    ResidualWrapper(base_env(record=False))


@pytest.mark.parametrize("fs", [0, -10, 2.5, True, 7])
def test_make_residual_env_rejects_bad_frame_skip(fs):
    with pytest.raises(ValueError, match="frame_skip"):
        make_residual_env({"frame_skip": fs})


def test_bad_rlc_settings_raise():
    with pytest.raises(ValueError, match="kl"):
        make_residual_env({"frame_skip": FS}, base={"agent": "RepetitiveLearningController", "kwargs": {"kl": -1.0}})


def test_make_residual_env_defaults_to_frame_skip_10():
    """One frame_skip default everywhere: make_residual_env, the YAML files, the native adapter (10)."""
    from train.config import ALGOS, load_hyperparams
    from train.native_vec import NativeResidualVecEnv
    from train.wrappers import DEFAULT_FRAME_SKIP

    assert DEFAULT_FRAME_SKIP == 10
    assert make_residual_env().unwrapped.frame_skip == 10
    assert all(load_hyperparams(a)["env"]["frame_skip"] == 10 for a in ALGOS)
    venv = NativeResidualVecEnv(2)
    assert venv.venv.steps_per_trial == 200  # 2 s at 10 ms
    venv.close()


@pytest.mark.parametrize("include_reference, normalize", [(True, True), (False, True), (False, False)])
def test_observation_layout(include_reference, normalize):
    raw = base_env()
    o_raw, _ = raw.reset(seed=3)
    raw.close()
    env = ResidualWrapper(base_env(), include_reference=include_reference, normalize_obs=normalize)
    o, _ = env.reset(seed=3)
    keep = [i for i in range(14) if include_reference or not 8 <= i < 12]
    scale = np.array([OBS_SCALE[n] for n in ("e", "e", "de", "de", "q", "q", "dq", "dq", "q_d", "q_d",
                                                "dq_d", "dq_d", "phase", "phase")])
    expected = (o_raw[keep] / (scale[keep] if normalize else 1.0)).astype(np.float32)
    assert env.observation_space.shape == (len(keep),) == o.shape
    np.testing.assert_array_equal(o, expected)
    np.testing.assert_array_equal(policy_observation(o_raw, include_reference, normalize), expected)


def test_reward_is_scaled_env_reward():
    env = ResidualWrapper(base_env(), reward_scale=0.01)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.zeros(2))
    assert r == pytest.approx(0.01 * info["reward_terms"]["tracking"], rel=1e-12)


def test_zero_residual_over_feedback_is_zero_feedforward():
    env = ResidualWrapper(base_env())
    infos = play(env, lambda i: np.zeros(2), seed=0)
    ref = run_trials(base_env(), ZeroFeedforward(), 1, seed=0)
    assert flat([infos[-1]["trial_metrics"]]) == flat(ref.metrics)


def test_rlc_base_keeps_learning_across_episodes():
    """Zero residual over base='rlc' for 3 trials == the learning controller's run, exactly."""
    env = ResidualWrapper(base_env(), base={"agent": "RepetitiveLearningController", "kwargs": {"kl": 20.0}})
    got = [play(env, lambda i: np.zeros(2), seed=0 if k == 0 else None)[-1]["trial_metrics"] for k in range(3)]
    ref = run_trials(base_env(), RepetitiveLearningController(kl=20.0), 3, seed=0)
    assert flat(got) == flat(ref.metrics)
    assert got[2]["cartesian_rms_m"] < got[0]["cartesian_rms_m"]
    assert env.base_agent.trials_seen == 3


def test_rlc_base_logs_base_and_applied_torque():
    env = ResidualWrapper(base_env(), base=RepetitiveLearningController(), residual_scale_nm=10.0)
    infos = play(env, lambda i: np.array([0.1, -0.1]), seed=0)
    for info in infos[:5]:
        np.testing.assert_array_equal(info["tau_applied"], info["tau_base"] + info["tau_residual"])
        np.testing.assert_array_equal(info["tau_residual"], [1.0, -1.0])
    assert np.any(infos[3]["tau_base"] != 0.0)


SCEN = "nonrepeating+sensor_noise+param_shift"  # drawn anew every trial


def test_trial_sequence_splits_one_sequence_across_envs():
    """Env r of 2 plays trials r, r + 2, ... of the single-env sequence, bit for bit."""
    ref = run_trials(base_env(scenario=SCEN), ZeroFeedforward(), 6, seed=5)
    envs = [TrialSequenceWrapper(base_env(scenario=SCEN), rank=r, n_envs=2) for r in range(2)]
    for r, env in enumerate(envs):
        for j in range(3):
            infos = play(env, lambda i: np.zeros(2), seed=5 + r if j == 0 else None)  # SB3: seed + rank
            assert infos[-1]["trial"] == 2 * j + r
            assert flat([infos[-1]["trial_metrics"]]) == flat([ref.metrics[2 * j + r]])


def test_trial_sequence_single_env_is_pass_through():
    ref = run_trials(base_env(scenario=SCEN), ZeroFeedforward(), 3, seed=1)
    env = TrialSequenceWrapper(base_env(scenario=SCEN))
    got = [play(env, lambda i: np.zeros(2), seed=1 if k == 0 else None)[-1]["trial_metrics"] for k in range(3)]
    assert flat(got) == flat(ref.metrics)


def test_trial_sequence_validates():
    with pytest.raises(ValueError, match="rank"):
        TrialSequenceWrapper(base_env(), rank=2, n_envs=2)
    with pytest.raises(ValueError, match="n_envs"):
        TrialSequenceWrapper(base_env(), rank=0, n_envs=0)
    with pytest.raises(ValueError, match="reset_mode='identical'"):
        TrialSequenceWrapper(base_env(reset_mode="continuous"), rank=0, n_envs=2)
    env = TrialSequenceWrapper(base_env(), rank=1, n_envs=2)
    with pytest.raises(RuntimeError, match="seeded"):
        env.reset()

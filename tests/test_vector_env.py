"""The native vector env: Gymnasium registration, exact agreement with single envs, autoreset."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import dolc_gym
from dolc_gym.envs import TwoLinkDOBVectorEnv
from dolc_gym.physics import ArmParams


def make_vec(n, **kw):
    """Build the native vector env through gymnasium.make_vec."""
    return gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)


def rollout_single(seed, actions, **kw):
    """Observations and rewards of one single env over ``actions (T, 2)``."""
    env = gym.make(dolc_gym.ENV_ID, **kw)
    obs, _ = env.reset(seed=seed)
    os, rs = [obs], []
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        os.append(obs)
        rs.append(r)
        if te or tr:
            break
    return np.array(os), np.array(rs), info


@pytest.mark.parametrize("n", [3, 70])  # 70 runs the threaded kernel
def test_vector_env_reproduces_single_envs(n):
    """For the same seeds the vector env reproduces N single envs to 1e-12, over a whole trial."""
    kw = {"scenario": "payload+nonrepeating+sensor_noise", "frame_skip": 50}
    venv = make_vec(n, **kw)
    assert isinstance(venv.unwrapped, TwoLinkDOBVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    actions = np.random.default_rng(0).normal(scale=5.0, size=(40, n, 2))
    obs, _ = venv.reset(seed=100)
    vo, vr = [obs], []
    for t in range(40):
        obs, r, te, tr, info = venv.step(actions[t])
        vo.append(obs)
        vr.append(r)
    assert tr.all() and info["_trial_metrics"].all()
    vo, vr = np.array(vo), np.array(vr)
    for i in [0, 1, n - 1]:
        so, sr, sinfo = rollout_single(100 + i, actions[:, i], **kw)
        np.testing.assert_allclose(vo[:, i], so, rtol=0, atol=1e-12)
        np.testing.assert_allclose(vr[:, i], sr, rtol=0, atol=1e-12)
        assert info["trial_metrics"]["cartesian_rms_m"][i] == pytest.approx(
            sinfo["trial_metrics"]["cartesian_rms_m"], abs=1e-15)


def test_per_env_parameters():
    """Each sub-env can have its own arm; sub-env i equals a single env with those parameters."""
    plist = [ArmParams(), ArmParams(m2=12.0), ArmParams(b1=0.5, I2=0.3)]
    venv = make_vec(3, params=plist, frame_skip=100)
    venv.reset(seed=0)
    for _ in range(20):
        _, _, _, tr, info = venv.step(np.zeros((3, 2)))
    rms = info["trial_metrics"]["cartesian_rms_m"]
    assert len(set(rms.tolist())) == 3
    for i, p in enumerate(plist):
        _, _, sinfo = rollout_single(i, np.zeros((20, 2)), params=p, frame_skip=100)
        assert rms[i] == sinfo["trial_metrics"]["cartesian_rms_m"]
    with pytest.raises(ValueError, match="entries"):
        make_vec(2, params=plist)


def test_next_step_autoreset():
    """After a trial ends, the next step resets: its action is ignored, reward 0, step index 0."""
    venv = make_vec(2, frame_skip=1000)
    first, _ = venv.reset(seed=1)
    venv.step(np.zeros((2, 2)))
    _, _, _, tr, _ = venv.step(np.zeros((2, 2)))
    assert tr.all()
    obs, r, te, tr, info = venv.step(np.full((2, 2), 50.0))
    np.testing.assert_array_equal(r, 0.0)
    assert not te.any() and not tr.any()
    np.testing.assert_array_equal(info["step"], 0)
    np.testing.assert_array_equal(info["trial"], 1)
    np.testing.assert_allclose(obs, first)


def test_disabled_autoreset_freezes_ended_envs():
    """autoreset_mode='disabled': ended sub-envs stay frozen and keep reporting their end."""
    venv = make_vec(2, frame_skip=1000, autoreset_mode="disabled")
    assert venv.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    venv.reset(seed=1)
    venv.step(np.zeros((2, 2)))
    obs_end, _, _, tr, info = venv.step(np.zeros((2, 2)))
    assert tr.all() and "trial_metrics" in info
    obs, r, te, tr, info = venv.step(np.ones((2, 2)))
    assert tr.all() and not te.any() and "trial_metrics" not in info
    np.testing.assert_array_equal(r, 0.0)
    np.testing.assert_array_equal(obs, obs_end)
    _, info = venv.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(info["trial"], [1, 0])


def test_divergence_in_one_sub_env_only():
    """One runaway arm terminates alone, flagged, with finite observations; the others run on."""
    venv = make_vec(3, frame_skip=10, dob=False, gains={"kp": 0.0, "kv": 0.0}, autoreset_mode="disabled")
    venv.reset(seed=0)
    a = np.zeros((3, 2))
    a[1] = [100.0, -100.0]
    for _ in range(200):
        obs, r, te, tr, info = venv.step(a)
        if te[1]:
            break
    assert te[1] and info["diverged"][1] and not te[0] and not te[2]
    assert np.isfinite(obs).all() and np.isfinite(r).all()
    assert info["trial_metrics"]["diverged"][1] and info["_trial_metrics"].tolist() == [False, True, False]


def test_vector_bad_input():
    """Wrong action shapes, NaN actions, bad seeds and unknown options raise clear errors."""
    venv = make_vec(2)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 2)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros(2))
    bad = np.zeros((2, 2))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"envs \[1\]"):
        venv.step(bad)
    with pytest.raises(ValueError, match="seed list"):
        venv.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="reset options"):
        venv.reset(options={"foo": 1})
    with pytest.raises(ValueError, match="autoreset_mode"):
        make_vec(2, autoreset_mode="same_step")
    with pytest.raises(ValueError, match="valid names"):
        make_vec(2, scenario="wind")


def test_full_info_and_saturation_flags():
    """full_info gives per-joint (N, 2) arrays; clipped actions are flagged per sub-env."""
    venv = make_vec(2, full_info=True, action_limit_nm=10.0)
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.array([[20.0, 0.0], [0.0, 0.0]]))
    assert info["tau"].shape == (2, 2)
    np.testing.assert_array_equal(info["tau_ff"], [[10.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(info["ff_saturated"], [[True, False], [False, False]])
    np.testing.assert_allclose(info["tau"], info["tau_fb"] + info["tau_ff"] + info["d_hat"], atol=1e-9)


def test_batched_runner_and_learning_controller_match_single_runs():
    """run_trials_vector with one batched RLC equals run_trials per seed, bit for bit."""
    from baselines import RepetitiveLearningController, ZeroFeedforward, run_trials, run_trials_vector

    kw = {"scenario": "payload+nonrepeating", "frame_skip": 10}
    venv = make_vec(3, autoreset_mode="disabled", **kw)
    logs = run_trials_vector(venv, RepetitiveLearningController(memory_filter_hz=20.0), 3, seed=7)
    for i in (0, 2):
        single = run_trials(gym.make(dolc_gym.ENV_ID, **kw), RepetitiveLearningController(memory_filter_hz=20.0),
                            3, seed=7 + i)
        assert logs[i].column("cartesian_rms_m").tobytes() == single.column("cartesian_rms_m").tobytes()
        np.testing.assert_array_equal(logs[i].column("torque_rms_nm"), single.column("torque_rms_nm"))
    with pytest.raises(ValueError, match="disabled"):
        run_trials_vector(make_vec(2), ZeroFeedforward(), 1)


def test_large_batches_run_the_threaded_kernel():
    """From 64 arms the threaded kernel runs (numba's threading layer starts) and agrees with the serial one."""
    import numba

    from dolc_gym import loop

    venv = make_vec(64, frame_skip=100, scenario="payload")
    venv.reset(seed=3)
    obs, *_ = venv.step(np.ones((64, 2)))
    assert venv.unwrapped.sim._kernel is loop.run_substeps_parallel
    assert numba.threading_layer() in ("tbb", "omp", "workqueue")
    serial = make_vec(63, frame_skip=100, scenario="payload")
    assert serial.unwrapped.sim._kernel is loop.run_substeps
    serial.reset(seed=3)
    obs_s, *_ = serial.step(np.ones((63, 2)))
    np.testing.assert_array_equal(obs[:63], obs_s)

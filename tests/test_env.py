"""The Gymnasium environment: registration, API compliance, conventions, info, errors."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import run_trial

import dolc_gym
from dolc_gym.envs import OBS_SLICES, TwoLinkDOBEnv
from dolc_gym.physics import ArmParams, forward_kinematics, inverse_kinematics, jacobian

P = ArmParams()


def test_registered_and_made_through_gymnasium(make_env):
    """``gymnasium.make`` builds the env after ``import dolc_gym``; also via the module: prefix."""
    env = make_env()
    assert isinstance(env.unwrapped, TwoLinkDOBEnv)
    env2 = gym.make("dolc_gym:dolc_gym/TwoLinkDOB-v0")
    assert isinstance(env2.unwrapped, TwoLinkDOBEnv)


def test_gymnasium_and_sb3_check_env():
    """Gymnasium's and Stable-Baselines3's env checkers accept the default env."""
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(TwoLinkDOBEnv())
        sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
        sb3_checker.check_env(TwoLinkDOBEnv(), warn=False)


def test_trial_length_and_truncation(make_env):
    """One episode is one trial: T / sim_dt steps at frame_skip 1, T / (sim_dt * 10) at frame_skip 10."""
    for frame_skip, n in ((1, 2000), (10, 200)):
        env = make_env(frame_skip=frame_skip)
        env.reset(seed=0)
        steps, terminated, truncated = run_trial(env)
        assert len(steps) == n and truncated and not terminated
        info = steps[-1][2]
        assert info["step"] == 2000 and info["time_s"] == pytest.approx(2.0)
        assert "trial_metrics" in info and info["trial_metrics"]["n_samples"] == 2000
        assert all("trial_metrics" not in s[2] for s in steps[:-1])


def test_start_at_rest_at_desired_pose_with_observer_holding_it(make_env):
    """Identical reset: q = q_d(0) (IK of centre + (R, 0)), dq = 0, and the DOB holds the arm there.

    The applied torque of the first step equals the hand-computed gravity torque at q0, and after
    one step the arm has not sagged (an observer started from zero would drop it by ~1e-5 rad).
    """
    env = make_env()
    obs, info = env.reset(seed=0)
    q0 = inverse_kinematics(P, np.array([0.65, 0.4]), elbow=-1)
    np.testing.assert_allclose(info["q"], q0, atol=1e-12)
    np.testing.assert_array_equal(info["dq"], 0.0)
    assert info["q"][1] < 0
    np.testing.assert_allclose(obs[OBS_SLICES["e"]], 0.0, atol=1e-12)
    info = env.step(np.zeros(2))[-1]
    c1, c12 = math.cos(q0[0]), math.cos(q0[0] + q0[1])
    g1 = 9.81 * ((10 * 0.2 + 10 * 0.5) * c1 + 10 * 0.2 * c12)
    g2 = 9.81 * 10 * 0.2 * c12
    np.testing.assert_allclose(info["tau"], [g1, g2], rtol=1e-6, atol=1e-6)
    assert np.max(np.abs(info["e"])) < 1e-7


def test_feedback_law_eq14_on_first_step_constant_law(make_env):
    """Constant law, no DOB, g = 0: the first torque is (Kv + Mn - Bn) dq_d(0) with e = 0 (eq. 14)."""
    env = make_env(time_law="constant", dob=False, params={"g": 0.0})
    env.reset(seed=0)
    info = env.step(np.zeros(2))[-1]
    q0 = inverse_kinematics(P, np.array([0.65, 0.4]), elbow=-1)
    speed = 2 * math.pi * 0.25 / 2.0  # m/s, straight up at the start (counter-clockwise)
    dq0 = np.linalg.solve(jacobian(P, q0), np.array([0.0, speed]))
    expected = (np.array([20.0, 20.0]) + np.array([1.0, 0.4]) - np.array([1.0, 1.0])) * dq0
    np.testing.assert_allclose(info["tau_fb"], expected, rtol=1e-9)
    np.testing.assert_allclose(info["tau"], expected, rtol=1e-9)
    np.testing.assert_array_equal(info["d_hat"], 0.0)


def test_info_contents_and_torque_composition(make_env):
    """Every step's info has the documented keys; tau = tau_fb + tau_ff + d_hat (Fig. 2, eq. 17)."""
    env = make_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    steps, _, _ = run_trial(env, lambda k: rng.uniform(-5, 5, size=2))
    keys = {"time_s", "step", "trial", "q", "dq", "q_meas", "dq_meas", "q_d", "dq_d", "e", "de", "r", "x",
            "x_d", "tau_fb", "tau_ff", "tau", "d_hat", "tau_d", "tau_ext", "ff_saturated", "reward_terms",
            "diverged"}
    for obs, reward, info in steps[::97]:
        assert keys <= set(info)
        np.testing.assert_allclose(info["tau"], info["tau_fb"] + info["tau_ff"] + info["d_hat"], atol=1e-9)
        np.testing.assert_allclose(info["r"], info["e"] + info["de"], atol=1e-15)
        np.testing.assert_allclose(info["x"], forward_kinematics(P, info["q"]), atol=1e-12)
        np.testing.assert_allclose(obs[OBS_SLICES["e"]], info["q_d"] - info["q_meas"], atol=1e-15)
        phase = 2 * math.pi * info["time_s"] / 2.0
        np.testing.assert_allclose(obs[OBS_SLICES["phase"]], [math.sin(phase), math.cos(phase)], atol=1e-12)
        err = np.linalg.norm(info["x"] - info["x_d"])
        assert reward == pytest.approx(-(err / 1e-3) ** 2, rel=1e-9, abs=1e-12)
        assert info["reward_terms"]["tracking"] == reward


def test_rewards_add_up_to_trial_rms(make_env):
    """``sqrt(-mean reward)`` over a trial is the Cartesian RMS error in mm (documented scaling)."""
    env = make_env(frame_skip=10)
    env.reset(seed=0)
    steps, _, _ = run_trial(env)
    rms_mm = math.sqrt(-np.mean([r for _, r, _ in steps]))
    assert rms_mm == pytest.approx(1e3 * steps[-1][2]["trial_metrics"]["cartesian_rms_m"], rel=1e-9)


def test_observer_estimate_tracks_lumped_disturbance(make_env):
    """In the arm, d_hat follows the true tau_d of eq. (4) to ~1 % over a trial (Q at 100 Hz)."""
    env = make_env(scenario="payload+external")
    env.reset(seed=3)
    steps, _, _ = run_trial(env)
    dh = np.array([i["d_hat"] for _, _, i in steps])
    td = np.array([i["tau_d"] for _, _, i in steps])
    rel = np.sqrt(np.mean((dh - td) ** 2, axis=0)) / np.sqrt(np.mean(td**2, axis=0))
    assert np.all(rel < 0.03), rel
    # and a first-order Q at 5 Hz lags visibly: the check can fail
    env = make_env(scenario="payload+external", dob={"cutoff_hz": 5.0})
    env.reset(seed=3)
    steps, _, _ = run_trial(env)
    dh = np.array([i["d_hat"] for _, _, i in steps])
    td = np.array([i["tau_d"] for _, _, i in steps])
    rel = np.sqrt(np.mean((dh - td) ** 2, axis=0)) / np.sqrt(np.mean(td**2, axis=0))
    assert np.any(rel > 0.05), rel


def test_dob_reduces_error_against_feedback_only(make_env):
    """The observer cancels gravity and mismatch: feedback + DOB tracks far better than feedback alone."""
    rms = {}
    for dob in (True, False):
        env = make_env(dob=dob)
        env.reset(seed=0)
        steps, _, _ = run_trial(env)
        rms[dob] = steps[-1][2]["trial_metrics"]["cartesian_rms_m"]
    assert rms[True] * 5 < rms[False]


def test_seeded_reset_is_bitwise_deterministic(make_env):
    """Same seed, same actions: identical observations, rewards and infos, bit for bit, over 2 trials."""
    def rollout():
        env = make_env(scenario="payload+nonrepeating+sensor_noise+param_shift", frame_skip=20)
        out = []
        obs, _ = env.reset(seed=123)
        out.append(obs.tobytes())
        for _ in range(2):
            rng = np.random.default_rng(7)
            steps, _, _ = run_trial(env, lambda k: rng.normal(size=2))
            out += [o.tobytes() + np.float64(r).tobytes() + i["tau"].tobytes() for o, r, i in steps]
            obs, _ = env.reset()
            out.append(obs.tobytes())
        return out

    assert rollout() == rollout()


def test_different_seeds_differ_for_random_scenarios(make_env):
    """Different seeds give different realisations of a random scenario."""
    env = make_env(scenario="nonrepeating")
    o1 = env.reset(seed=1)[1]["drawn"]["nonrepeating"]
    o2 = env.reset(seed=2)[1]["drawn"]["nonrepeating"]
    assert o1 != o2


def test_continuous_reset_mode(make_env):
    """Continuous mode: an unseeded reset continues from the last state; a seeded one restarts at rest."""
    env = make_env(reset_mode="continuous", time_law="constant")
    env.reset(seed=0)
    steps, _, _ = run_trial(env)
    end = steps[-1][2]
    _, info = env.reset()
    np.testing.assert_array_equal(info["q"], end["q"])
    np.testing.assert_array_equal(info["dq"], end["dq"])
    assert info["trial"] == 1 and info["step"] == 0
    assert np.any(info["dq"] != 0)  # constant law: the arm is moving at the trial boundary
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["dq"], 0.0)
    assert info["trial"] == 0
    # identical mode: every unseeded reset restarts at rest
    env = make_env(time_law="constant")
    env.reset(seed=0)
    run_trial(env)
    _, info = env.reset()
    np.testing.assert_array_equal(info["dq"], 0.0)


def test_continuous_mode_has_no_restart_transient(make_env):
    """Continuous operation with the constant law: trial 2 starts without the rest-start error."""
    env = make_env(reset_mode="continuous", time_law="constant")
    env.reset(seed=0)
    first, _, _ = run_trial(env)
    env.reset()
    second, _, _ = run_trial(env)
    e_first = np.linalg.norm(first[20][2]["x"] - first[20][2]["x_d"])
    e_second = np.linalg.norm(second[20][2]["x"] - second[20][2]["x_d"])
    assert e_second > 0 and e_first > e_second


def test_action_clipping_is_reported(make_env):
    """Out-of-bounds actions are clipped to the bounds and reported, never silently."""
    env = make_env(action_limit_nm=(10.0, 5.0))
    env.reset(seed=0)
    info = env.step(np.array([50.0, -1.0]))[-1]
    np.testing.assert_array_equal(info["tau_ff"], [10.0, -1.0])
    np.testing.assert_array_equal(info["ff_saturated"], [True, False])
    steps, _, _ = run_trial(env, lambda k: np.array([0.0, 6.0]) if k < 3 else np.zeros(2))
    assert steps[-1][2]["trial_metrics"]["ff_saturated_steps"] == 4


def test_torque_limit_saturates_and_counts(make_env):
    """An actuator torque limit caps |tau| and the saturated steps are counted in the metrics."""
    env = make_env(torque_limit_nm=60.0)
    env.reset(seed=0)
    steps, _, _ = run_trial(env)
    taus = np.array([i["tau"] for _, _, i in steps])
    assert np.max(np.abs(taus)) <= 60.0
    n_sat = sum(i["torque_saturated_steps"] for _, _, i in steps)
    assert n_sat > 0 and steps[-1][2]["trial_metrics"]["torque_saturated_steps"] == n_sat


def test_divergence_is_detected_and_reported(make_env):
    """A runaway arm terminates the episode with info['diverged'] and finite observations."""
    env = make_env(dob=False, gains={"kp": 0.0, "kv": 0.0})
    env.reset(seed=0)
    steps, terminated, truncated = run_trial(env, lambda k: np.array([100.0, -100.0]))
    obs, reward, info = steps[-1]
    assert terminated and not truncated and info["diverged"]
    assert np.all(np.isfinite(obs)) and math.isfinite(reward)
    assert info["trial_metrics"]["diverged"] and info["trial_metrics"]["n_samples"] < 2000
    assert np.max(np.abs(info["q_d"] - info["q"])) <= 1.0
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(2))


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 1)), [np.nan, 0.0], [0.0, np.inf], [[1.0, 2.0]]])
def test_bad_actions_raise(make_env, bad):
    """Wrong shapes and non-finite actions raise ValueError naming the problem."""
    env = make_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.unwrapped.step(np.asarray(bad, dtype=float))


def test_step_after_end_and_before_reset_raise(make_env):
    """Stepping before reset or after the trial ended raises instead of running on."""
    with pytest.raises(RuntimeError, match="reset"):
        TwoLinkDOBEnv().step(np.zeros(2))
    env = make_env(frame_skip=1000)
    env.reset(seed=0)
    env.step(np.zeros(2))
    env.step(np.zeros(2))
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(2))


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"no_such_option": 1}, TypeError, "no_such_option"),
        ({"scenario": "wind"}, ValueError, "valid names"),
        ({"time_law": "fast"}, ValueError, "time_law"),
        ({"reset_mode": "sometimes"}, ValueError, "reset_mode"),
        ({"frame_skip": 3}, ValueError, "frame_skip"),
        ({"sim_dt": 3e-3}, ValueError, "whole number"),
        ({"params": {"m1": -1.0}}, ValueError, "m1"),
        ({"params": {"mass": 1.0}}, TypeError, "params"),
        ({"action_limit_nm": -1.0}, ValueError, "action_limit_nm"),
        ({"dob": {"cutoff_hz": 0.0}}, ValueError, "cutoff_hz"),
        ({"radius_m": 0.6}, ValueError, "workspace"),
        ({"render_mode": "ansi"}, ValueError, "render_mode"),
    ],
)
@pytest.mark.filterwarnings("ignore:.*render_mode.*:UserWarning")
def test_bad_constructor_arguments_raise(kwargs, exc, match):
    """Unknown kwargs, scenarios, modes and invalid values raise clear exceptions."""
    with pytest.raises(exc, match=match):
        gym.make(dolc_gym.ENV_ID, **kwargs)


def test_render_rgb_array(make_env):
    """rgb_array rendering returns an RGB frame showing the desired circle and the traced path."""
    env = make_env(render_mode="rgb_array", frame_skip=100)
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.zeros(2))
    frame = env.render()
    assert frame.shape == (432, 768, 3) and frame.dtype == np.uint8  # the default render_size
    red = (frame[..., 0] > 200) & (frame[..., 1] < 120) & (frame[..., 2] < 100)  # traced path, tip marker
    grey = (np.abs(frame.astype(int) - 150).max(axis=-1) <= 12)  # desired path
    assert red.sum() > 50 and grey.sum() > 200


def test_trial_series_and_reference(make_env):
    """The recorded series reproduces the per-step info, and the reference table is the task's."""
    env = make_env()
    env.reset(seed=0)
    steps, _, _ = run_trial(env)
    series = env.unwrapped.trial_series()
    assert series["tau"].shape == (2001, 2)
    np.testing.assert_array_equal(series["tau"][1:], np.array([i["tau"] for _, _, i in steps]))
    np.testing.assert_allclose(series["q"][1:], np.array([i["q"] for _, _, i in steps]))
    ref = env.unwrapped.reference
    np.testing.assert_allclose(forward_kinematics(P, ref["q_d"]), ref["x_d"], atol=1e-12)


def test_running_sums_agree_with_recorded_series(make_env):
    """The kernel's running-sum metrics equal the metrics recomputed from the recorded series."""
    env = make_env(scenario="external+sensor_noise", torque_limit_nm=70.0)
    env.reset(seed=2)
    steps, _, _ = run_trial(env, lambda k: np.array([3.0, -150.0]) if k % 7 == 0 else np.zeros(2))
    from_sums = steps[-1][2]["trial_metrics"]
    from_series = env.unwrapped.sim.series_metrics(0)
    assert set(from_sums) == set(from_series)
    for k, v in from_sums.items():
        np.testing.assert_allclose(v, from_series[k], rtol=1e-12, err_msg=k)
    assert from_sums["ff_saturated_steps"] > 0 and from_sums["torque_saturated_steps"] > 0

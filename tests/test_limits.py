"""Limits are settings: paper-literal settings clip nothing and stop nothing; metrics are never NaN."""

import math

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym
from baselines import RepetitiveLearningController, run_trials, run_trials_vector
from dolc_gym.sim import BENCHMARK_LIMITS, PAPER_LITERAL_LIMITS


def test_paper_literal_settings_apply_no_clip():
    """A 500 N m feed-forward passes unclipped (the applied torque contains it) and nothing is flagged."""
    env = gym.make(dolc_gym.ENV_ID, **PAPER_LITERAL_LIMITS)
    assert np.all(np.isinf(env.action_space.high)) and env.unwrapped.settings.limits["action_limit_nm"] is None
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.array([500.0, -300.0]))
    assert info["tau_ff"].tolist() == [500.0, -300.0]
    assert not info["ff_saturated"].any() and not term
    # the same action under the benchmark's limits is clipped to +-100 N m and reported
    env2 = gym.make(dolc_gym.ENV_ID)
    assert env2.unwrapped.settings.limits["action_limit_nm"] == [BENCHMARK_LIMITS["action_limit_nm"]] * 2
    env2.reset(seed=0)
    _, _, _, _, info2 = env2.step(np.array([500.0, -300.0]))
    assert info2["tau_ff"].tolist() == [100.0, -100.0] and info2["ff_saturated"].all()


def test_paper_literal_settings_apply_no_joint_error_stop():
    """A constant 1000 N m push (no clip) drives joint 1 about 1 rad off the reference: the benchmark's
    stops end the trial within 0.1 s, the paper-literal settings run it to the end (finite state)."""
    push = np.array([1000.0, 0.0])
    stopped = gym.make(dolc_gym.ENV_ID, frame_skip=10, action_limit_nm=None)
    stopped.reset(seed=0)
    while True:
        _, _, term, trunc, info = stopped.step(push)
        if term or trunc:
            break
    assert term and info["divergence_reason"] == "state beyond bounds"
    assert info["trial_metrics"]["n_samples"] < 100

    free = gym.make(dolc_gym.ENV_ID, frame_skip=10, **PAPER_LITERAL_LIMITS)
    free.reset(seed=0)
    worst = 0.0
    while True:
        _, _, term, trunc, info = free.step(push)
        worst = max(worst, float(np.max(np.abs(info["q_d"] - info["q"]))))
        if term or trunc:
            break
    assert trunc and not term and worst > 1.0
    assert info["trial_metrics"]["n_samples"] == 2000 and not info["trial_metrics"]["diverged"]


@pytest.mark.parametrize("bad", [True, 0.0, -1.0, "1", float("nan")])
def test_stop_bounds_reject_bad_values(bad):
    """A stop is None (off) or a positive number; bools, strings, zero, negatives and NaN are refused by name."""
    with pytest.raises(ValueError, match="max_joint_error_rad"):
        gym.make(dolc_gym.ENV_ID, max_joint_error_rad=bad)


def test_first_step_divergence_gives_finite_flagged_metrics():
    """A stop on the very first simulation step reports the state it stopped in (here at rest on the
    reference: zero error), flagged by n_samples = 0 and diverged; never NaN."""
    env = gym.make(dolc_gym.ENV_ID, max_joint_velocity_rad_s=1e-3)
    env.reset(seed=0)
    _, _, term, _, info = env.step(np.array([100.0, 100.0]))
    m = info["trial_metrics"]
    assert term and m["diverged"] and m["n_samples"] == 0
    for k in ("cartesian_rms_m", "cartesian_mean_m", "cartesian_max_m"):
        assert math.isfinite(m[k]) and m[k] < 1e-12
    assert np.all(np.isfinite(m["joint_rms_rad"])) and np.all(m["torque_rms_nm"] == 0)
    # the vector env and the runner agree
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", max_joint_velocity_rad_s=1e-3)
    logs = run_trials_vector(venv, RepetitiveLearningController(kl=1e4), 1, seed=0)
    single = run_trials(gym.make(dolc_gym.ENV_ID, max_joint_velocity_rad_s=1e-3),
                        RepetitiveLearningController(kl=1e4), 1, seed=0)
    for log in (*logs, single):
        assert log.metrics[0]["diverged"] and math.isfinite(log.metrics[0]["cartesian_rms_m"])
        assert log.metrics[0]["memory_restored"]  # the learner rolled its memory back

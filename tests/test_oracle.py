"""The oracle feed-forward (baselines.oracle): exact tracking from the true model of each trial."""

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym
from baselines.oracle import OracleFeedforward
from baselines.runner import run_trials
from dolc_gym.physics import ArmParams, friction, gravity, inverse_dynamics

TOL_M = 1e-4  # 0.1 mm
PAYLOAD_3KG = {"payload": {"mass_kg_range": (3.0, 3.0)}}


def _rms(n_trials=3, agent_kw=None, seed=0, **env_kw):
    """Cartesian RMS error (m) per trial and the log of an oracle run on a fresh env."""
    env = gym.make(dolc_gym.ENV_ID, **env_kw)
    agent = OracleFeedforward.from_env(env, **(agent_kw or {}))
    log = run_trials(env, agent, n_trials, seed=seed)
    env.close()
    return log.column("cartesian_rms_m"), log, agent


def test_default_env_tracks_below_0p1_mm_from_trial_1():
    """Default env (smooth law, DOB on, nominal): every trial, from the first, is below 0.1 mm."""
    rms, log, _ = _rms(3)
    assert not log.diverged
    assert np.all(rms < TOL_M), rms
    assert np.all(log.column("ff_saturated_steps") == 0)


def test_without_dob_tracks_below_0p1_mm():
    """``dob=False``: ``tau_ff = tau_id`` tracks below 0.1 mm once the action bound admits it.

    Without the observer the feed-forward carries all of gravity and inertia (~118 N m at joint 1),
    so the bound is raised from the default 100 N m to 200 N m.
    """
    rms, log, agent = _rms(3, dob=False, action_limit_nm=200.0)
    assert np.all(rms < TOL_M), rms
    assert np.all(log.column("ff_saturated_steps") == 0)
    assert 100.0 < np.abs(agent.feedforward[:, 0]).max() < 200.0


def test_without_dob_default_action_bound_clips_the_oracle():
    """With the default +-100 N m bound the no-DOB oracle is clipped and misses 0.1 mm (a known limit)."""
    rms, log, _ = _rms(1, dob=False)
    assert log.column("ff_saturated_steps")[0] > 0
    assert rms[0] > TOL_M


@pytest.mark.parametrize("env_kw", [
    {"scenario": "payload+coulomb+external"},
    {"scenario": "payload+coulomb+external", "dob": False, "action_limit_nm": 200.0},
    {"scenario": "nonrepeating"},
    {"scenario": "param_shift"},
], ids=["pce-dob", "pce-nodob", "nonrepeating", "param_shift"])
def test_disturbance_scenarios_track_below_0p1_mm(env_kw):
    """Payload, Coulomb friction, external torque, and the per-trial draws (non-repeating torque,
    parameter shift), which the oracle reads anew at every ``begin_trial``: all trials below 0.1 mm."""
    rms, log, _ = _rms(3, **env_kw)
    assert not log.diverged
    assert np.all(rms < TOL_M), rms


def test_wrong_model_does_clearly_worse():
    """Control: the oracle built from Table 1 while the arm carries a fixed 3 kg payload (no DOB)
    misses by far more than 0.1 mm, while the true-model oracle on the same env stays below it."""
    env_kw = {"dob": False, "scenario": "payload", "scenario_params": PAYLOAD_3KG, "action_limit_nm": 200.0}
    rms_true, _, _ = _rms(2, **env_kw)
    rms_wrong, log, _ = _rms(2, agent_kw={"params": ArmParams()}, **env_kw)
    assert np.all(rms_true < TOL_M), rms_true
    assert np.all(rms_wrong > 10 * TOL_M), rms_wrong
    assert np.all(log.column("ff_saturated_steps") == 0)  # the miss is the model, not the bound


def test_starts_with_the_env_observer_steady_state():
    """At the first sample of the rest-to-rest law, ``tau_id`` is the holding torque and the Q filter
    starts steady on it, so ``tau_ff(0)`` is zero with ``zoh="start"`` (DOB on), even with an
    external torque and Coulomb friction; without DOB it is the whole holding torque."""
    env = gym.make(dolc_gym.ENV_ID, scenario="payload+coulomb+external")
    agent = OracleFeedforward.from_env(env, zoh="start")
    _, info = env.reset(seed=3)
    agent.begin_trial(info)
    real = env.unwrapped.realisation
    q0 = env.unwrapped.reference["q_d"][0]
    hold = gravity(real.params, q0) + friction(real.params, np.zeros(2)) - real.tau_ext[0]
    assert np.abs(hold).max() > 10.0
    np.testing.assert_allclose(agent.feedforward_sim[0], 0.0, atol=1e-9)

    env2 = gym.make(dolc_gym.ENV_ID, scenario="payload+coulomb+external", dob=False)
    agent2 = OracleFeedforward.from_env(env2, zoh="start")
    _, info2 = env2.reset(seed=3)
    agent2.begin_trial(info2)
    np.testing.assert_allclose(agent2.feedforward_sim[0], hold, rtol=1e-12, atol=1e-12)


def test_first_sample_takes_the_reset_measurement_on_the_constant_law():
    """Constant law from rest: the reference starts moving (dq_d(0) != 0) but the reset measures
    dq = 0, and the oracle feeds that zero to Q Pn^-1 at t = 0, as the env's observer gets it. Its
    output then stays 0 (zero state, zero input), so with zoh="start" tau_ff(0) is (1 - Q)[tau_id]
    at its first sample: (1 - D_Q) (tau_id(0) - hold), with the Q filter steady on the holding torque
    and Tustin's direct term D_Q = a / (2 + a), a = 2 pi 100 Hz x 1 ms (docs/oracle.md)."""
    env = gym.make(dolc_gym.ENV_ID, time_law="constant")
    agent = OracleFeedforward.from_env(env, zoh="start")
    _, info = env.reset(seed=0)
    ref, real = env.unwrapped.reference, env.unwrapped.realisation
    assert np.all(np.asarray(info["dq_meas"]) == 0.0) and np.all(np.abs(ref["dq_d"][0]) > 0.2)
    agent.begin_trial(info)
    q0, dq0, ddq0 = ref["q_d"][0], ref["dq_d"][0], ref["ddq_d"][0]
    tau_id0 = inverse_dynamics(real.params, q0, dq0, ddq0) - real.tau_ext[0]
    hold = gravity(real.params, q0) + friction(real.params, np.zeros(2)) - real.tau_ext[0]
    a = 2.0 * np.pi * 100.0 * 1e-3
    np.testing.assert_allclose(agent.feedforward_sim[0], (1.0 - a / (2.0 + a)) * (tau_id0 - hold), rtol=1e-9)


def test_zoh_average_and_midpoint_beat_start():
    """Holding the step-averaged (or midpoint) torque leaves a much smaller zero-order-hold residual
    than holding the value at the step's start."""
    err = {z: _rms(1, agent_kw={"zoh": z})[0][0] for z in ("start", "midpoint", "average")}
    assert err["average"] < 0.3 * err["start"], err
    assert err["midpoint"] < 0.3 * err["start"], err


def test_frame_skip_is_handled_by_block_averaging():
    """``frame_skip=2``: each action is the mean of the frame_skip-1 oracle's per-step feed-forward
    over the two simulation steps it is held for, and tracking stays below 0.1 mm."""
    env1 = gym.make(dolc_gym.ENV_ID)
    a1 = OracleFeedforward.from_env(env1)
    a1.begin_trial(env1.reset(seed=0)[1])
    rms, _log, a2 = _rms(2, frame_skip=2)
    assert a2.feedforward.shape == (1000, 2)
    np.testing.assert_allclose(a2.feedforward, a1.feedforward_sim.reshape(1000, 2, 2).mean(axis=1), atol=1e-12)
    assert np.all(rms < TOL_M), rms


def test_frame_skip_mismatch_is_refused():
    """An oracle built for one frame_skip refuses the reset info of a trial with another."""
    env1 = gym.make(dolc_gym.ENV_ID)
    env10 = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    agent = OracleFeedforward.from_env(env1)
    env1.reset(seed=0)
    _, info10 = env10.reset(seed=0)
    with pytest.raises(ValueError, match="frame_skip"):
        agent.begin_trial(info10)


def test_continuous_mode_carries_the_filter_states():
    """``reset_mode="continuous"``, constant law: trial 1 starts at rest behind a moving reference
    (> 0.1 mm), later trials continue the motion and, with the observer states carried over, track
    below 0.1 mm; an oracle that restarts its filters at rest every trial does clearly worse."""
    env_kw = {"time_law": "constant", "reset_mode": "continuous"}
    rms, _, _ = _rms(3, **env_kw)
    assert rms[0] > TOL_M
    assert np.all(rms[1:] < TOL_M), rms

    class NoCarry(OracleFeedforward):
        def begin_trial(self, info):
            self._carry = None
            super().begin_trial(info)

    env = gym.make(dolc_gym.ENV_ID, **env_kw)
    log = run_trials(env, NoCarry.from_env(env), 2, seed=0)
    assert log.column("cartesian_rms_m")[1] > 10 * TOL_M


def test_sensor_noise_compensation():
    """With ``compensate_measurements`` the oracle also cancels the loop's response to the trial's
    (known) measurement noise: below 0.1 mm given room in the action bound; the default oracle
    leaves that response to the loop and misses 0.1 mm."""
    kw = {"scenario": "sensor_noise", "action_limit_nm": 1e4}
    rms_comp, _log, _ = _rms(2, agent_kw={"compensate_measurements": True}, **kw)
    rms_plain, _, _ = _rms(2, **kw)
    assert np.all(rms_comp < TOL_M), rms_comp
    assert np.all(rms_plain > TOL_M), rms_plain


def test_protocol_errors():
    """Bad settings and out-of-order calls raise clear errors."""
    env = gym.make(dolc_gym.ENV_ID)
    with pytest.raises(ValueError, match="zoh"):
        OracleFeedforward.from_env(env, zoh="end")
    with pytest.raises(TypeError):
        OracleFeedforward(object())
    agent = OracleFeedforward.from_env(env)
    with pytest.raises(RuntimeError):
        agent.act(np.zeros(14), {})
    _, info = env.reset(seed=0)
    agent.begin_trial(info)
    assert agent.act(np.zeros(14), info).shape == (2,)
    assert agent.config()["zoh"] == "average"

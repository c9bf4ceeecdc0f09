"""Property tests (hypothesis) of the environment's invariants, over random settings, actions and seeds.

* clipping is reported: an action beyond the bound is clipped to it and flagged on that joint, one within
  it is applied as it is and not flagged; the trial's count is the number of flagged steps;
* the reward is the RMS: over a trial, ``sqrt(-mean per-simulation-step reward)`` mm is ``cartesian_rms_m``;
* the native vector env equals single envs for random arm parameters, scenarios, actions and seeds;
* an agent checkpoint round trip keeps the learning memory bit for bit and the agent acts identically;
* no metric, observation or reward is ever NaN, whatever the limits and actions (first-step divergence
  included).

Each property runs a few (10-25) examples on short trials so the file takes seconds.
"""

import math
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import assume, event, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import dolc_gym  # noqa: E402
from baselines import RepetitiveLearningController, run_trials, run_trials_vector  # noqa: E402
from dolc_gym.physics import ArmParams  # noqa: E402

FEW = settings(max_examples=20, deadline=None)
SCENARIOS = ("nominal", "payload", "coulomb", "external", "nonrepeating", "sensor_noise", "payload+coulomb",
             "param_shift")
seeds = st.integers(0, 2**31 - 1)
bound = st.floats(1.0, 200.0, allow_nan=False)


def _scalar_metrics(m):
    return {k: v for k, v in m.items() if np.ndim(v) == 0}


def _float_values(m):
    out = []
    for v in m.values():
        a = np.asarray(v)
        if a.dtype.kind == "f":
            out.extend(a.ravel().tolist())
    return out


# -- clipping is reported -------------------------------------------------------------------------------
@FEW
@given(limits=st.tuples(bound, bound), ratios=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)), seed=seeds,
       n_steps=st.integers(1, 4))
def test_clipping_is_reported_per_joint(limits, ratios, seed, n_steps):
    """Action a_j = ratio_j * limit_j: beyond the bound (|ratio| > 1) the joint is flagged and tau_ff is the
    bound with a's sign; within it (|ratio| <= 1) it is not flagged and tau_ff is a exactly."""
    env = gym.make(dolc_gym.ENV_ID, action_limit_nm=list(limits), frame_skip=10, max_joint_error_rad=None,
                   max_joint_velocity_rad_s=None)
    env.reset(seed=seed)
    a = np.array([ratios[0] * limits[0], ratios[1] * limits[1]])
    beyond = np.abs(a) > np.asarray(limits)
    for _ in range(n_steps):
        _, _, terminated, _, info = env.step(a)
        np.testing.assert_array_equal(info["ff_saturated"], beyond)
        expected = np.where(beyond, np.sign(a) * np.asarray(limits), a)
        assert info["tau_ff"].tolist() == expected.tolist()
        if terminated:
            break


@FEW
@given(limit=bound, amp=st.floats(0.0, 2.5), freq=st.integers(1, 5), seed=seeds)
def test_clipped_step_count_is_the_trial_metric(limit, amp, freq, seed):
    """Over a whole trial of a sinusoid of amplitude amp * limit, trial_metrics['ff_saturated_steps'] is the
    number of agent steps flagged (any joint), and the flags agree with |a| > limit step by step."""
    env = gym.make(dolc_gym.ENV_ID, action_limit_nm=limit, frame_skip=40)
    env.reset(seed=seed)
    flagged = k = 0
    while True:
        a = amp * limit * np.array([math.sin(2 * math.pi * freq * k / 50), math.cos(2 * math.pi * freq * k / 50)])
        _, _, terminated, truncated, info = env.step(a)
        np.testing.assert_array_equal(info["ff_saturated"], np.abs(a) > limit)
        flagged += bool(info["ff_saturated"].any())
        k += 1
        if terminated or truncated:
            break
    assert info["trial_metrics"]["ff_saturated_steps"] == flagged


# -- the reward is the RMS ----------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(kind=st.sampled_from(["constant", "sine"]), amp=st.tuples(st.floats(-30, 30), st.floats(-30, 30)),
       freq=st.floats(0.25, 5.0), scenario=st.sampled_from(SCENARIOS), seed=seeds,
       time_law=st.sampled_from(["smooth", "constant"]))
def test_mean_reward_is_the_cartesian_rms(kind, amp, freq, scenario, seed, time_law):
    """With reward_source='true': sqrt(-mean per-simulation-step reward) x 1 mm == trial_metrics['cartesian_rms_m']
    (1e-9 relative); the agent's reward at frame_skip 10 is the mean over its 10 simulation steps, so the per-step
    mean is the mean of the agent rewards weighted by their simulation steps. (The default measured reward, the
    measured angles' tip error, is checked in tests/test_protocol.py.)"""
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10, scenario=scenario, time_law=time_law, reward_source="true")
    env.reset(seed=seed)
    amp = np.asarray(amp)
    total = 0.0
    done_steps = k = 0
    while True:
        t = k * env.unwrapped.control_dt
        a = amp if kind == "constant" else amp * math.sin(2 * math.pi * freq * t)
        _, reward, terminated, truncated, info = env.step(np.asarray(a, dtype=np.float64))
        n = info["step"] - done_steps
        done_steps = info["step"]
        total += info["reward_terms"]["tracking"] * n
        k += 1
        if terminated or truncated:
            break
    assume(not terminated)  # (bounded actions practically never diverge)
    event(f"{scenario}, {time_law}")
    assert reward == info["reward_terms"]["tracking"] and done_steps == 2000
    m = info["trial_metrics"]
    assert m["n_samples"] == done_steps
    rms = math.sqrt(-total / done_steps) * 1e-3
    assert rms == pytest.approx(m["cartesian_rms_m"], rel=1e-9)


# -- the vector env equals single envs ----------------------------------------------------------------------
@st.composite
def arm_params(draw, l1, l2):
    """Valid arm parameters around Table 1 with links l1, l2 (m)."""
    f = lambda lo, hi: draw(st.floats(lo, hi))  # noqa: E731
    return ArmParams(m1=f(2.0, 20.0), m2=f(2.0, 20.0), I1=f(0.05, 0.5), I2=f(0.05, 0.5), l1=l1, l2=l2,
                     lg1=f(0.0, 1.0) * l1, lg2=f(0.0, 1.0) * l2, b1=f(0.0, 3.0), b2=f(0.0, 3.0),
                     g=draw(st.sampled_from([0.0, 9.81])), fc1=f(0.0, 3.0), fc2=f(0.0, 3.0), fs1=f(0.0, 3.0),
                     fs2=f(0.0, 3.0), vs=f(0.01, 0.5), v_eps=f(0.001, 0.1))


#: a batch of 1-4 arms: one pair of link lengths (the batch shares one reference), that reaches the circle
batches = st.tuples(st.floats(0.45, 0.6), st.floats(0.45, 0.6)).flatmap(
    lambda ls: st.lists(arm_params(*ls), min_size=1, max_size=4))


@settings(max_examples=15, deadline=None)
@given(params=batches, scenario=st.sampled_from(SCENARIOS), seed=seeds,
       scale=st.floats(0.0, 30.0), frame_skip=st.sampled_from([50, 100, 200]))
def test_vector_env_equals_single_envs(params, scenario, seed, scale, frame_skip):
    """Sub-env i of make_vec(params=[...]) seeded with s reproduces a single env with params[i] seeded with
    s + i (all arms of a batch share their link lengths: one reference): observations, rewards, end flags and trial metrics, over a trial of random actions."""
    n = len(params)
    kw = {"scenario": scenario, "frame_skip": frame_skip}
    steps = 2000 // frame_skip
    actions = np.random.default_rng(seed).normal(scale=scale, size=(steps, n, 2))
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", params=params, **kw)
    obs, _ = venv.reset(seed=seed)
    vo, vr, vend, vmetrics = [obs], [], [None] * n, [None] * n
    for t in range(steps):
        obs, r, te, tr, info = venv.step(actions[t])
        vo.append(obs)
        vr.append(r)
        for i in np.flatnonzero(info.get("_trial_metrics", np.zeros(n, bool))):
            vend[i] = (t, bool(te[i]), bool(tr[i]))
            vmetrics[i] = {k: np.asarray(v)[i] for k, v in info["trial_metrics"].items()}
        if all(e is not None for e in vend):
            break
    venv.close()
    for i, p in enumerate(params):
        env = gym.make(dolc_gym.ENV_ID, params=p, **kw)
        so, _ = env.reset(seed=seed + i)
        np.testing.assert_allclose(vo[0][i], so, rtol=1e-12, atol=1e-12)
        for t in range(steps):
            so, sr, ste, stru, sinfo = env.step(actions[t, i])
            np.testing.assert_allclose(vo[t + 1][i], so, rtol=1e-12, atol=1e-12)
            assert vr[t][i] == pytest.approx(sr, rel=1e-12, abs=1e-12)
            if ste or stru:
                break
        assert vend[i] == (t, bool(ste), bool(stru))
        for k, v in sinfo["trial_metrics"].items():
            np.testing.assert_allclose(vmetrics[i][k], v, rtol=1e-12, atol=1e-15, err_msg=k)
        env.close()


# -- checkpoint round trip ----------------------------------------------------------------------------
@settings(max_examples=12, deadline=None)
@given(kl=st.tuples(st.floats(0.0, 40.0), st.floats(0.0, 40.0)), mode=st.sampled_from(["repetitive", "ilc"]),
       filt=st.one_of(st.none(), st.floats(2.0, 30.0)), forgetting=st.floats(0.0, 0.5),
       scenario=st.sampled_from(SCENARIOS), seed=seeds, trials=st.integers(1, 2), batch=st.integers(0, 3))
def test_learning_controller_checkpoint_round_trip(kl, mode, filt, forgetting, scenario, seed, trials, batch):
    """A RepetitiveLearningController after a trial or two (single env, or a batch of ``batch`` arms): save
    then load gives the memory bit for bit (values, dtype, shape) and the same settings, and the loaded agent's
    next trial equals the original's exactly."""
    make = lambda: RepetitiveLearningController(kl=kl, mode=mode, memory_filter_hz=filt,  # noqa: E731
                                                forgetting=forgetting)
    kw = {"scenario": scenario, "frame_skip": 10}
    agent = make()

    def play(a, n, s):
        if batch:
            venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=batch, vectorization_mode="vector_entry_point",
                                autoreset_mode="disabled", **kw)
            return [log.metrics for log in run_trials_vector(venv, a, n, seed=s)]
        return [run_trials(gym.make(dolc_gym.ENV_ID, **kw), a, n, seed=s).metrics]

    play(agent, trials, seed)
    with tempfile.TemporaryDirectory() as d:
        path = agent.save(Path(d) / "rlc.npz")
        loaded = RepetitiveLearningController.load(path)
    assert loaded.memory.dtype == agent.memory.dtype and loaded.memory.shape == agent.memory.shape
    assert loaded.memory.tobytes() == agent.memory.tobytes()
    assert loaded.config() == agent.config()
    a, b = agent.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].tobytes() == b[k].tobytes() and a[k].dtype == b[k].dtype, k
        else:
            assert a[k] == b[k], k
    nxt_a, nxt_b = play(agent, 1, seed + 1), play(loaded, 1, seed + 1)
    for ma, mb in zip(nxt_a, nxt_b):
        assert [m["cartesian_rms_m"] for m in ma] == [m["cartesian_rms_m"] for m in mb]
    assert agent.memory.tobytes() == loaded.memory.tobytes()


# -- metrics are never NaN ----------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(action_limit=st.one_of(st.none(), st.floats(0.5, 300.0)),
       max_err=st.one_of(st.none(), st.floats(1e-9, 1.0)), max_vel=st.one_of(st.none(), st.floats(1e-6, 50.0)),
       a=st.tuples(st.floats(-1e12, 1e12), st.floats(-1e12, 1e12)), noise=st.floats(0.0, 1e6),
       frame_skip=st.sampled_from([10, 100, 1000]), scenario=st.sampled_from(SCENARIOS), seed=seeds,
       dob=st.booleans())
@example(action_limit=None, max_err=None, max_vel=None, a=(1e12, -1e12), noise=0.0, frame_skip=10,
         scenario="nominal", seed=0, dob=True)  # non-finite state at the first simulation step
@example(action_limit=None, max_err=1e-9, max_vel=None, a=(1e5, 0.0), noise=0.0, frame_skip=1000,
         scenario="sensor_noise", seed=1, dob=False)  # beyond the error bound at the first step
@example(action_limit=0.5, max_err=None, max_vel=None, a=(1e12, 1e12), noise=0.0, frame_skip=100,
         scenario="payload+coulomb", seed=2, dob=True)  # clipped: no divergence
def test_metrics_are_never_nan(action_limit, max_err, max_vel, a, noise, frame_skip, scenario, seed, dob):
    """Whatever the limits (none, tiny, large) and actions (up to 1e12 N m: divergence at the first step),
    every observation, reward and trial metric is a number (no NaN, no inf); a trial that ends before its
    first sample says so (n_samples 0, diverged) and still reports finite errors."""
    env = gym.make(dolc_gym.ENV_ID, action_limit_nm=action_limit, max_joint_error_rad=max_err,
                   max_joint_velocity_rad_s=max_vel, frame_skip=frame_skip, scenario=scenario, dob=dob)
    rng = np.random.default_rng(seed)
    for trial in range(2):
        obs, _ = env.reset(seed=seed if trial == 0 else None)
        assert np.isfinite(obs).all()
        while True:
            act = np.asarray(a) + noise * rng.standard_normal(2)
            obs, reward, terminated, truncated, info = env.step(act)
            assert np.isfinite(obs).all() and math.isfinite(reward)
            if terminated or truncated:
                break
        m = info["trial_metrics"]
        values = _float_values(m)
        assert values and all(math.isfinite(v) for v in values), m
        assert m["diverged"] == terminated == info["diverged"]
        if m["n_samples"] == 0:
            assert terminated
        event("diverged before the first sample" if m["n_samples"] == 0 else
              "diverged" if terminated else "complete trial")


# -- a learner's numbers do not depend on its batch ----------------------------------------------------------
_BATCHABLE = sorted(k for k, c in __import__("baselines").CONTROLLERS.items() if not c.needs_env)


@settings(max_examples=8, deadline=None)
@given(key=st.sampled_from(_BATCHABLE), scenario=st.sampled_from(["nominal", "payload+coulomb", "nonrepeating"]),
       seed=st.integers(0, 10_000), batch=st.integers(2, 4))
@example(key="ilc_norm_opt", scenario="nominal", seed=0, batch=3)
def test_a_batched_learner_equals_the_same_learner_on_one_arm(key, scenario, seed, batch):
    """Seeds s..s+B-1 in one batch of the vector env give, bit for bit, the trials of each seed alone (issue 25
    item 7: norm-optimal ILC differed by ~1e-15 through a batched matrix product)."""
    from baselines import CONTROLLERS, run_trials_vector

    cls = CONTROLLERS[key]

    def logs(first, n):
        venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                            autoreset_mode="disabled", scenario=scenario, frame_skip=10)
        return [log.metrics for log in run_trials_vector(venv, cls(), 3, seed=first)]

    together = logs(seed, batch)
    for i in range(batch):
        np.testing.assert_equal(together[i], logs(seed + i, 1)[0])  # exact, arrays included

"""The paper's repetitive learning controller (eq. 16-17), checkpoints and the runner."""

import gymnasium as gym
import numpy as np
import pytest
from scipy import signal

import dolc_gym
from baselines import CheckpointError, RepetitiveLearningController, ZeroFeedforward, run_trials
from baselines.filters import zero_phase_lowpass

INFO = {"steps_per_trial": 3, "control_dt_s": 0.1, "period_s": 0.3, "reset_mode": "identical"}


def obs_with(e, de):
    """An observation vector with the given e and de (other entries irrelevant to the learner)."""
    o = np.full(14, 99.0)
    o[0:2], o[2:4] = e, de
    return o


R1 = [([0.1, -0.2], [0.3, 0.0]), ([0.0, 0.1], [0.2, 0.2]), ([-0.1, 0.0], [0.0, -0.4])]
R2 = [([0.05, 0.0], [0.0, 0.1]), ([0.0, 0.0], [0.1, -0.1]), ([0.2, 0.2], [0.0, 0.0])]


def play(agent, trial):
    """Feed one synthetic trial; return the actions."""
    agent.begin_trial(INFO)
    acts = [agent.act(obs_with(e, de), {}) for e, de in trial]
    agent.end_trial(obs_with([0, 0], [0, 0]), {})
    return np.array(acts)


def test_eq16_literal_update_by_hand():
    """Eq. 16 literally: trial 1 applies Kl r; trial 2 applies Kl r1 + Kl r2 at each time index."""
    agent = RepetitiveLearningController(kl=(2.0, 3.0))
    a1 = play(agent, R1)
    # r = e + de, by hand: (0.4, -0.2), (0.2, 0.3), (-0.1, -0.4)
    np.testing.assert_allclose(a1, [[0.8, -0.6], [0.4, 0.9], [-0.2, -1.2]], atol=1e-15)
    a2 = play(agent, R2)
    # r2 = (0.05, 0.1), (0.1, -0.1), (0.2, 0.2)
    np.testing.assert_allclose(a2, [[0.9, -0.3], [0.6, 0.6], [0.2, -0.6]], atol=1e-15)


def test_ilc_form_update_by_hand():
    """Previous-trial form: trial 1 applies zero, trial 2 applies Kl r1, trial 3 Kl (r1 + r2)."""
    agent = RepetitiveLearningController(kl=(2.0, 3.0), mode="ilc")
    np.testing.assert_array_equal(play(agent, R1), 0.0)
    np.testing.assert_allclose(play(agent, R2), [[0.8, -0.6], [0.4, 0.9], [-0.2, -1.2]], atol=1e-15)
    np.testing.assert_allclose(play(agent, R1), [[0.9, -0.3], [0.6, 0.6], [0.2, -0.6]], atol=1e-15)


def test_forgetting_factor():
    """With forgetting 0.5 the memory is halved between trials."""
    agent = RepetitiveLearningController(kl=(2.0, 3.0), forgetting=0.5)
    play(agent, R1)
    np.testing.assert_allclose(agent.memory, 0.5 * np.array([[0.8, -0.6], [0.4, 0.9], [-0.2, -1.2]]))


@pytest.mark.parametrize("periodic", [False, True])
def test_memory_filter_is_zero_phase_lowpass(periodic):
    """The memory filter keeps a 2 Hz wave (gain ~1, no shift) and removes a 200 Hz one (>100x)."""
    t = np.arange(2000) * 1e-3
    slow = np.sin(2 * np.pi * 2 * t)
    fast = np.sin(2 * np.pi * 200 * t)
    x = np.stack([slow + fast, 3.0 + 0 * t], axis=1)
    y = zero_phase_lowpass(x, 20.0, 1e-3, periodic=periodic)
    mid = slice(200, 1800)  # away from the trial edges for the non-periodic filter
    np.testing.assert_allclose(y[mid, 0], slow[mid], atol=5e-3)
    np.testing.assert_allclose(y[mid, 1], 3.0, atol=1e-9)
    with pytest.raises(ValueError, match="cutoff"):
        zero_phase_lowpass(x, 600.0, 1e-3, periodic=periodic)


def test_trial_filter_is_gustafssons_forward_backward():
    """Non-periodic: scipy.signal.filtfilt(b, a, x, method="gust") to rounding, on a single memory,
    along axis -2 of a batch and on a record of 5 samples; a batch gives each memory's bits filtered
    alone; and Gustafsson's defining property holds: filtering the time-reversed record gives the
    reversed result (odd padding, SciPy's default, does not)."""
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=(400, 2)), axis=0)
    b, a = signal.butter(2, 20.0, fs=1e3)
    y = zero_phase_lowpass(x, 20.0, 1e-3, periodic=False)
    tol = 1e-12 * np.abs(x).max()
    np.testing.assert_allclose(y, signal.filtfilt(b, a, x, axis=0, method="gust"), rtol=0, atol=tol)
    batch = np.stack([x, -2.0 * x[::-1], x[:, ::-1]])
    yb = zero_phase_lowpass(batch, 20.0, 1e-3, periodic=False, axis=-2)
    np.testing.assert_allclose(yb, signal.filtfilt(b, a, batch, axis=-2, method="gust"), rtol=0, atol=3 * tol)
    for k in range(3):
        assert np.array_equal(yb[k], zero_phase_lowpass(batch[k], 20.0, 1e-3, periodic=False))
    short = x[:5]
    np.testing.assert_allclose(zero_phase_lowpass(short, 20.0, 1e-3, periodic=False),
                               signal.filtfilt(b, a, short, axis=0, method="gust"), rtol=0, atol=tol)
    np.testing.assert_allclose(zero_phase_lowpass(x[::-1], 20.0, 1e-3, periodic=False)[::-1], y, rtol=0, atol=tol)
    odd = signal.filtfilt(b, a, x[::-1], axis=0)[::-1] - signal.filtfilt(b, a, x, axis=0)
    assert np.abs(odd).max() > 1e-3 * np.abs(x).max()


def test_bad_arguments_raise():
    """Invalid gains, modes, filter and forgetting settings raise ValueError naming them."""
    for kw, match in (({"kl": -1.0}, "kl"), ({"kl": (1, 2, 3)}, "kl"), ({"mode": "x"}, "mode"),
                      ({"memory_filter_hz": 0.0}, "memory_filter_hz"), ({"forgetting": 1.0}, "forgetting")):
        with pytest.raises(ValueError, match=match):
            RepetitiveLearningController(**kw)
    agent = RepetitiveLearningController()
    with pytest.raises(RuntimeError, match="begin_trial"):
        agent.act(np.zeros(14), {})


def test_learning_converges_on_default_task():
    """Sec. 4: 20 trials of the default (smooth) task: monotone decrease, >= 8x, below 1 mm."""
    env = gym.make(dolc_gym.ENV_ID)
    rms = run_trials(env, RepetitiveLearningController(), 20, seed=0).column("cartesian_rms_m")
    assert np.all(np.diff(rms) < 0), rms
    assert rms[0] / rms[-1] >= 8.0
    assert rms[-1] < 1e-3


def test_first_trial_is_better_than_feedback_alone_and_ilc_form_starts_at_zero_ff():
    """Trial 1: eq. 16 literally acts as extra feedback (Kl r); the ILC form equals zero feed-forward."""
    env = gym.make(dolc_gym.ENV_ID)
    zero = run_trials(env, ZeroFeedforward(), 1).column("cartesian_rms_m")[0]
    lit = run_trials(env, RepetitiveLearningController(), 1).column("cartesian_rms_m")[0]
    ilc = run_trials(env, RepetitiveLearningController(mode="ilc"), 1).column("cartesian_rms_m")[0]
    assert lit < zero and ilc == zero


def test_constant_law_memory_grows_near_start():
    """Constant law: the rest-start mismatch makes the memory near t = 0 grow every trial."""
    env = gym.make(dolc_gym.ENV_ID, time_law="constant")
    agent = RepetitiveLearningController()
    size = []
    for _ in range(6):
        run_trials(env, agent, 1)
        size.append(np.abs(agent.memory[:20]).mean())
    assert np.all(np.diff(size) > 0), size


def test_memory_filter_keeps_long_run_stable_short():
    """With the 20 Hz memory filter, 80 trials (past the unfiltered optimum) stay converged."""
    env = gym.make(dolc_gym.ENV_ID)
    log = run_trials(env, RepetitiveLearningController(memory_filter_hz=20.0), 80)
    rms = log.column("cartesian_rms_m")
    assert not log.diverged and rms[-1] < 2e-5 and rms[-1] <= 1.5 * rms[40:].min()


@pytest.mark.slow
def test_long_run_filtered_stable_unfiltered_drifts():
    """300 trials: filtered stays below 0.02 mm; unfiltered rises >10x above its best (known behaviour)."""
    env = gym.make(dolc_gym.ENV_ID)
    filt = run_trials(env, RepetitiveLearningController(memory_filter_hz=20.0), 300).column("cartesian_rms_m")
    raw = run_trials(env, RepetitiveLearningController(), 300).column("cartesian_rms_m")
    assert np.max(filt[100:]) < 2e-5
    assert raw[-1] > 10 * raw.min()


def test_save_load_round_trip_gives_identical_trials(tmp_path):
    """A saved and reloaded controller continues exactly like the original, bit for bit."""
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    agent = RepetitiveLearningController(memory_filter_hz=20.0)
    run_trials(env, agent, 3)
    path = agent.save(tmp_path / "rlc.npz")
    loaded = RepetitiveLearningController.load(path)
    assert loaded.config() == agent.config() and loaded.trials_seen == 3
    a = run_trials(env, agent, 2, seed=5).column("cartesian_rms_m")
    b = run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=10), loaded, 2, seed=5).column("cartesian_rms_m")
    assert a.tobytes() == b.tobytes()


def test_corrupt_and_mismatched_checkpoints_are_rejected(tmp_path):
    """Garbage, truncated, wrong-class and wrong-shape files raise CheckpointError; wrong timing ValueError."""
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    agent = RepetitiveLearningController()
    run_trials(env, agent, 1)
    good = agent.save(tmp_path / "good.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a checkpoint at all")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    other = ZeroFeedforward().save(tmp_path / "zero.npz")
    for path, match in ((garbage, "not a readable"), (truncated, "not a readable"), (other, "ZeroFeedforward")):
        with pytest.raises(CheckpointError, match=match):
            RepetitiveLearningController.load(path)
    with np.load(good) as d:
        files = {k: d[k] for k in d.files}
    files["memory"] = files["memory"][:-1]
    bad_shape = tmp_path / "bad_shape.npz"
    np.savez(bad_shape, **files)
    with pytest.raises(CheckpointError, match="steps"):
        RepetitiveLearningController.load(bad_shape)
    files["memory"] = np.full((200, 2), np.nan)
    nan_file = tmp_path / "nan.npz"
    np.savez(nan_file, **files)
    with pytest.raises(CheckpointError, match="non-finite"):
        RepetitiveLearningController.load(nan_file)
    loaded = RepetitiveLearningController.load(good)
    with pytest.raises(ValueError, match="steps"):
        run_trials(gym.make(dolc_gym.ENV_ID, frame_skip=1), loaded, 1)


def test_runner_log_is_reproducible_and_complete():
    """Same seed, same numbers; series on request with one row per sample; argument checks."""
    kw = {"scenario": "nonrepeating+sensor_noise", "frame_skip": 5}
    a = run_trials(gym.make(dolc_gym.ENV_ID, **kw), RepetitiveLearningController(), 3, seed=1, record_series=True)
    b = run_trials(gym.make(dolc_gym.ENV_ID, **kw), RepetitiveLearningController(), 3, seed=1, progress=True)
    assert a.column("cartesian_rms_m").tobytes() == b.column("cartesian_rms_m").tobytes()
    assert len(a.series) == 3 and a.series[0]["x_err"].shape == (2001, 2) and not b.series
    rms = np.sqrt(np.mean(np.sum(a.series[2]["x_err"][1:] ** 2, axis=1)))
    assert rms == pytest.approx(a.metrics[2]["cartesian_rms_m"], rel=1e-12)
    assert set(a.rows()[0]) >= {"trial", "cartesian_rms_m", "joint_rms_rad_1", "torque_rms_nm_2", "diverged"}
    with pytest.raises(ValueError, match="n_trials"):
        run_trials(gym.make(dolc_gym.ENV_ID), ZeroFeedforward(), 0)


def test_diverged_trial_restores_memory_and_runner_continues():
    """A diverged trial leaves the memory as it was at the trial's start; the runner goes on."""
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10, dob=False, gains={"kp": 0.0, "kv": 0.0})
    agent = RepetitiveLearningController(kl=(50.0, 50.0))
    first = run_trials(env, agent, 1, seed=0)
    assert not first.diverged  # a poor but bounded trial...
    before = agent.memory.copy()
    log = run_trials(env, agent, 2, seed=0)  # ...whose memory makes the next one run away
    assert all(m["diverged"] for m in log.metrics)
    assert log.metrics[0]["n_samples"] == log.metrics[1]["n_samples"] < 2000
    np.testing.assert_array_equal(agent.memory, before)

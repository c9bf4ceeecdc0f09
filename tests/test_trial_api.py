"""One trial at a time without the env (issue 22, item 4): a learner driven from a recorded trial file
(baselines/recorded.py) ends with the memory the env-driven run leaves, bit for bit, and acts the
same in the next trial."""

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym  # noqa: F401  (registers the env)
from baselines import CONTROLLERS, run_trials
from baselines.recorded import RecordedTrial, record_trial, replay

LEARNERS = ["rlc", "ilc_d", "ilc_pd_q", "ilc_norm_opt", "ilc_constrained", "ilc_gradient"]


def _env(**kw):
    return gym.make("dolc_gym/TwoLinkDOB-v0", protocol="hardware", scenario="payload+coulomb", **kw)


@pytest.mark.parametrize("key", LEARNERS)
def test_recorded_trial_drives_the_learner_as_the_env_does(key, tmp_path):
    cls = CONTROLLERS[key]
    # the env-driven run: the benchmark's runner, two trials on one plant
    env_agent, env_a = cls(), _env(record=True)
    run_trials(env_a, env_agent, 1, seed=0)
    memory_after_1 = env_agent.memory.copy()
    run_trials(env_a, env_agent, 1, seed=None, record_series=True)
    applied_2 = env_a.unwrapped.trial_series()["tau_ff"][1:]  # what the plant applied in trial 2, steps 0..n-1

    # the "arm": the same plant and seed, run by the controller that records (it plays the hardware)
    arm_agent, arm = cls(), _env()
    rec1 = record_trial(arm, arm_agent, seed=0)
    path = rec1.save(tmp_path / "trial1.npz")
    rec2 = record_trial(arm, arm_agent)
    assert arm.unwrapped.ledger.executions == 2

    # the learner off the env, fed from the file only
    offline = cls()
    actions_1 = replay(offline, path)
    assert offline.memory.tobytes() == memory_after_1.tobytes()
    assert actions_1.tobytes() == rec1.actions.tobytes()
    actions_2 = replay(offline, RecordedTrial.load(rec2.save(tmp_path / "trial2.npz")))
    assert actions_2.tobytes() == rec2.actions.tobytes()
    assert actions_2.tobytes() == applied_2.tobytes()  # the torques the env-driven learner applied
    assert offline.memory.tobytes() == env_agent.memory.tobytes()
    assert offline.trials_seen == env_agent.trials_seen == 2
    assert np.abs(actions_2).max() > 0.1  # it learnt something worth comparing


def test_recorded_file_is_plain_arrays_and_json(tmp_path):
    env = _env()
    rec = record_trial(env, CONTROLLERS["rlc"](), seed=0)
    path = rec.save(tmp_path / "t.npz")
    with zipfile.ZipFile(path) as zf:
        assert sorted(zf.namelist()) == ["__meta_json__.npy", "actions.npy", "observations.npy"]
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["__meta_json__"].tobytes().decode())
        assert z["observations"].shape == (2001, 14) and z["actions"].shape == (2000, 2)
    assert meta["reset_info"]["steps_per_trial"] == 2000 and meta["reset_info"]["control_dt_s"] == 0.001
    # only what a controller measures at a trial's end; the true-position metrics are withheld
    assert set(meta["final_info"]["trial_metrics"]) == {"diverged", "ff_saturated_steps", "torque_saturated_steps",
                                                        "n_samples"}
    back = RecordedTrial.load(path)
    assert back.observations.tobytes() == rec.observations.tobytes()
    assert back.reset_info == meta["reset_info"]


def test_loading_refuses_other_files(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, observations=np.zeros((3, 14)))
    with pytest.raises(ValueError, match="not a recorded trial"):
        RecordedTrial.load(bad)
    with pytest.raises(ValueError, match="n \\+ 1 samples"):
        RecordedTrial({}, np.zeros((3, 14)), np.zeros((3, 2)))


def test_constrained_ilc_from_a_recording_where_its_qp_binds():
    """ilc_constrained with the clip binding (20 N m): its OSQP path, warm-started, replays bit for bit."""
    pytest.importorskip("osqp")
    cls = CONTROLLERS["ilc_constrained"]
    arm = _env(action_limit_nm=20.0)
    arm_agent, offline = cls.build(arm), cls(u_max_nm=20.0)
    for k in range(3):
        rec = record_trial(arm, arm_agent, seed=0 if k == 0 else None)
        assert replay(offline, rec).tobytes() == rec.actions.tobytes()
        assert offline.memory.tobytes() == arm_agent.memory.tobytes()
    assert arm_agent.last_solve["qp_solves"] >= 1 and np.abs(offline.memory).max() == 20.0

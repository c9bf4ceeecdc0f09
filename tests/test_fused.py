"""The fused path (agents' per-step work inside the compiled loop) equals the step API bit for bit."""

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym
from baselines import (
    DTypeILC,
    NormOptimalILC,
    PDTypeILC,
    RepetitiveLearningController,
    ZeroFeedforward,
    run_trials_vector,
)
from baselines.simple import NominalFeedforward


def venv(n, **kw):
    return gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", **kw)


def flat(logs):
    return [[{k: np.asarray(v).tolist() for k, v in m.items()} for m in log.metrics] for log in logs]


LEARNERS = {
    "rlc": lambda: RepetitiveLearningController(),
    "rlc_ilc": lambda: RepetitiveLearningController(mode="ilc"),
    "rlc_filtered": lambda: RepetitiveLearningController(memory_filter_hz=20.0, forgetting=0.01),
    "rlc_per_arm_kl": lambda: RepetitiveLearningController(kl=[[5.0, 5.0], [20.0, 10.0], [80.0, 40.0]]),
    "ilc_d": lambda: DTypeILC(),
    "ilc_pd_q": lambda: PDTypeILC(),
    "ilc_norm_opt": lambda: NormOptimalILC(),
    "zero": lambda: ZeroFeedforward(),
}


@pytest.mark.parametrize("name", list(LEARNERS))
@pytest.mark.parametrize("env_kw", [{"scenario": "nonrepeating+sensor_noise", "frame_skip": 10},
                                    {"scenario": "payload+coulomb", "frame_skip": 5, "reset_mode": "continuous"}])
def test_fused_equals_step_api(name, env_kw):
    """Every fusable learner: per-trial metrics and the learnt memory identical to the Gymnasium step API."""
    a, b = LEARNERS[name](), LEARNERS[name]()
    assert a.fused_plan() is None  # nothing to fuse before the first trial
    fused = run_trials_vector(venv(3, **env_kw), a, 3, seed=4, fused=True)
    step = run_trials_vector(venv(3, **env_kw), b, 3, seed=4, fused=False)
    assert flat(fused) == flat(step)
    if hasattr(a, "memory"):
        assert np.array_equal(a.memory, b.memory)


def test_fused_with_divergence_rolls_back_like_the_step_api():
    """A tight joint-error stop (0.02 rad; feedback + DOB alone reaches ~0.04 rad) ends trials early:
    the stops, the memory rollback and the metrics agree."""
    kw = {"frame_skip": 10, "max_joint_error_rad": 0.02}
    a, b = RepetitiveLearningController(), RepetitiveLearningController()
    fused = run_trials_vector(venv(2, **kw), a, 3, seed=0, fused=True)
    step = run_trials_vector(venv(2, **kw), b, 3, seed=0, fused=False)
    assert any(m["diverged"] and m["memory_restored"] for log in step for m in log.metrics)
    assert flat(fused) == flat(step) and np.array_equal(a.memory, b.memory)


def test_agents_without_a_plan_use_the_step_api():
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    ddq = env.unwrapped.reference["ddq_d"][:-1:10]
    agent = NominalFeedforward(ddq)
    logs = run_trials_vector(venv(2, frame_skip=10), agent, 1, seed=0)
    assert agent.fused_plan() is None and logs[0].metrics[0]["cartesian_rms_m"] < 0.02

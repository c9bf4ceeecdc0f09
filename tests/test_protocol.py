"""The protocol (docs/protocol.md): what a method may use of the plant, and every execution counted."""

import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym  # noqa: F401  (registers the env)
from baselines import RepetitiveLearningController, run_trials
from baselines.agent import Agent
from dolc_gym.protocol import TRUE_INFO_KEYS, ProtocolError, evaluation_copy, measured_info

ENV = "dolc_gym/TwoLinkDOB-v0"


def _play(env, action=np.zeros(2)):
    rewards, infos = [], []
    while True:
        _, r, te, tr, info = env.step(action)
        rewards.append(r)
        infos.append(info)
        if te or tr:
            return rewards, infos


@pytest.mark.parametrize("attempt", ["deepcopy", "pickle", "copy", "np_random", "set_np_random", "reseed",
                                     "realisation"])
def test_hardware_refuses_every_privilege(attempt):
    env = gym.make(ENV, protocol="hardware", scenario="sensor_noise")
    env.reset(seed=0)
    u = env.unwrapped
    do = {"deepcopy": lambda: copy.deepcopy(env), "pickle": lambda: pickle.dumps(u), "copy": lambda: copy.copy(u),
          "np_random": lambda: u.np_random, "set_np_random": lambda: setattr(u, "np_random", np.random.default_rng()),
          "reseed": lambda: env.reset(seed=0), "realisation": lambda: u.realisation}[attempt]
    with pytest.raises(ProtocolError, match="hardware protocol does not allow"):
        do()


def test_sim_allows_copies_and_counts_them_while_the_evaluator_is_not_counted():
    env = gym.make(ENV, protocol="sim")
    env.reset(seed=0)
    twin = copy.deepcopy(env)  # a privileged replay: counted on the original's ledger
    _play(twin)
    shadow = evaluation_copy(env)  # the evaluator's: not an execution
    _play(shadow)
    _play(env)
    ledger = env.unwrapped.ledger
    assert (ledger.executions, ledger.privileged) == (2, 1)
    assert shadow.unwrapped.ledger.shadow and shadow.unwrapped.ledger is not ledger


def test_vector_env_refuses_copies_and_reseeding_under_hardware():
    venv = gym.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point", protocol="hardware")
    venv.reset(seed=0)
    with pytest.raises(ProtocolError):
        copy.deepcopy(venv.unwrapped)
    with pytest.raises(ProtocolError):
        venv.reset(seed=3)


class _Peeker(Agent):
    """A test agent that holds the env and tries to replay the trial on a copy of it."""

    name = "peeker"

    def __init__(self, env):
        super().__init__()
        self.env = env
        self.seen: set[str] = set()

    def begin_trial(self, info):
        self.seen |= set(info)

    def act(self, obs, info):
        self.seen |= set(info)
        return np.zeros(2)

    def end_trial(self, obs, info):
        self.seen |= set(info) | set(info.get("trial_metrics", {}))
        copy.deepcopy(self.env)  # judge the next trial before running it


def test_a_peeking_agent_gets_a_clear_error_and_sees_only_measured_signals():
    env = gym.make(ENV, protocol="hardware")
    agent = _Peeker(env)
    with pytest.raises(ProtocolError, match="copying the plant"):
        run_trials(env, agent, 2, seed=0)
    assert not (agent.seen & (TRUE_INFO_KEYS - {"trial_metrics"})) and "cartesian_rms_m" not in agent.seen
    assert {"q_meas", "e", "r", "x_d", "diverged"} <= agent.seen
    # under sim the same agent may copy the plant (and see the true signals)
    sim = gym.make(ENV, protocol="sim")
    peek = _Peeker(sim)
    log = run_trials(sim, peek, 2, seed=0)
    assert {"q", "x", "cartesian_rms_m"} <= peek.seen and [m["executions"] for m in log.metrics] == [1, 2]


def test_measured_info_drops_the_true_entries_only():
    info = {"q": 1, "dq": 2, "x": 3, "tau_d": 4, "tau_ext": 5, "drawn": {}, "q_meas": 6, "x_d": 7, "tau": 8,
            "trial_metrics": {"cartesian_rms_m": 1e-3, "diverged": False, "ff_saturated_steps": 0}}
    v = measured_info(info)
    assert v == {"q_meas": 6, "x_d": 7, "tau": 8, "trial_metrics": {"diverged": False, "ff_saturated_steps": 0}}


def _fk(q, l1=0.5, l2=0.5):
    return np.array([l1 * math.cos(q[0]) + l2 * math.cos(q[0] + q[1]), l1 * math.sin(q[0]) + l2 * math.sin(q[0] + q[1])])


@pytest.mark.parametrize("source", ["measured", "true"])
def test_reward_is_the_tip_error_of_its_source(source):
    """reward = -(|fk(q_meas) - x_d| / 1 mm)^2 (measured) or -(|x - x_d| / 1 mm)^2 (true), per step (frame_skip 1),
    with the forward kinematics written out here from Table 1's link lengths."""
    env = gym.make(ENV, scenario="sensor_noise", reward_source=source)
    env.reset(seed=1)
    p = env.unwrapped.params
    rewards, infos = _play(env, np.array([5.0, -2.0]))
    for r, info in list(zip(rewards, infos))[::97]:
        tip = _fk(info["q_meas"], p.l1, p.l2) if source == "measured" else info["x"]
        assert r == pytest.approx(-np.sum((tip - info["x_d"]) ** 2) / 1e-6, rel=1e-9, abs=1e-12)
    measured = -np.array([np.sum((_fk(i["q_meas"], p.l1, p.l2) - i["x_d"]) ** 2) for i in infos]) / 1e-6
    true = -np.array([np.sum((i["x"] - i["x_d"]) ** 2) for i in infos]) / 1e-6
    assert np.max(np.abs(measured - true) / np.abs(true)) > 1e-3  # the noise makes them differ: the source matters
    np.testing.assert_allclose(rewards, measured if source == "measured" else true, rtol=1e-9, atol=1e-12)


def test_the_measured_reward_averages_the_measured_error_over_the_agent_step():
    """frame_skip 10: the agent's reward is the mean of the 10 simulation steps' measured-tip rewards, which a
    frame_skip 1 run of the same seed and actions gives step by step."""
    fine = gym.make(ENV, scenario="sensor_noise", frame_skip=1)
    coarse = gym.make(ENV, scenario="sensor_noise", frame_skip=10)
    fine.reset(seed=2)
    coarse.reset(seed=2)
    fr = [fine.step(np.array([3.0, 1.0]))[1] for _ in range(50)]
    cr = [coarse.step(np.array([3.0, 1.0]))[1] for _ in range(5)]
    np.testing.assert_allclose(cr, np.mean(np.reshape(fr, (5, 10)), axis=1), rtol=1e-12)


def test_unseeded_settings_are_validated():
    with pytest.raises(ValueError, match="protocol"):
        gym.make(ENV, protocol="lab")
    with pytest.raises(ValueError, match="reward_source"):
        gym.make(ENV, reward_source=True)


def test_nominal_response_matches_a_fine_simulation():
    """NominalResponse (exact ZOH at 10 ms) against scipy's lsim of Mn s^2 + (Kv + Mn) s + (Kv + Kp) at 0.1 ms."""
    from scipy.signal import lsim

    from train.wrappers import NominalResponse

    mn, kp, kv = (1.0, 0.4), (300.0, 300.0), (20.0, 20.0)
    r = NominalResponse(mn, kp, kv, 0.01)
    rho = np.random.default_rng(0).normal(0, 5, size=(60, 2))
    got = []
    for u in rho:
        r.advance(u)
        got.append(r.delta.copy())
    t = np.arange(60 * 100 + 1) * 1e-4
    for j in range(2):
        u = np.append(np.repeat(rho[:, j], 100), rho[-1, j])
        _, y, _ = lsim(([1.0], [mn[j], kv[j] + mn[j], kv[j] + kp[j]]), u, t, interp=False)
        np.testing.assert_allclose(np.array(got)[:, j], y[100::100], rtol=1e-6, atol=1e-9)


class _ConstantPolicy:
    def __init__(self, a):
        self.a = np.asarray(a, dtype=np.float32)

    def __call__(self, obs):
        return self.a


def _hybrid_trials(protocol, base_learning, gate, n, action=(0.3, -0.2)):
    from train.wrappers import make_residual_env

    env = make_residual_env({"protocol": protocol}, base={"agent": "RepetitiveLearningController"},
                            residual_scale_nm=(10.0, 5.0), base_learning=base_learning, residual_gate=gate)
    pol = _ConstantPolicy(action)
    env.attach_policy(pol, lambda: pol)
    out = []
    for k in range(n):
        obs, info = env.reset(seed=0 if k == 0 else None)
        while True:
            obs, _, te, tr, info = env.step(pol(obs))
            if te or tr:
                out.append(info)
                break
    return env, out


def test_every_replay_is_a_counted_execution_under_both_protocols():
    """The replay hybrid (base learns alone, snapshot gate): per reported trial one explored trial, one replay
    without the residual and one per candidate (the policy, no residual; then also the snapshot)."""
    for protocol in ("hardware", "sim"):
        env, infos = _hybrid_trials(protocol, "alone", "snapshot", 2)
        execs = [i["trial_metrics"]["executions"] for i in infos]
        assert execs[0] == 1 + 1 + 2 and execs[1] - execs[0] in (4, 5), (protocol, execs)
        assert [i["trial"] for i in infos] == [0, 1]  # reported trials, whatever the executions
        assert env.ledger.privileged == (0 if protocol == "hardware" else execs[-1] - 2)


def test_the_separated_hybrid_uses_one_execution_per_trial_and_its_base_learns_as_alone():
    """With a constant residual, the base that learns from the executed trial with the residual's predicted
    contribution separated out ends far closer to the base alone's memory than one that learns from the trial
    as played (base_learning online)."""
    gated_env, gated = _hybrid_trials("hardware", "separated", "evidence", 4)
    assert [i["trial_metrics"]["executions"] for i in gated] == [1, 2, 3, 4]
    assert {"evidence_ratio", "residual_authority"} <= set(gated[-1]["evidence_gate"])
    sep_env, _ = _hybrid_trials("hardware", "separated", "none", 4)
    online_env, _ = _hybrid_trials("hardware", "online", "none", 4)
    alone = RepetitiveLearningController()
    env = gym.make(ENV, frame_skip=10, protocol="hardware")
    run_trials(env, alone, 4, seed=0)
    ref = alone.memory
    err_sep = np.linalg.norm(sep_env.base_agent.memory - ref) / np.linalg.norm(ref)
    err_online = np.linalg.norm(online_env.base_agent.memory - ref) / np.linalg.norm(ref)
    assert err_sep < 0.25 * err_online, (err_sep, err_online)

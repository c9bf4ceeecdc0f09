"""Data-driven ILC (issue 22, item 1): ``ilc_datadriven`` learns the trial-to-trial map from its own
executions and never reads the nominal model, the plant's parameters or the env."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym
from baselines import CONTROLLERS, NormOptimalILC, run_trials, run_trials_vector
from baselines.ilc_datadriven import DataDrivenILC
from baselines.recorded import record_trial, replay
from dolc_gym.physics import ArmParams


def _env(**kw):
    return gym.make(dolc_gym.ENV_ID, protocol="hardware", **kw)


def _rms_mm(log):
    return 1e3 * log.column("cartesian_rms_m")


def test_registered_without_env_and_run_as_a_batch():
    from bench.methods import METHODS

    assert CONTROLLERS["ilc_datadriven"] is DataDrivenILC
    assert not DataDrivenILC.needs_env and not DataDrivenILC.privileged and DataDrivenILC.learns
    assert isinstance(DataDrivenILC.build(None), DataDrivenILC)  # built with no env at all
    assert METHODS["ilc_datadriven"].kind == "vector" and METHODS["ilc_datadriven"].protocol is None


@pytest.mark.parametrize("scenario", ["nominal", "payload+coulomb"])
def test_targets_on_seed_0(scenario):
    """<= 1 mm by execution 3 and <= 0.05 mm by execution 5, every trial an execution (measured on seed
    0: 0.22 / 0.31 mm at execution 3, 0.0017 / 0.0035 mm at execution 5); better than norm-optimal ILC,
    which is given the nominal model, from execution 4 on."""
    log = run_trials(_env(scenario=scenario), DataDrivenILC(), 6, seed=0)
    ref = _rms_mm(run_trials(_env(scenario=scenario), NormOptimalILC(), 6, seed=0))
    rms = _rms_mm(log)
    assert log.column("executions").tolist() == [1, 2, 3, 4, 5, 6]
    assert rms[2] <= 1.0 and rms[4] <= 0.05, rms
    assert np.all(rms[3:] < ref[3:]), (rms, ref)


def test_first_update_is_model_free_and_the_identification_trial_is_counted():
    """Execution 1 applies zero; its update is the P-type step ``100 e(i + 1)`` (N m per rad); execution 2 (the
    identification experiment) is an ordinary trial on the ledger; from then on the updates are
    model-based. No trial is run outside the ledger."""
    env, agent = _env(), DataDrivenILC()
    rec = record_trial(env, agent, seed=0)
    assert env.unwrapped.ledger.executions == 1 and not agent.last_update["model"]
    e = rec.observations[1:, 0:2]
    assert agent.first_gain == 100.0
    np.testing.assert_array_equal(agent.memory[:-1], 100.0 * e[1:])
    for k in (2, 3, 4):
        log = run_trials(env, agent, 1, seed=None)
        assert log.metrics[0]["executions"] == k == env.unwrapped.ledger.executions
        assert agent.last_update["model"] and agent.last_update["pairs"] == k - 1


def _scaled(f1, f2):
    """Table 1 with link 1's mass, inertia and damping scaled by ``f1`` and link 2's by ``f2``."""
    p = ArmParams()
    return dataclasses.replace(p, m1=p.m1 * f1, I1=p.I1 * f1, b1=p.b1 * f1, m2=p.m2 * f2, I2=p.I2 * f2, b2=p.b2 * f2)


@pytest.mark.parametrize("f1, f2", [(1.3, 1.3), (0.7, 0.7), (1.3, 0.7), (0.7, 1.3)])
def test_unchanged_on_an_arm_perturbed_by_30_percent(f1, f2):
    """Table 1's masses, inertias and viscous damping scaled by +-30 %: the same learner, same
    settings, still reaches 1 mm by execution 3 and 0.05 mm by execution 6 and keeps decreasing."""
    rms = _rms_mm(run_trials(_env(params=_scaled(f1, f2)), DataDrivenILC(), 8, seed=0))
    assert rms[2] < 1.0 and rms[5] < 0.05 and rms[7] < rms[5], rms


@pytest.mark.parametrize("loop", [
    dict(dob={"nominal_inertia": (1.3, 0.28)}, gains={"kp": (210.0, 390.0), "kv": (26.0, 14.0)}),
    dict(dob={"nominal_inertia": (0.7, 0.52), "cutoff_hz": 50.0}, gains={"kp": (390.0, 210.0), "kv": (14.0, 26.0)})])
def test_learns_a_loop_unlike_the_nominal_model(loop):
    """The arm perturbed by 30 % *and* its observer's nominal inertia and feedback gains moved by 30 %
    (the loop the nominal model describes is no longer the plant's): norm-optimal ILC on the default
    nominal model slows down (measured: 0.97 / 2.66 mm at execution 5), the data-driven learner,
    unchanged, does not (0.0011 / 0.0059 mm) and is below it from execution 3 on."""
    dd = _rms_mm(run_trials(_env(params=_scaled(1.3, 0.7), **loop), DataDrivenILC(), 6, seed=0))
    no = _rms_mm(run_trials(_env(params=_scaled(1.3, 0.7), **loop), NormOptimalILC(), 6, seed=0))
    assert np.all(dd[2:] < no[2:]) and dd[4] < 0.05 and no[4] > 0.5, (dd, no)


def test_never_touches_the_nominal_model(monkeypatch):
    """With the nominal model's constructors and the closed-loop model made to raise, and the reset
    info stripped of the observer and gain settings, the learner runs and learns the same numbers."""
    plain = DataDrivenILC()
    ref = run_trials(_env(), plain, 3, seed=0)
    env = _env()  # built before the patch: the plant itself uses the observer's settings

    def boom(*a, **k):
        raise AssertionError("ilc_datadriven read the nominal model")

    import baselines.ilc
    import dolc_gym.control

    for mod, name in ((dolc_gym.control, "DOBConfig"), (dolc_gym.control, "FeedbackGains"),
                      (baselines.ilc, "DOBConfig"), (baselines.ilc, "FeedbackGains"),
                      (baselines.ilc, "closed_loop_error_tf"), (NormOptimalILC, "impulse_response"),
                      (NormOptimalILC, "joint_model")):
        monkeypatch.setattr(mod, name, boom)
    agent = DataDrivenILC()
    obs, info = env.reset(seed=0)
    for k in range(3):
        if k:
            obs, info = env.reset()
        agent.begin_trial({key: v for key, v in info.items() if key not in ("dob", "gains", "scenario")})
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(agent.act(obs, {}))
            done = term or trunc
        agent.end_trial(obs, {"trial_metrics": {"diverged": info["trial_metrics"]["diverged"]}})
        assert info["trial_metrics"]["cartesian_rms_m"] == ref.metrics[k]["cartesian_rms_m"]
    assert agent.memory.tobytes() == plain.memory.tobytes()


def test_identified_map_matches_the_plant():
    """What it learns is the plant's map: the model identified from the first pair predicts the error
    change that its next update causes (measured by trial 3) to within 5 %."""
    env, agent = _env(scenario="payload+coulomb"), DataDrivenILC()
    run_trials(env, agent, 2, seed=0)
    e2, du = agent.e_prev.copy(), agent.memory - agent.u_prev
    h = agent.impulse_response(agent.theta, 2000)
    pred = np.stack([sum(np.convolve(h[:, i, j], du[:, j])[:2000] for j in range(2)) for i in range(2)], axis=1)
    run_trials(env, agent, 1, seed=None)
    change = agent.e_prev - e2
    assert np.linalg.norm(change) > 1e-3
    assert np.linalg.norm(pred - change) < 0.05 * np.linalg.norm(change)


def test_checkpoint_round_trip_bit_for_bit(tmp_path):
    """Saved mid-run (a pair pending, a model, an adapted weight), loaded through Agent.load, it
    continues exactly as the learner that was never saved."""
    straight = DataDrivenILC()
    a = run_trials(_env(scenario="payload+coulomb"), straight, 5, seed=0)
    env = _env(scenario="payload+coulomb")
    first = DataDrivenILC()
    run_trials(env, first, 3, seed=0)
    back = DataDrivenILC.load(first.save(tmp_path / "dd.npz"))
    for k, v in first.state_dict().items():
        w = back.state_dict()[k]
        assert (v.tobytes() == w.tobytes()) if isinstance(v, np.ndarray) else v == w, k
    b = run_trials(env, back, 2, seed=None)
    assert back.memory.tobytes() == straight.memory.tobytes()
    assert [m["cartesian_rms_m"] for m in b.metrics] == [m["cartesian_rms_m"] for m in a.metrics[3:]]


def test_batched_equals_single_arms():
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", protocol="hardware", scenario="payload+coulomb")
    joint = DataDrivenILC()
    logs = run_trials_vector(venv, joint, 4, seed=3)
    for b in range(2):
        single = DataDrivenILC()
        one = run_trials(_env(scenario="payload+coulomb"), single, 4, seed=3 + b)
        assert single.memory.tobytes() == joint.memory[b].tobytes()
        assert single.theta.tobytes() == joint.theta[b].tobytes()
        assert [m["cartesian_rms_m"] for m in one.metrics] == [m["cartesian_rms_m"] for m in logs[b].metrics]


def test_replayed_from_a_recorded_trial_equals_the_env_run():
    env, agent = _env(), DataDrivenILC()
    run_trials(env, agent, 2, seed=0)
    state = agent.state_dict()
    twin = DataDrivenILC()
    twin.load_state_dict(state)
    rec = record_trial(env, agent)
    actions = replay(twin, rec)
    assert actions.tobytes() == rec.actions.tobytes() and twin.memory.tobytes() == agent.memory.tobytes()


def test_new_reference_forms_no_pair_and_keeps_the_probe():
    """reference_shift: every trial has another reference (and length); a pair across two references
    would mix the reference change into the map, so none is formed: after its one probe the learner
    keeps the memory, which only follows the phase (resampled to each new length)."""
    from baselines.agent import resample_memory

    env = dolc_gym.make_env(scenario="reference_shift", protocol="hardware")
    agent = DataDrivenILC()
    run_trials(env, agent, 2, seed=0)
    lengths, memory = [], agent.memory.copy()
    for _ in range(3):
        run_trials(env, agent, 1, seed=None)
        lengths.append(agent.memory.shape[0])
        assert agent.last_update["kept"] and not agent.last_update["model"]
        np.testing.assert_array_equal(agent.memory, resample_memory(memory, agent.memory.shape[0]))
        memory = agent.memory.copy()
    assert int(agent.pairs_seen) == 0 and len(set(lengths)) > 1 and np.abs(memory).max() > 1.0


def test_cost_per_trial(capsys):
    env, agent = _env(), DataDrivenILC()
    walls = []
    for k in range(6):
        run_trials(env, agent, 1, seed=0 if k == 0 else None)
        walls.append(agent.last_update["wall_s"])
    with capsys.disabled():
        print(f"\nilc_datadriven update wall time per trial (s): {np.round(walls, 4).tolist()}, "
              f"CG iterations {agent.last_update['cg_iterations']}")
    assert max(walls[2:]) < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["nominal", "payload+coulomb"])
def test_targets_ten_seeds(scenario):
    """The issue's targets over seeds 0-9 (executions counted), beside ilc_norm_opt."""
    def run(agent):
        venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=10, vectorization_mode="vector_entry_point",
                            autoreset_mode="disabled", protocol="hardware", scenario=scenario)
        logs = run_trials_vector(venv, agent, 20, seed=0)
        assert all(log.column("executions").tolist() == list(range(1, 21)) for log in logs)
        return np.array([_rms_mm(log) for log in logs])

    dd, no = run(DataDrivenILC()), run(NormOptimalILC())
    print(f"\n{scenario}: executions 1-6, 20 (mm) ilc_datadriven mean", np.round(dd.mean(0)[[0, 1, 2, 3, 4, 5, 19]], 5),
          "ilc_norm_opt mean", np.round(no.mean(0)[[0, 1, 2, 3, 4, 5, 19]], 5))
    assert np.all(dd[:, 2] <= 1.0) and np.all(dd[:, 4] <= 0.05)
    assert dd[:, 19].mean() <= 2 * no[:, 19].mean()

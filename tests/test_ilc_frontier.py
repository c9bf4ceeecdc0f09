"""Learning control at the frontier (issue 22): constrained norm-optimal ILC (``ilc_constrained``)."""

import sys

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym  # noqa: F401  (registers the env)
from baselines import CONTROLLERS, NormOptimalILC, run_trials
from baselines.recorded import record_trial, replay

pytest.importorskip("osqp")
from baselines.ilc_constrained import ConstrainedILC  # noqa: E402


def _env(**kw):
    return gym.make("dolc_gym/TwoLinkDOB-v0", protocol="hardware", **kw)


def _run(env, agent, trials):
    """Per trial: Cartesian RMS (m), the feed-forward the plant applied (n, 2), and the memory after it."""
    out = []
    for k in range(trials):
        log = run_trials(env, agent, 1, seed=0 if k == 0 else None, record_series=True)
        out.append((log.metrics[0]["cartesian_rms_m"], env.unwrapped.trial_series()["tau_ff"][1:].copy(),
                    agent.memory.copy(), dict(agent.last_solve) if hasattr(agent, "last_solve") else {}))
    return out


def test_registered_and_built_with_the_envs_clip():
    assert CONTROLLERS["ilc_constrained"] is ConstrainedILC
    agent = ConstrainedILC.build(_env(action_limit_nm=(20.0, 30.0)))
    assert agent.u_max.tolist() == [20.0, 30.0]
    assert ConstrainedILC().u_max.tolist() == [100.0, 100.0]  # no env: the benchmark's clip


def test_missing_osqp_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "osqp", None)
    with pytest.raises(ImportError, match=r"dolc_gym\[qp\]"):
        ConstrainedILC()


def test_basis_interpolates_the_knots_linearly():
    agent = ConstrainedILC(knot_steps=4)
    n = 23
    phi, knots = agent.basis(n).toarray(), agent.basis_knots(n)
    assert knots.tolist() == [0, 4, 8, 12, 16, 20, 22]
    v = np.random.default_rng(1).standard_normal(len(knots))
    np.testing.assert_allclose(phi @ v, np.interp(np.arange(n), knots, v), rtol=0, atol=1e-14)


def test_equals_norm_optimal_ilc_where_no_bound_is_active():
    """Default env (clip 100 N m, the memory needs ~40): the same memory as ilc_norm_opt, exactly
    (the unconstrained minimiser is feasible, so it is the QP's solution), without calling OSQP."""
    cons, plain = _run(_env(), ConstrainedILC(), 2), _run(_env(), NormOptimalILC(), 2)
    for (rc, _, mc, stats), (rp, _, mp, _) in zip(cons, plain):
        assert mc.tobytes() == mp.tobytes() and rc == rp
        assert stats["qp_solves"] == 0
    assert np.abs(cons[-1][2]).max() > 30.0  # a memory of real size


def test_qp_path_solves_the_problem_where_no_bound_is_active():
    """The QP itself (qp_always): with no bound active its solution is the unconstrained optimum over
    the piecewise-linear basis (checked against a dense least-squares solve), within 1e-3 of the
    full-resolution norm-optimal update (the basis' approximation)."""
    env = _env()
    rec = record_trial(env, NormOptimalILC(), seed=0)  # trial 1: u = 0, e measured
    qp, ref = ConstrainedILC(qp_always=True), NormOptimalILC()
    replay(qp, rec)
    replay(ref, rec)
    assert qp.last_solve["qp_solves"] == 2 and qp.last_solve["active_box"] == 0
    n, w = 2000, 1e-6
    g = ref.lifted_model(n, 1e-3)
    phi = qp.basis(n).toarray()
    e = rec.observations[1:, 0:2]
    for j in range(2):
        gphi = g[j] @ phi
        lhs = np.vstack([gphi, np.sqrt(w) * phi])
        v = np.linalg.lstsq(lhs, np.r_[e[:, j], np.zeros(n)], rcond=None)[0]
        scale = np.abs(phi @ v).max()
        np.testing.assert_allclose(qp.memory[:, j], phi @ v, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(qp.memory[:, j], ref.memory[:, j], rtol=0, atol=1e-3 * scale)


def test_never_exceeds_its_bounds_when_they_bind():
    """Clip 20 N m (the circle needs ~45 at joint 1) and a rate bound of 100 N m/s: every sample of the
    memory and of the applied feed-forward within both, the env's clip never engaged."""
    u_max, rate = 20.0, 100.0
    env = _env(action_limit_nm=u_max)
    agent = ConstrainedILC.from_env(env, du_max_nm_per_s=rate)
    out = _run(env, agent, 3)
    step = rate * 1e-3
    for _, applied, memory, _ in out:
        for u in (applied, memory):
            assert np.abs(u).max() <= u_max
            assert np.abs(np.diff(u, axis=0)).max() <= step * (1 + 1e-12)
    assert sum(s["active_box"] for *_, s in out) > 0 and sum(s["active_rate"] for *_, s in out) > 0
    assert env.unwrapped.trial_series()["tau_ff"].shape[0] == 2001


def test_no_worse_than_clipped_norm_optimal_ilc_where_the_clip_binds():
    """Clip 20 N m on the default circle: ilc_norm_opt's memory winds up beyond the clip (the env clips
    it); the constrained update keeps the clip as a constraint and tracks better from trial 2 on
    (measured: 4.31, 4.23, 4.23, 4.23 mm against 4.72, 4.56, 4.53, 4.52 mm at trials 2-5)."""
    cons = _run(_env(action_limit_nm=20.0), ConstrainedILC.from_env(_env(action_limit_nm=20.0)), 5)
    plain = _run(_env(action_limit_nm=20.0), NormOptimalILC(), 5)
    rms_c, rms_p = np.array([r for r, *_ in cons]), np.array([r for r, *_ in plain])
    assert rms_c[0] == rms_p[0]  # trial 1: no feed-forward in either
    assert np.all(rms_c[1:] <= rms_p[1:])
    assert np.abs(plain[-1][2]).max() > 60.0  # the clipped learner's memory is far outside the clip
    assert np.abs(cons[-1][2]).max() <= 20.0


def test_checkpoint_round_trip(tmp_path):
    env = _env(action_limit_nm=20.0)
    agent = ConstrainedILC.from_env(env)
    run_trials(env, agent, 2, seed=0)
    back = ConstrainedILC.load(agent.save(tmp_path / "c.npz"))
    assert back.memory.tobytes() == agent.memory.tobytes() and back.u_max.tolist() == [20.0, 20.0]


# ---------------------------------------------------------------- model-free gradient ILC (ilc_gradient)
from baselines import RepetitiveLearningController  # noqa: E402
from baselines.ilc_gradient import GradientILC  # noqa: E402


def test_gradient_ilc_every_experiment_is_an_execution():
    """Nominal and adjoint trials alternate; each is a real trial of the env, counted on its ledger;
    the memory changes only after an adjoint trial."""
    env, agent = _env(), GradientILC()
    memories, phases = [], []
    for k in range(4):
        phases.append(agent.phase)
        log = run_trials(env, agent, 1, seed=0 if k == 0 else None)
        assert log.metrics[0]["executions"] == k + 1 == env.unwrapped.ledger.executions
        memories.append(agent.memory.copy())
    assert phases == ["nominal", "adjoint", "nominal", "adjoint"]
    assert not memories[0].any() and memories[2].tobytes() == memories[1].tobytes()
    assert np.abs(memories[1]).max() > 1.0 and memories[3].tobytes() != memories[2].tobytes()


def test_gradient_ilc_measures_the_adjoint():
    """The update direction from the time-reversed experiment is G^T e of the nominal joint model
    (computed here from the lifted model, which the learner never sees) to within a few percent."""
    env, agent = _env(), GradientILC()
    rec = record_trial(env, agent, seed=0)  # nominal trial: u = 0
    record_trial(env, agent)  # adjoint trial
    e = rec.observations[1:, 0:2]
    g = NormOptimalILC().lifted_model(2000, 1e-3)
    for j in range(2):
        model = g[j].T @ e[:, j]
        step = agent.memory[:, j]
        cos = model @ step / (np.linalg.norm(model) * np.linalg.norm(step))
        assert cos > 0.99, cos
    # rho, the measured largest gain, is near |H(0)|^2 = 1 / (Kv + Kp)^2 of the nominal loop
    from dolc_gym.control import FeedbackGains

    fb = FeedbackGains()
    np.testing.assert_allclose(agent.rho, 1.0 / (np.asarray(fb.kp) + np.asarray(fb.kv)) ** 2, rtol=0.15)


@pytest.mark.parametrize("scenario", ["nominal", "payload+coulomb"])
def test_gradient_ilc_beats_the_papers_law_by_execution(scenario):
    """Counting its adjoint trials, ilc_gradient's executed RMS is below rlc's at every execution from 3
    on (measured on nominal: 2.40, 2.87, 1.04, 1.08, 0.69, 0.65, 0.51, 0.46 mm at executions 3-10 against
    rlc's 6.95, 5.65, 4.70, 3.97, 3.39, 2.92, 2.53, 2.21 mm)."""
    grad = run_trials(_env(scenario=scenario), GradientILC(), 12, seed=0).column("cartesian_rms_m")
    rlc = run_trials(_env(scenario=scenario), RepetitiveLearningController(), 12, seed=0).column("cartesian_rms_m")
    assert np.all(grad[2:] < rlc[2:]), (grad, rlc)
    assert grad[-1] < 0.5e-3


def test_gradient_ilc_batched_equals_single_arms():
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", protocol="hardware")
    from baselines import run_trials_vector

    joint = GradientILC()
    logs = run_trials_vector(venv, joint, 4, seed=0)
    for b in range(2):
        single = GradientILC()
        one = run_trials(_env(), single, 4, seed=b)
        assert np.array_equal(single.memory, joint.memory[b])
        assert [m["cartesian_rms_m"] for m in one.metrics] == [m["cartesian_rms_m"] for m in logs[b].metrics]


def test_gradient_ilc_checkpoint_mid_iteration(tmp_path):
    """Saved between the nominal and the adjoint trial, the learner resumes the iteration."""
    env_a, env_b = _env(), _env()
    straight = GradientILC()
    run_trials(env_a, straight, 3, seed=0)
    first = GradientILC()
    run_trials(env_b, first, 1, seed=0)
    resumed = GradientILC.load(first.save(tmp_path / "g.npz"))
    assert resumed.phase == "adjoint"
    run_trials(env_b, resumed, 2, seed=None)
    assert resumed.memory.tobytes() == straight.memory.tobytes()

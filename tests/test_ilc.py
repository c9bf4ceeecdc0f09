"""Classic ILC baselines (baselines/ilc.py): update laws by hand, lifted model, convergence, checkpoints."""

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

import dolc_gym
from baselines.agent import CheckpointError
from baselines.filters import zero_phase_lowpass
from baselines.ilc import DTypeILC, NormOptimalILC, PDTypeILC
from baselines.runner import run_trials


def fake_info(n=5, dt=0.1, period=0.5, mode="identical"):
    """A reset info of a short synthetic trial."""
    return {"steps_per_trial": n, "control_dt_s": dt, "period_s": period, "reset_mode": mode}


def obs(e, de):
    """A 14-dim observation with e = obs[0:2], de = obs[2:4] and zeros elsewhere."""
    o = np.zeros(14)
    o[0:2], o[2:4] = e, de
    return o


def fake_trial(agent, e, de, info=None):
    """Drive one trial with the observations of samples 0..n (``e``, ``de``: (n + 1, 2)).

    Returns the feed-forward the agent applied at steps 0..n-1, shape (n, 2).
    """
    info = fake_info(len(e) - 1) if info is None else info
    agent.begin_trial(info)
    u = [agent.act(obs(e[i], de[i]), {}) for i in range(len(e) - 1)]
    agent.end_trial(obs(e[-1], de[-1]), {"trial_metrics": {}, "diverged": False})
    return np.array(u)


def zoh_impulse(num, den, dt, n):
    """y(0..n-1) of the ZOH-discretised num/den for a unit pulse at sample 0 (scipy's dimpulse)."""
    a, b, c, d, _ = signal.cont2discrete(signal.tf2ss(num, den), dt, method="zoh")
    _, (y,) = signal.dimpulse((a, b, c, d, dt), n=n)
    return y[:, 0]


def with_sample0(rows, fill=99.0):
    """Prepend a sample-0 row (a value the learners must ignore) to samples 1..n."""
    rows = np.asarray(rows, dtype=np.float64).T  # given per joint -> (n, 2)
    return np.vstack([np.full((1, 2), fill), rows])


# ------------------------------------------------------------------------------------------------
# update laws on a 5-sample synthetic trial
# ------------------------------------------------------------------------------------------------

def test_d_type_update_by_hand():
    """D-type: u_2(i) = u_1(i) + Gamma de_1(i+1), with u_1 = 0; then once more from u_2.

    Gamma = (2, 0.5); de of samples 1..5: joint 1 (0.1, -0.2, 0.3, 0, 0.5), joint 2 (1, 2, 3, 4, 5);
    sample 0 (99) and the position errors (42) are ignored. By hand:
    u_2 = (0.2, -0.4, 0.6, 0, 1.0) and (0.5, 1, 1.5, 2, 2.5). Trial 3 after de = (0.1, ..., 0.1)
    and (-2, ..., -2): u_3 = u_2 + (0.2, ...) and u_2 + (-1, ...).
    """
    agent = DTypeILC(gamma=(2.0, 0.5))
    assert agent.memory is None
    e = np.full((6, 2), 42.0)
    de = with_sample0([[0.1, -0.2, 0.3, 0.0, 0.5], [1, 2, 3, 4, 5]])
    u1 = fake_trial(agent, e, de)
    np.testing.assert_array_equal(u1, np.zeros((5, 2)))  # empty memory: trial 1 applies zero
    u2_hand = np.array([[0.2, -0.4, 0.6, 0.0, 1.0], [0.5, 1.0, 1.5, 2.0, 2.5]]).T
    de2 = with_sample0([[0.1] * 5, [-2.0] * 5])
    u2 = fake_trial(agent, e, de2)
    np.testing.assert_allclose(u2, u2_hand, rtol=0, atol=1e-12)
    u3 = fake_trial(agent, e, de)
    np.testing.assert_allclose(u3, u2_hand + np.array([0.2, -1.0]), rtol=0, atol=1e-12)
    assert agent.trials_seen == 3


def test_pd_type_update_by_hand_without_q():
    """PD-type, Lp = (1, 2), Ld = (10, 0), lead = 2, no Q: u_2(i) = Lp e(i+2) + Ld de(i+2).

    Samples 1..5: e1 = (.1, .2, .3, .4, .5), de1 = (.01, -.02, .03, -.04, .05), e2 = (-1, 0, 1, 2, 3),
    de2 = 7 (unused, Ld2 = 0). Steps 0..4 read samples 2, 3, 4, 5, 5 (held past the end):
    joint 1: .2 - .2, .3 + .3, .4 - .4, .5 + .5, .5 + .5 = (0, .6, 0, 1, 1);
    joint 2: 2 e2 = (0, 2, 4, 6, 6). A second trial with e = (0.05, -0.5), de = 0 adds (0.05, -1).
    """
    agent = PDTypeILC(lp=(1.0, 2.0), ld=(10.0, 0.0), lead=2, q_cutoff_hz=None)
    e = with_sample0([[0.1, 0.2, 0.3, 0.4, 0.5], [-1, 0, 1, 2, 3]])
    de = with_sample0([[0.01, -0.02, 0.03, -0.04, 0.05], [7] * 5])
    np.testing.assert_array_equal(fake_trial(agent, e, de), 0.0)
    u2_hand = np.array([[0.0, 0.6, 0.0, 1.0, 1.0], [0.0, 2.0, 4.0, 6.0, 6.0]]).T
    u2 = fake_trial(agent, with_sample0([[0.05] * 5, [-0.5] * 5]), np.zeros((6, 2)))
    np.testing.assert_allclose(u2, u2_hand, rtol=0, atol=1e-12)
    np.testing.assert_allclose(agent.memory, u2_hand + np.array([0.05, -1.0]), rtol=0, atol=1e-12)


def test_pd_type_q_filter_and_d_type_special_case():
    """Q is applied to u_k + L e_k (periodic only in continuous mode); PD(0, Gamma, lead 1) is D-type.

    The unfiltered hand values are those of the previous test; the filtered memory must equal
    zero_phase_lowpass of them (1 Hz at dt = 0.1 s), with the circular variant when the reset
    info says "continuous" -- and the two variants differ on this short record.
    """
    e = with_sample0([[0.1, 0.2, 0.3, 0.4, 0.5], [-1, 0, 1, 2, 3]])
    de = with_sample0([[0.01, -0.02, 0.03, -0.04, 0.05], [7] * 5])
    u_hand = np.array([[0.0, 0.6, 0.0, 1.0, 1.0], [0.0, 2.0, 4.0, 6.0, 6.0]]).T
    mems = {}
    for mode in ("identical", "continuous"):
        agent = PDTypeILC(lp=(1.0, 2.0), ld=(10.0, 0.0), lead=2, q_cutoff_hz=1.0)
        fake_trial(agent, e, de, fake_info(mode=mode))
        expected = zero_phase_lowpass(u_hand, 1.0, 0.1, periodic=mode == "continuous")
        np.testing.assert_allclose(agent.memory, expected, rtol=0, atol=1e-12)
        mems[mode] = agent.memory
    assert not np.allclose(mems["identical"], mems["continuous"])

    d, pd = DTypeILC(gamma=(3.0, 0.7)), PDTypeILC(lp=0.0, ld=(3.0, 0.7), lead=1, q_cutoff_hz=None)
    for agent in (d, pd):
        fake_trial(agent, e, de)
    np.testing.assert_allclose(d.memory, pd.memory, rtol=0, atol=1e-15)


# ------------------------------------------------------------------------------------------------
# lifted model of norm-optimal ILC
# ------------------------------------------------------------------------------------------------

def test_lifted_model_is_zoh_impulse_response_toeplitz():
    """G's first column is the response to a unit torque pulse over one sample (solve_ivp of
    Mn y'' + (Kv + Mn) y' + (Kv + Kp) y = u), and G is lower-triangular Toeplitz."""
    agent = NormOptimalILC()
    n, dt = 400, 1e-3
    g = agent.lifted_model(n, dt)
    assert g.shape == (2, n, n)
    t_eval = dt * np.arange(1, n + 1)
    for j, (mn, kp, kv) in enumerate(((1.0, 300.0, 20.0), (0.4, 300.0, 20.0))):  # eq. 48-49

        def ode(t, x, u):
            return [x[1], (u - (kv + mn) * x[1] - (kv + kp) * x[0]) / mn]

        opts = {"method": "DOP853", "rtol": 1e-11, "atol": 1e-16}
        s1 = solve_ivp(ode, (0.0, dt), [0.0, 0.0], args=(1.0,), **opts)
        s2 = solve_ivp(ode, (dt, n * dt), s1.y[:, -1], args=(0.0,), t_eval=t_eval, **opts)
        h = s2.y[0]
        np.testing.assert_allclose(g[j][:, 0], h, rtol=0, atol=1e-7 * np.abs(h).max())
        assert np.all(np.triu(g[j], 1) == 0.0)
        np.testing.assert_array_equal(g[j][1:, 1:], g[j][:-1, :-1])


def test_lifted_model_dc_gain_and_constructor_gains():
    """Sum of the impulse response -> H(0) = 1/(Kv + Kp), with non-default gains wired per joint."""
    agent = NormOptimalILC(nominal_inertia=(2.0, 0.5), nominal_damping=(0.3, 0.1), kp=(100.0, 50.0), kv=(10.0, 30.0))
    h = agent.impulse_response(4000, 1e-2)  # 40 s: the transient is long gone
    np.testing.assert_allclose(h.sum(axis=0), [1 / 110.0, 1 / 80.0], rtol=1e-9)
    # independent discretisation: scipy's dimpulse of the same continuous system
    y = zoh_impulse([1.0], [0.5, 30.5, 80.0], 1e-2, 51)
    np.testing.assert_allclose(h[:50, 1], y[1:], rtol=1e-9, atol=1e-15)


def test_norm_optimal_linear_plant_monotone_and_optimal():
    """On e_k = r - G u_k exactly (G from scipy's dimpulse), ||e_k|| decreases every trial and
    reaches < 1 % of the initial error; e_{k+1} = w (G G^T + w I)^{-1} e_k; with w_u > 0 the update
    zeroes the gradient of ||e_k - G D||^2 + w_du ||D||^2 + w_u ||u_k + D||^2 (D = u_{k+1} - u_k)."""
    n, dt, w = 200, 0.01, 1e-6
    agent = NormOptimalILC(w_du=w)
    gp = []
    for mn, b, a in ((1.0, 21.0, 320.0), (0.4, 20.4, 320.0)):
        y = zoh_impulse([1.0], [mn, b, a], dt, n + 1)
        i, k = np.indices((n, n))
        gp.append(np.where(i >= k, y[np.clip(i - k + 1, 0, n)], 0.0))
    t = dt * np.arange(1, n + 1)
    r = np.stack([0.02 * np.sin(2 * np.pi * t / 2.0) + 0.01 * (1 - np.cos(np.pi * t)), 0.01 * np.sin(4 * np.pi * t)], 1)
    info = fake_info(n, dt, n * dt)
    contraction = [w * np.linalg.inv(g @ g.T + w * np.eye(n)) for g in gp]  # e_{k+1} = this @ e_k
    norms, prev_e = [], None
    for k in range(25):
        agent.begin_trial(info)
        u, e = np.zeros((n, 2)), np.zeros((n, 2))  # e[i - 1]: e of sample i = r - (G u)(i)
        for i in range(n):  # causal: sample i depends on u(0..i-1) only
            if i:
                e[i - 1] = r[i - 1] - [gp[j][i - 1, :i] @ u[:i, j] for j in range(2)]
            u[i] = agent.act(obs(e[i - 1] if i else np.zeros(2), np.zeros(2)), {})
        e[n - 1] = r[n - 1] - [gp[j][n - 1] @ u[:, j] for j in range(2)]
        agent.end_trial(obs(e[-1], np.zeros(2)), {"diverged": False})
        if prev_e is not None:
            for j in range(2):
                np.testing.assert_allclose(e[:, j], contraction[j] @ prev_e[:, j], rtol=1e-6, atol=1e-12)
        prev_e = e
        norms.append(np.linalg.norm(e))
    norms = np.array(norms)
    assert np.all(np.diff(norms) < 0)
    assert norms[-1] < 0.01 * norms[0]

    # w_u > 0: the update is argmin ||e_k - G D||^2 + w_du ||D||^2 + w_u ||u_k + D||^2
    agent2 = NormOptimalILC(w_du=2e-6, w_u=5e-7)
    agent2.begin_trial(info)
    u0 = np.stack([np.linspace(0, 1, n), np.linspace(1, -1, n)], 1)
    agent2.memory = u0.copy()
    for i in range(n):
        agent2.act(obs(np.zeros(2), np.zeros(2)), {})
    agent2.end_trial(obs(r[-1], np.zeros(2)), {"diverged": False})  # e_k = 0 except the last sample
    ek = np.zeros((n, 2))
    ek[-1] = r[-1]
    for j in range(2):  # the convex cost's gradient vanishes at (and only at) its minimiser
        d = agent2.memory[:, j] - u0[:, j]
        terms = [-gp[j].T @ (ek[:, j] - gp[j] @ d), 2e-6 * d, 5e-7 * (u0[:, j] + d)]
        assert np.linalg.norm(sum(terms)) < 1e-9 * max(np.linalg.norm(x) for x in terms)


# ------------------------------------------------------------------------------------------------
# convergence on the environment
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make_agent, n_trials, frame_skip, time_law", [
    (DTypeILC, 20, 1, "smooth"),
    (PDTypeILC, 10, 1, "smooth"),
    (PDTypeILC, 10, 1, "constant"),
    (NormOptimalILC, 10, 10, "smooth"),
    (NormOptimalILC, 10, 10, "constant"),
])
def test_converges_on_nominal_env(make_agent, n_trials, frame_skip, time_law):
    """Default gains on the nominal env: the Cartesian RMS at the last trial is < 0.3x trial 1's
    (measured: D 0.11x at 20; PD 0.013x / 0.10x at 10; norm-optimal < 0.07x at 10), no trial
    diverges or exceeds the first."""
    env = gym.make(dolc_gym.ENV_ID, time_law=time_law, frame_skip=frame_skip)
    agent = make_agent()
    log = run_trials(env, agent, n_trials)
    rms = log.column("cartesian_rms_m")
    assert not log.diverged and np.all(np.isfinite(rms))
    assert rms[-1] < 0.3 * rms[0]
    assert rms.max() <= rms[0] * (1 + 1e-12)
    env.close()


# ------------------------------------------------------------------------------------------------
# checkpoints, config, errors
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make_agent", [DTypeILC, lambda: PDTypeILC(lp=50.0, lead=3), NormOptimalILC])
def test_save_load_round_trip_bitwise(make_agent, tmp_path):
    """After 3 trials, a saved-and-loaded agent runs 2 more trials with bitwise the same metrics."""
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    agent = make_agent()
    run_trials(env, agent, 3)
    path = agent.save(tmp_path / "x.npz")
    loaded = type(agent).load(path)
    assert loaded.config() == agent.config() and loaded.trials_seen == 3
    np.testing.assert_array_equal(loaded.memory, agent.memory)
    env2 = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    a, b = run_trials(env, agent, 2), run_trials(env2, loaded, 2)
    for ma, mb in zip(a.metrics, b.metrics):
        assert ma.keys() == mb.keys()
        for k in ma:
            if k != "executions":  # the plants' ledgers: env has run 3 trials more than env2
                np.testing.assert_array_equal(ma[k], mb[k])
    assert [m["executions"] for m in a.metrics] == [4, 5] and [m["executions"] for m in b.metrics] == [1, 2]
    np.testing.assert_array_equal(loaded.memory, agent.memory)
    env.close()
    env2.close()


def test_checkpoint_rejects_wrong_shape_or_period(tmp_path):
    """A memory of the wrong shape, or one that does not match period / control_dt, is rejected."""
    agent = PDTypeILC(lead=2, q_cutoff_hz=None)
    fake_trial(agent, np.ones((6, 2)), np.ones((6, 2)))
    assert type(agent).load(agent.save(tmp_path / "ok.npz")).memory.shape == (5, 2)
    good = agent.memory.copy()
    for bad in (np.zeros((4, 2)), np.zeros((5, 3)), np.zeros(10)):
        agent.memory = bad
        with pytest.raises(CheckpointError):
            type(agent).load(agent.save(tmp_path / "bad.npz"))
    agent.memory = good
    agent.timing.period_s = 0.7  # 7 steps of 0.1 s, but the memory has 5
    with pytest.raises(CheckpointError):
        PDTypeILC.load(agent.save(tmp_path / "period.npz"))
    with pytest.raises(CheckpointError):  # wrong class
        DTypeILC.load(tmp_path / "ok.npz")
    # a loaded memory refuses an env with another trial length
    loaded = PDTypeILC.load(tmp_path / "ok.npz")
    with pytest.raises(ValueError):
        loaded.begin_trial(fake_info(n=10, dt=0.05))


def test_config_rebuilds_and_defaults():
    """config() returns the constructor arguments; rebuilding from it gives the same config."""
    for agent in (DTypeILC(), PDTypeILC(), NormOptimalILC(), DTypeILC(1.5), PDTypeILC(lead=3, q_cutoff_hz=None),
                  NormOptimalILC(w_du=1e-5, w_u=1e-8, kp=(10, 20))):
        assert type(agent)(**agent.config()).config() == agent.config()
    assert DTypeILC().config() == {"gamma": [21.0, 20.4]}
    assert PDTypeILC().config() == {"lp": [100.0, 100.0], "ld": [20.0, 20.0], "lead": 10, "q_cutoff_hz": 30.0}
    assert NormOptimalILC().config() == {"w_du": 1e-6, "w_u": 0.0, "nominal_inertia": [1.0, 0.4],
                                         "nominal_damping": [1.0, 1.0], "kp": [300.0, 300.0], "kv": [20.0, 20.0]}


@pytest.mark.parametrize("build", [
    lambda: DTypeILC(gamma=-1.0), lambda: DTypeILC(gamma=(1.0, math.nan)), lambda: DTypeILC(gamma=(1, 2, 3)),
    lambda: PDTypeILC(lp=(-1.0, 1.0)), lambda: PDTypeILC(ld=-0.1), lambda: PDTypeILC(lead=0),
    lambda: PDTypeILC(lead=2.5), lambda: PDTypeILC(lead=True), lambda: PDTypeILC(q_cutoff_hz=0.0),
    lambda: PDTypeILC(q_cutoff_hz=math.inf), lambda: NormOptimalILC(w_du=-1e-6), lambda: NormOptimalILC(w_du=0.0),
    lambda: NormOptimalILC(nominal_inertia=(0.0, 1.0)), lambda: NormOptimalILC(kv=(-1.0, 1.0)),
])
def test_bad_arguments_raise_value_error(build):
    """Negative or non-finite gains, a bad lead or cutoff, zero weights or inertia: ValueError."""
    with pytest.raises(ValueError):
        build()


def test_trial_protocol_errors_and_divergence():
    """act() before begin_trial or past the trial end raises RuntimeError; settings that do not fit
    the trial (lead >= n, cutoff >= Nyquist) raise ValueError at begin_trial; a trial cut short by
    divergence leaves the memory unchanged, one cut short otherwise raises."""
    agent = DTypeILC()
    with pytest.raises(RuntimeError):
        agent.act(obs(0, 0), {})
    agent.begin_trial(fake_info())
    for _ in range(5):
        agent.act(obs(0, 1.0), {})
    with pytest.raises(RuntimeError):
        agent.act(obs(0, 1.0), {})
    agent.end_trial(obs(0, 1.0), {"diverged": False})
    with pytest.raises(RuntimeError):
        agent.act(obs(0, 1.0), {})
    mem = agent.memory.copy()
    agent.begin_trial(fake_info())
    agent.act(obs(0, 5.0), {})
    agent.act(obs(0, 5.0), {})
    agent.end_trial(obs(0, 5.0), {"diverged": True})
    np.testing.assert_array_equal(agent.memory, mem)
    agent.begin_trial(fake_info())
    agent.act(obs(0, 5.0), {})
    with pytest.raises(RuntimeError):
        agent.end_trial(obs(0, 5.0), {"diverged": False})

    with pytest.raises(ValueError):
        PDTypeILC(lead=5).begin_trial(fake_info())
    with pytest.raises(ValueError):
        PDTypeILC(q_cutoff_hz=5.0).begin_trial(fake_info())  # Nyquist of 0.1 s is 5 Hz


# ------------------------------------------------------------------------------------------------
# batches (native vector env)
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make_agent", [DTypeILC, lambda: PDTypeILC(lead=1), NormOptimalILC])
def test_batched_memory_matches_single_env_runs(make_agent, tmp_path):
    """With the vector env (one memory per arm, (B, n, 2)) every arm learns as a single env with
    seed + i would; a batched checkpoint round-trips."""
    from baselines.runner import run_trials_vector

    kw = {"scenario": "payload", "frame_skip": 10}
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", **kw)
    agent = make_agent()
    logs = run_trials_vector(venv, agent, 3, seed=3)
    assert agent.memory.shape == (2, 200, 2)
    for i in range(2):
        single_agent = make_agent()
        single = run_trials(gym.make(dolc_gym.ENV_ID, **kw), single_agent, 3, seed=3 + i)
        np.testing.assert_allclose(logs[i].column("cartesian_rms_m"), single.column("cartesian_rms_m"), rtol=1e-10)
        np.testing.assert_allclose(agent.memory[i], single_agent.memory, rtol=1e-10, atol=1e-12)
    loaded = type(agent).load(agent.save(tmp_path / "batch.npz"))
    np.testing.assert_array_equal(loaded.memory, agent.memory)
    venv.close()


def test_batched_diverged_arm_keeps_its_memory():
    """In a batch, an arm flagged diverged in trial_metrics keeps u_k; the others update."""
    agent = DTypeILC(gamma=1.0)
    info = {**fake_info(), "num_envs": 2}
    for diverged in ([False, False], [False, True]):
        agent.begin_trial(info)
        for _ in range(5):
            agent.act(np.ones((2, 14)), {})
        agent.end_trial(np.ones((2, 14)), {"trial_metrics": {"diverged": np.array(diverged)}})
    np.testing.assert_array_equal(agent.memory[0], 2.0)  # de = 1 twice, Gamma = 1
    np.testing.assert_array_equal(agent.memory[1], 1.0)  # second update discarded


def test_riccati_solve_equals_the_lifted_normal_equation():
    """The O(n) update solves (G^T G + w I) D = G^T e - w_u u, G the lifted model built from the
    Markov parameters, to rounding; a row's numbers do not depend on the other rows."""
    from baselines.ilc import riccati_gains, riccati_step

    agent = NormOptimalILC(w_du=1e-6, w_u=3e-7)
    n, dt = 300, 1e-3
    g = agent.lifted_model(n, dt)
    rng = np.random.default_rng(0)
    e, u = 1e-3 * rng.standard_normal((3, n)), rng.standard_normal((3, n))
    w = agent.w_du + agent.w_u
    for j in range(2):
        a, b, c = agent.joint_model(j, dt)
        d = riccati_step(a, b, c, *riccati_gains(a, b, c, w, n), e, agent.w_u * u)
        ref = np.linalg.solve(g[j].T @ g[j] + w * np.eye(n), g[j].T @ e.T - agent.w_u * u.T).T
        np.testing.assert_allclose(d, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        one = riccati_step(a, b, c, *riccati_gains(a, b, c, w, n), e[1:2], agent.w_u * u[1:2])
        assert one[0].tobytes() == d[1].tobytes()

"""Disturbance scenarios: names, composition, seeding, and the statistics of what they draw."""

import numpy as np
import pytest
from conftest import run_trial

from dolc_gym.physics import ArmParams
from dolc_gym.scenarios import (
    SCENARIOS,
    ExternalTorque,
    NonRepeatingTorque,
    TipPayload,
    TrialContext,
    make_scenario,
)

CTX = TrialContext(ArmParams(), 2.0, 1e-3, 2000)


def realise(spec, seed=0, trials=1, **kw):
    """Draw ``trials`` consecutive trial realisations from one seeded generator."""
    sc = make_scenario(spec, **kw)
    rng = np.random.default_rng(seed)
    const = sc.draw_constants(rng)
    return [sc.realise(const, rng, CTX) for _ in range(trials)]


def test_all_documented_names_exist():
    """The seven scenario names of the issue and the task suite's reference_shift are registered."""
    assert set(SCENARIOS) == {"nominal", "payload", "coulomb", "external", "nonrepeating", "sensor_noise",
                              "param_shift", "reference_shift"}


def test_unknown_and_duplicate_names_raise():
    """Unknown names list the valid ones; duplicates and stray settings are rejected."""
    with pytest.raises(ValueError, match="valid names.*coulomb"):
        make_scenario("payload+wind")
    with pytest.raises(ValueError, match="more than once"):
        make_scenario("payload+payload")
    with pytest.raises(ValueError, match="does not use"):
        make_scenario("coulomb", {"payload": {"mass_kg_range": (1, 2)}})
    with pytest.raises(TypeError, match="valid settings"):
        make_scenario("payload", {"payload": {"mass": 1.0}})
    with pytest.raises(ValueError, match="mass_kg_range"):
        TipPayload(mass_kg_range=(3.0, 1.0))
    with pytest.raises(ValueError, match="std_nm"):
        NonRepeatingTorque(std_nm=(-1.0, 1.0))


def test_nominal_is_table1_without_disturbance():
    """``nominal`` leaves Table 1 untouched with no torque and no noise."""
    (r,) = realise("nominal")
    assert r.params == ArmParams()
    assert not r.tau_ext.any() and not r.q_noise.any() and r.velocity_cutoff_hz is None


def test_composition_is_order_independent():
    """``a+b`` and ``b+a`` are the same scenario and draw the same numbers."""
    a = realise("payload+coulomb+external", seed=5)[0]
    b = realise("external+coulomb+payload", seed=5)[0]
    assert a.params == b.params
    np.testing.assert_array_equal(a.tau_ext, b.tau_ext)
    assert make_scenario("coulomb+payload").name == "payload+coulomb"


def test_payload_is_constant_across_trials_and_folded_in_exactly():
    """A fixed 2 kg tip mass gives m2 = 12 kg and lg2 = (10*0.2 + 2*0.5)/12 = 0.25 m in every trial."""
    rs = realise("payload", trials=3, params={"payload": {"mass_kg_range": (2.0, 2.0)}})
    for r in rs:
        assert r.params.m2 == pytest.approx(12.0)
        assert r.params.lg2 == pytest.approx(0.25)
        # inertia about the new centre: 0.15 + 10*0.05^2 + 2*0.25^2
        assert r.params.I2 == pytest.approx(0.15 + 10 * 0.05**2 + 2 * 0.25**2)
    drawn = [realise("payload", seed=s)[0].params.m2 - 10.0 for s in range(20)]
    assert all(1.0 <= m <= 3.0 for m in drawn) and len(set(drawn)) == 20


def test_coulomb_friction_draws():
    """Coulomb torques within +-20 % of (2, 1) N m, static torque 1.5x, constant across trials."""
    rs = realise("coulomb", trials=2, seed=3)
    p = rs[0].params
    assert 1.6 <= p.fc1 <= 2.4 and 0.8 <= p.fc2 <= 1.2
    assert p.fs1 == pytest.approx(1.5 * p.fc1) and p.fs2 == pytest.approx(1.5 * p.fc2)
    assert rs[1].params == p


def test_external_torque_repeats_every_trial_and_is_periodic():
    """The repeating torque is the same in every trial, T-periodic and of zero mean over T."""
    rs = realise("external", trials=3, seed=2)
    for r in rs[1:]:
        np.testing.assert_array_equal(r.tau_ext, rs[0].tau_ext)
    tau = rs[0].tau_ext
    assert np.abs(tau.mean(axis=0)).max() < 1e-9
    # periodic continuation: the torque one step after the end equals the first sample
    sc = make_scenario("external")
    const = sc.draw_constants(np.random.default_rng(2))
    long_ctx = TrialContext(ArmParams(), 2.0, 1e-3, 4000)
    long = sc.realise(const, np.random.default_rng(0), long_ctx).tau_ext
    np.testing.assert_allclose(long[2000:], long[:2000], atol=1e-12)
    bound = np.array(ExternalTorque().amplitude_nm) * sum(1 / h for h in (1, 2, 3))
    assert np.all(np.abs(tau).max(axis=0) <= bound)


def test_nonrepeating_torque_statistics():
    """Differs every trial; stationary std near the target; power concentrated below the band edge."""
    rs = realise("nonrepeating", trials=8, seed=1)
    assert not np.allclose(rs[0].tau_ext, rs[1].tau_ext)
    pooled = np.concatenate([r.tau_ext for r in rs])
    std = pooled.std(axis=0)
    assert 0.7 * 2.0 < std[0] < 1.3 * 2.0 and 0.7 * 1.0 < std[1] < 1.3 * 1.0
    spec = np.abs(np.fft.rfft(rs[0].tau_ext[:, 0])) ** 2
    f = np.fft.rfftfreq(2000, 1e-3)
    assert spec[f > 20.0].sum() < 1e-3 * spec.sum()


def test_param_shift_redraws_every_trial_within_spread():
    """Masses, inertias, friction change every trial within +-20 % of Table 1; lengths do not."""
    rs = realise("param_shift", trials=3, seed=4)
    p0 = ArmParams()
    assert rs[0].params != rs[1].params
    for r in rs:
        for f in ("m1", "m2", "I1", "I2", "b1", "b2"):
            assert 0.8 * getattr(p0, f) <= getattr(r.params, f) <= 1.2 * getattr(p0, f)
        assert r.params.l1 == p0.l1 and r.params.lg2 == p0.lg2


def test_seeded_env_keeps_constants_until_next_seed(make_env):
    """In the env, once-per-seed draws persist over unseeded resets and change with a new seed."""
    env = make_env(scenario="payload")
    m_a = env.reset(seed=10)[1]["drawn"]["payload"]["mass_kg"]
    assert env.reset()[1]["drawn"]["payload"]["mass_kg"] == m_a
    assert env.reset(seed=11)[1]["drawn"]["payload"]["mass_kg"] != m_a
    assert env.reset(seed=10)[1]["drawn"]["payload"]["mass_kg"] == m_a


def test_sensor_noise_in_the_loop(make_env):
    """Measured q carries noise of the set std; dq is estimated (differs from the true dq)."""
    env = make_env(scenario="sensor_noise", scenario_params={"sensor_noise": {"q_std_rad": 2e-4}})
    env.reset(seed=0)
    steps, _, _ = run_trial(env)
    noise = np.array([i["q_meas"] - i["q"] for _, _, i in steps])
    assert noise.std(axis=0) == pytest.approx([2e-4, 2e-4], rel=0.1)
    dq_err = np.array([i["dq_meas"] - i["dq"] for _, _, i in steps])
    assert np.all(dq_err.std(axis=0) > 1e-3)
    assert steps[-1][2]["trial_metrics"]["cartesian_rms_m"] < 0.05

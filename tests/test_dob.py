"""Tests of the disturbance observer, the feedback law and the observer filters (dolc_gym.control).

Expectations are independent of the code under test: hand-computed numbers, the paper's
closed-loop transfer functions (eq. 6-8) evaluated analytically, and the Tustin mapping
``s = (2/dt) (z - 1)/(z + 1)`` applied by hand to the continuous polynomials.

Closed-loop set-up (tests of section 4): each joint j is a real plant ``P_j(s) = 1/(M_j s + B_j)``
discretised exactly with a zero-order hold, ``dq[k+1] = a dq[k] + (1 - a)/B (tau[k] + d[k])``,
``a = exp(-B dt / M)``, driven by the package's :class:`DisturbanceObserver`. Joint 0 has
``M = 2 Mn`` (Mn = 1.0), joint 1 has ``M = 0.5 Mn`` (Mn = 0.4); B = 1.5 for both, so one run
exercises both an under- and an over-estimated inertia.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from dolc_gym.control import (
    DisturbanceObserver,
    DOBConfig,
    FeedbackGains,
    design_dob,
    discretise,
    feedback_torque,
    q_filter_tf,
    q_pn_inverse_tf,
)

DT = 1e-3
MN = (1.0, 0.4)  # paper eq. 48
BN = (1.0, 1.0)
M_REAL = (2.0 * MN[0], 0.5 * MN[1])  # joint 0: M = 2 Mn, joint 1: M = 0.5 Mn
B_REAL = (1.5, 1.5)
ZETA = 1.0 / math.sqrt(2.0)


# ---------------------------------------------------------------------------------------------
# Independent analytic expectations
# ---------------------------------------------------------------------------------------------


def q_analytic(s, order, cutoff_hz, zeta=ZETA):
    """Continuous Q(s) written out by hand."""
    wc = 2.0 * math.pi * cutoff_hz
    if order == 1:
        return wc / (s + wc)
    return wc * wc / (s * s + 2.0 * zeta * wc * s + wc * wc)


def tustin_s(f_hz, dt=DT):
    """Warped Laplace variable s = (2/dt)(z-1)/(z+1) at z = exp(j 2 pi f dt)."""
    z = np.exp(1j * 2.0 * math.pi * np.asarray(f_hz, dtype=float) * dt)
    return 2.0 / dt * (z - 1.0) / (z + 1.0)


def eq6_eq7(f_hz, j, order, cutoff_hz):
    """Paper eq. 6 (u -> y) and eq. 7 (d -> y), continuous, at s = j 2 pi f; also P and Pn."""
    s = 2j * math.pi * f_hz
    P = 1.0 / (M_REAL[j] * s + B_REAL[j])
    Pn = 1.0 / (MN[j] * s + BN[j])
    Q = q_analytic(s, order, cutoff_hz)
    den = Pn + (P - Pn) * Q
    return P * Pn / den, P * Pn * (1.0 - Q) / den, P, Pn


def zoh_plant(f_hz, j, dt=DT):
    """Exact ZOH discretisation of P_j: P_d(z) = ((1-a)/B) / (z - a)."""
    a = math.exp(-B_REAL[j] * dt / M_REAL[j])
    z = np.exp(1j * 2.0 * math.pi * f_hz * dt)
    return (1.0 - a) / B_REAL[j] / (z - a)


def sampled_data_loop(f_hz, j, order, cutoff_hz):
    """Exact discrete loop (hand-derived): tau (1 - Q) = u - QPn^-1 y, y = P_d (tau + d).

    G_uy = P_d / (1 - Q + QPn^-1 P_d), G_dy = P_d (1 - Q) / (1 - Q + QPn^-1 P_d), with Q and
    Q Pn^-1 the continuous expressions evaluated at the Tustin-warped s.
    """
    s = tustin_s(f_hz)
    Q = q_analytic(s, order, cutoff_hz)
    QPi = Q * (MN[j] * s + BN[j])
    Pd = zoh_plant(f_hz, j)
    den = 1.0 - Q + QPi * Pd
    return Pd / den, Pd * (1.0 - Q) / den, Pd


# ---------------------------------------------------------------------------------------------
# Closed-loop simulation and least-squares gain measurement
# ---------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def measured_gain(order, cutoff_hz, f_hz, inject, enabled=True):
    """Complex gain (one per joint) from a sinusoid in ``u`` (tau_c) or ``d`` to y = dq, measured.

    Starts from ``dob.reset()`` and zero plant state, discards a settling period, then fits
    ``y = Re(G) sin(wt) + Im(G) cos(wt)`` by least squares over an integer number of periods.
    """
    cfg = DOBConfig(enabled=enabled, q_order=order, cutoff_hz=cutoff_hz)
    dob = DisturbanceObserver(cfg, DT)
    dob.reset()
    M, B = np.array(M_REAL), np.array(B_REAL)
    a = np.exp(-B * DT / M)
    b = (1.0 - a) / B
    # Slowest closed-loop pole ~ -Bn/Mn ~ -1 rad/s (and -B/M = -0.75 rad/s without observer).
    settle, window = (8.0, 2.0) if f_hz < 5.0 else (3.0, 1.0)
    n_set, n_win = int(round(settle / DT)), int(round(window / DT))
    assert abs(window * f_hz - round(window * f_hz)) < 1e-9, "window must hold whole periods"
    k = np.arange(n_set + n_win)
    sig = np.sin(2.0 * math.pi * f_hz * k * DT)
    zero = np.zeros(2)
    dq = np.zeros(2)
    y = np.empty((k.size, 2))
    for i in range(k.size):
        y[i] = dq
        drive = np.full(2, sig[i])
        tau, _ = dob.step(drive if inject == "u" else zero, dq)
        dq = a * dq + b * (tau + (drive if inject == "d" else zero))
    w = 2.0 * math.pi * f_hz * k[n_set:] * DT
    X = np.column_stack([np.sin(w), np.cos(w)])
    coef, *_ = np.linalg.lstsq(X, y[n_set:], rcond=None)
    return coef[0] + 1j * coef[1]


def rel(a, b):
    """Relative complex error |a/b - 1|."""
    return abs(a / b - 1.0)


# ---------------------------------------------------------------------------------------------
# 1. Configuration defaults and validation
# ---------------------------------------------------------------------------------------------


def test_dob_config_defaults_match_paper_eq48():
    """DOBConfig defaults are the paper's eq. 48 nominal model, first-order Q at 100 Hz, enabled."""
    c = DOBConfig()
    assert c.nominal_inertia == (1.0, 0.4)
    assert c.nominal_damping == (1.0, 1.0)
    assert c.q_order == 1
    assert c.cutoff_hz == 100.0
    assert c.enabled is True
    assert c.zeta == pytest.approx(1.0 / math.sqrt(2.0))


def test_dob_config_scalar_broadcasts_to_both_joints():
    """A scalar nominal inertia/damping is applied to both joints."""
    c = DOBConfig(nominal_inertia=0.7, nominal_damping=2.0)
    assert c.nominal_inertia == (0.7, 0.7)
    assert c.nominal_damping == (2.0, 2.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"q_order": 3},
        {"q_order": 0},
        {"cutoff_hz": 0.0},
        {"cutoff_hz": -5.0},
        {"cutoff_hz": float("inf")},
        {"cutoff_hz": float("nan")},
        {"nominal_inertia": (-1.0, 0.4)},
        {"nominal_inertia": (1.0, 0.0)},
        {"nominal_damping": (1.0, -0.1)},
        {"nominal_inertia": (1.0, 0.4, 0.2)},
        {"nominal_damping": [[1.0, 1.0]]},
        {"nominal_inertia": (1.0, float("nan"))},
        {"zeta": 0.0},
    ],
)
def test_dob_config_rejects_invalid_values(kwargs):
    """Invalid DOBConfig fields raise ValueError."""
    with pytest.raises(ValueError):
        DOBConfig(**kwargs)


def test_feedback_gains_defaults_match_paper_eq49():
    """FeedbackGains defaults are eq. 49: Kp = 300, Kv = 20 on both joints."""
    g = FeedbackGains()
    assert g.kp == (300.0, 300.0)
    assert g.kv == (20.0, 20.0)
    with pytest.raises(ValueError):
        FeedbackGains(kp=(1.0, 2.0, 3.0))


def test_filter_helpers_reject_bad_arguments():
    """q_filter_tf rejects order 3; discretise rejects dt <= 0 and third-order filters."""
    with pytest.raises(ValueError):
        q_filter_tf(3, 100.0)
    with pytest.raises(ValueError):
        discretise([1.0], [1.0, 1.0], 0.0)
    with pytest.raises(ValueError):
        discretise([1.0], [1.0, 3.0, 3.0, 1.0], DT)
    with pytest.raises(ValueError):
        DisturbanceObserver(DOBConfig(), DT, torque_limit=(-1.0, 1.0))


# ---------------------------------------------------------------------------------------------
# 2. Feedback law eq. 14-15
# ---------------------------------------------------------------------------------------------


def test_feedback_torque_default_gains_hand_computed():
    """feedback_torque = Kv (e + de) + Kp e + (Mn - Bn) de for the paper's gains, by hand."""
    tau = feedback_torque(FeedbackGains(), DOBConfig(), (0.01, -0.02), (0.1, 0.3))
    # joint 1: 20*(0.01+0.1) + 300*0.01 + (1.0-1.0)*0.1 = 2.2 + 3.0 + 0 = 5.2
    # joint 2: 20*(-0.02+0.3) + 300*(-0.02) + (0.4-1.0)*0.3 = 5.6 - 6.0 - 0.18 = -0.58
    np.testing.assert_allclose(tau, [5.2, -0.58], rtol=0, atol=1e-12)


def test_feedback_torque_custom_gains_and_batch_hand_computed():
    """feedback_torque uses per-joint gains and the observer's Mn, Bn, and broadcasts over a batch."""
    gains = FeedbackGains(kp=(100.0, 50.0), kv=(10.0, 5.0))
    dob = DOBConfig(nominal_inertia=(2.0, 0.5), nominal_damping=(0.5, 1.5), enabled=False)
    e = np.array([[0.1, 0.2], [0.0, -1.0], [1.0, 0.0]])
    de = np.array([[1.0, -2.0], [2.0, 0.0], [0.0, 4.0]])
    # row 0: j1 10*1.1 + 100*0.1 + 1.5*1 = 11 + 10 + 1.5 = 22.5
    #        j2 5*(-1.8) + 50*0.2 + (-1.0)*(-2) = -9 + 10 + 2 = 3.0
    # row 1: j1 10*2 + 0 + 1.5*2 = 23.0 ; j2 5*(-1) + 50*(-1) + 0 = -55.0
    # row 2: j1 10*1 + 100*1 + 0 = 110.0 ; j2 5*4 + 0 + (-1.0)*4 = 16.0
    expected = np.array([[22.5, 3.0], [23.0, -55.0], [110.0, 16.0]])
    np.testing.assert_allclose(feedback_torque(gains, dob, e, de), expected, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# 3. Discretised filters (Tustin)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("cutoff_hz", [10.0, 100.0, 300.0])
def test_q_filter_tustin_dc_gain_and_frequency_response(order, cutoff_hz):
    """Discrete Q has unit DC gain and equals Q_c at the Tustin-warped s on the unit circle."""
    f = discretise(*q_filter_tf(order, cutoff_hz), DT)
    assert f.dc_gain() == pytest.approx(1.0, abs=1e-12)
    freqs = np.array([0.3, 5.0, 50.0, 150.0, 400.0, 490.0])
    got = f.frequency_response(freqs)
    np.testing.assert_allclose(got, q_analytic(tustin_s(freqs), order, cutoff_hz), rtol=1e-9, atol=1e-12)
    # Sanity: the low-pass actually attenuates far above cutoff (not a unity pass-through).
    assert abs(got[-1]) < 0.5


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("j", [0, 1])
def test_q_pn_inverse_tustin_frequency_response(order, j):
    """Discrete Q Pn^-1 has DC gain Bn and equals Q_c(s)(Mn s + Bn) at the warped s."""
    f = discretise(*q_pn_inverse_tf(order, 100.0, MN[j], BN[j]), DT)
    assert f.dc_gain() == pytest.approx(BN[j], rel=1e-12)
    freqs = np.array([0.5, 7.0, 60.0, 250.0, 450.0])
    s = tustin_s(freqs)
    expected = q_analytic(s, order, 100.0) * (MN[j] * s + BN[j])
    np.testing.assert_allclose(f.frequency_response(freqs), expected, rtol=1e-9)


@pytest.mark.parametrize("cutoff_hz", [10.0, 100.0, 250.0])
def test_first_order_q_direct_term_and_pole_hand_derived(cutoff_hz):
    """First-order Tustin Q: D = wc dt/(2 + wc dt), pole (2 - wc dt)/(2 + wc dt); QPn^-1 D too."""
    wc = 2.0 * math.pi * cutoff_hz
    g = wc * DT
    f = discretise(*q_filter_tf(1, cutoff_hz), DT)
    assert f.D == pytest.approx(g / (2.0 + g), rel=1e-12)
    nonzero_eig = [ev for ev in np.linalg.eigvals(f.A) if abs(ev) > 1e-14]
    assert len(nonzero_eig) == 1
    assert nonzero_eig[0].real == pytest.approx((2.0 - g) / (2.0 + g), rel=1e-12)
    # Q Pn^-1 = wc (Mn s + Bn)/(s + wc): at z -> inf, s -> 2/dt: D = wc (2 Mn + Bn dt)/(2 + wc dt)
    fp = discretise(*q_pn_inverse_tf(1, cutoff_hz, 0.4, 1.0), DT)
    assert fp.D == pytest.approx(wc * (2.0 * 0.4 + 1.0 * DT) / (2.0 + g), rel=1e-12)


def test_second_order_q_direct_term_hand_derived():
    """Second-order Tustin Q: D = (wc dt)^2 / (4 + 4 zeta wc dt + (wc dt)^2)."""
    zeta = 0.6
    g = 2.0 * math.pi * 80.0 * DT
    f = discretise(*q_filter_tf(2, 80.0, zeta), DT)
    assert f.D == pytest.approx(g * g / (4.0 + 4.0 * zeta * g + g * g), rel=1e-12)


def test_design_dob_uses_each_joints_nominal_model():
    """design_dob builds per-joint Q Pn^-1 with that joint's Mn, Bn (DC gain Bn, HF level ~Mn)."""
    cfg = DOBConfig(nominal_inertia=(1.0, 0.4), nominal_damping=(1.0, 3.0), q_order=2, cutoff_hz=50.0)
    q_f, qpn_f = design_dob(cfg, DT)
    assert len(q_f) == len(qpn_f) == 2
    for j, (mn, bn) in enumerate(zip((1.0, 0.4), (1.0, 3.0))):
        assert q_f[j].dc_gain() == pytest.approx(1.0, abs=1e-12)
        assert qpn_f[j].dc_gain() == pytest.approx(bn, rel=1e-12)
        s = tustin_s(20.0)
        expected = q_analytic(s, 2, 50.0) * (mn * s + bn)
        assert qpn_f[j].frequency_response(20.0) == pytest.approx(expected, rel=1e-9)


# ---------------------------------------------------------------------------------------------
# 4. Closed-loop frequency response of a single linear joint (paper eq. 6-8)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("j", [0, 1])
def test_low_frequency_u_to_y_follows_nominal_plant(f_hz, j):
    """With Q ~ 1 (f << 100 Hz cutoff) the DOB makes u -> y behave like Pn, matching eq. 6."""
    G = measured_gain(1, 100.0, f_hz, "u")[j]
    g6, _, P, Pn = eq6_eq7(f_hz, j, 1, 100.0)
    assert rel(G, Pn) < 0.03
    # eq. 6 itself (sampled-data effects are a ~w dt/2 phase error at most, <1% here)
    assert rel(G, g6) < 0.01
    # and the real plant is far from the nominal one, so the check is discriminating
    assert rel(P, Pn) > 0.3


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("j", [0, 1])
def test_dob_disabled_gives_real_plant(f_hz, j):
    """Control: with the DOB off, u -> y equals the real plant P, and fails the Pn check."""
    G = measured_gain(1, 100.0, f_hz, "u", enabled=False)[j]
    _, _, P, Pn = eq6_eq7(f_hz, j, 1, 100.0)
    assert rel(G, P) < 0.03
    assert rel(G, Pn) > 0.3


@pytest.mark.parametrize("f_hz", [5.0, 20.0])
@pytest.mark.parametrize("j", [0, 1])
def test_mid_frequency_matches_eq6_and_eq7(f_hz, j):
    """At 5 and 20 Hz (Q between 1 and 0) the measured G_uy and G_dy match eq. 6 and 7 within 5 %."""
    Gu = measured_gain(1, 100.0, f_hz, "u")[j]
    Gd = measured_gain(1, 100.0, f_hz, "d")[j]
    g6, g7, P, Pn = eq6_eq7(f_hz, j, 1, 100.0)
    assert rel(Gu, g6) < 0.05
    assert rel(Gd, g7) < 0.05


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("j", [0, 1])
def test_low_frequency_disturbance_rejected(f_hz, j):
    """With Q ~ 1 a torque disturbance barely reaches y: |G_dy| / |P| < 0.05, as eq. 7 predicts."""
    Gd = measured_gain(1, 100.0, f_hz, "d")[j]
    _, g7, P, _ = eq6_eq7(f_hz, j, 1, 100.0)
    assert abs(Gd) / abs(P) < 0.05
    assert rel(Gd, g7) < 0.01


@pytest.mark.parametrize("j", [0, 1])
def test_disturbance_transmission_grows_with_frequency(j):
    """|G_dy / P| increases monotonically from 0.5 Hz to 20 Hz (cutoff 100 Hz)."""
    ratios = [abs(measured_gain(1, 100.0, f, "d")[j] / eq6_eq7(f, j, 1, 100.0)[2]) for f in (0.5, 1, 2, 5, 20)]
    assert all(b > a for a, b in zip(ratios, ratios[1:])), ratios
    assert ratios[-1] > 5.0 * ratios[0]


@pytest.mark.parametrize("j", [0, 1])
def test_high_frequency_u_and_d_reach_real_plant(j):
    """With Q ~ 0 (400 Hz, cutoff 10 Hz) G_uy ~ G_dy ~ the ZOH plant P_d within 10 %.

    The comparison is with the discrete ZOH plant P_d(z) = ((1-a)/B)/(z - a), not continuous P:
    at 0.8 x Nyquist the sampled plant differs from P(j w) by ~140 % (ZOH delay + warping), and the
    residual Q ~ 0.01 times the Tustin-vs-ZOH mismatch of Pn^-1 P_d (~ Mn/M x 3) leaves a few %.
    """
    Gu = measured_gain(1, 10.0, 400.0, "u")[j]
    Gd = measured_gain(1, 10.0, 400.0, "d")[j]
    Pd = zoh_plant(400.0, j)
    Pn = eq6_eq7(400.0, j, 1, 10.0)[3]
    assert rel(Gu, Pd) < 0.10
    assert rel(Gd, Pd) < 0.10
    # The nominal plant is clearly different here, so the check discriminates P from Pn.
    assert rel(Gu, Pn) > 0.5


@pytest.mark.parametrize(
    "cutoff_hz,f_hz,inject",
    [(100.0, 0.5, "u"), (100.0, 2.0, "d"), (100.0, 20.0, "u"), (100.0, 20.0, "d"),
     (100.0, 50.0, "u"), (100.0, 200.0, "u"), (10.0, 400.0, "u"), (10.0, 400.0, "d")],
)
@pytest.mark.parametrize("j", [0, 1])
def test_closed_loop_matches_exact_sampled_data_prediction(cutoff_hz, f_hz, inject, j):
    """Measured gains equal the hand-derived discrete loop (Tustin Q, ZOH plant) at all frequencies."""
    G = measured_gain(1, cutoff_hz, f_hz, inject)[j]
    pu, pd, _ = sampled_data_loop(f_hz, j, 1, cutoff_hz)
    # Residual is the decayed start-up transient of the ~1 rad/s pole (<= ~3e-4 measured).
    assert rel(G, pu if inject == "u" else pd) < 2e-3


# ---------------------------------------------------------------------------------------------
# 5. Second-order Q filter
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("j", [0, 1])
def test_second_order_q_low_frequency(f_hz, j):
    """q_order=2: G_uy ~ Pn (3 %), eq. 6/7 match, disturbance rejected at <= 1 Hz (|G_dy/P| < 0.05)."""
    Gu = measured_gain(2, 100.0, f_hz, "u")[j]
    Gd = measured_gain(2, 100.0, f_hz, "d")[j]
    g6, g7, P, Pn = eq6_eq7(f_hz, j, 2, 100.0)
    assert rel(Gu, Pn) < 0.03
    assert rel(Gu, g6) < 0.01
    assert rel(Gd, g7) < 0.01
    if f_hz <= 1.0:
        # At 2 Hz eq. 7 itself gives |G_dy/P| ~ 2 zeta (f/fc) |Pn^-1 / P^-1| ~ 0.056 for joint 0.
        assert abs(Gd) / abs(P) < 0.05


@pytest.mark.parametrize("j", [0, 1])
def test_second_order_q_matches_sampled_data_prediction(j):
    """q_order=2 closed loop equals the hand-derived discrete loop at 20 Hz and 400 Hz."""
    for cutoff_hz, f_hz in ((100.0, 20.0), (10.0, 400.0)):
        pu, _, Pd = sampled_data_loop(f_hz, j, 2, cutoff_hz)
        assert rel(measured_gain(2, cutoff_hz, f_hz, "u")[j], pu) < 2e-3
    assert rel(measured_gain(2, 10.0, 400.0, "u")[j], zoh_plant(400.0, j)) < 0.10


# ---------------------------------------------------------------------------------------------
# 6. Algebraic loop through D_Q
# ---------------------------------------------------------------------------------------------


def _ss_filter(filt, u):
    """Independent state-space recursion y = C x + D u, x+ = A x + B u from zero state."""
    x = np.zeros(2)
    out = np.empty(len(u))
    for k, uk in enumerate(u):
        out[k] = filt.C @ x + filt.D * uk
        x = filt.A @ x + filt.B * uk
    return out


@pytest.mark.parametrize("order", [1, 2])
def test_single_step_solves_implicit_loop(order):
    """After reset, one step's tau satisfies tau = tau_c + d_hat and d_hat = Q[tau] - QPn^-1[dq]."""
    dob = DisturbanceObserver(DOBConfig(q_order=order), DT)
    dob.reset()
    tau_c, dq = np.array([3.0, -1.5]), np.array([0.2, 0.7])
    tau, d_hat = dob.step(tau_c, dq)
    for j in range(2):
        fq, fqp = dob.q_filters[j], dob.qpn_filters[j]
        assert fq.D > 0.05  # the loop is genuinely implicit
        np.testing.assert_allclose(tau[j], tau_c[j] + d_hat[j], atol=1e-12)
        rhs = _ss_filter(fq, [tau[j]])[0] - _ss_filter(fqp, [dq[j]])[0]
        np.testing.assert_allclose(d_hat[j], rhs, atol=1e-12)
        # Naive explicit evaluation (tau = tau_c - D_qp dq, ignoring D_Q) would be different:
        assert abs(tau[j] - (tau_c[j] - fqp.D * dq[j])) > 0.1


@pytest.mark.parametrize("order", [1, 2])
def test_implicit_loop_holds_over_random_sequence(order):
    """Over 200 random steps, d_hat = Q[tau] - QPn^-1[dq] and tau = tau_c + d_hat at every sample."""
    rng = np.random.default_rng(1)
    dob = DisturbanceObserver(DOBConfig(q_order=order, cutoff_hz=60.0), DT)
    dob.reset()
    n = 200
    tau_c, dq = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    tau, d_hat = np.empty((n, 2)), np.empty((n, 2))
    for k in range(n):
        tau[k], d_hat[k] = dob.step(tau_c[k], dq[k])
    np.testing.assert_allclose(tau, tau_c + d_hat, atol=1e-10)
    for j in range(2):
        rhs = _ss_filter(dob.q_filters[j], tau[:, j]) - _ss_filter(dob.qpn_filters[j], dq[:, j])
        np.testing.assert_allclose(d_hat[:, j], rhs, atol=1e-9)


def test_joints_are_independent():
    """Driving joint 0 only leaves joint 1's torque and estimate at exactly zero."""
    dob = DisturbanceObserver(DOBConfig(), DT)
    for k in range(50):
        tau, d_hat = dob.step((math.sin(0.3 * k), 0.0), (math.cos(0.2 * k), 0.0))
        assert tau[1] == 0.0 and d_hat[1] == 0.0
    assert tau[0] != 0.0


# ---------------------------------------------------------------------------------------------
# 7. Steady state from reset
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("order", [1, 2])
def test_reset_tau0_holds_constant_load_at_rest(order):
    """reset(tau0=(5, -2)) then tau_c = 0, dq = 0 returns tau = d_hat = tau0 on every step."""
    dob = DisturbanceObserver(DOBConfig(q_order=order), DT)
    dob.reset(tau0=(5.0, -2.0))
    for _ in range(100):
        tau, d_hat = dob.step((0.0, 0.0), (0.0, 0.0))
        np.testing.assert_allclose(tau, [5.0, -2.0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(d_hat, [5.0, -2.0], rtol=0, atol=1e-9)


@pytest.mark.parametrize("order", [1, 2])
def test_reset_with_velocity_holds_steady_state(order):
    """reset(tau0, dq0) with tau_c = Bn dq0 and dq = dq0 keeps tau = tau0, d_hat = tau0 - Bn dq0."""
    bn = (1.0, 2.0)
    dob = DisturbanceObserver(DOBConfig(q_order=order, nominal_damping=bn), DT)
    tau0, dq0 = np.array([1.0, -3.0]), np.array([0.5, 2.0])
    dob.reset(tau0=tau0, dq0=dq0)
    tau_c = np.array(bn) * dq0  # DC gains: Q -> 1, Q Pn^-1 -> Bn
    for _ in range(100):
        tau, d_hat = dob.step(tau_c, dq0)
        np.testing.assert_allclose(tau, tau0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(d_hat, tau0 - tau_c, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# 8. Torque limit
# ---------------------------------------------------------------------------------------------


def test_torque_limit_never_exceeded_and_saturated_torque_fed_back():
    """With torque_limit, |tau| <= limit always, saturation occurs, and Q is fed the saturated tau."""
    limit = np.array([1.0, 2.5])
    dob = DisturbanceObserver(DOBConfig(), DT, torque_limit=tuple(limit))
    # Closed loop with the ZOH joint models so dq is consistent with the applied torque.
    M, B = np.array(M_REAL), np.array(B_REAL)
    a = np.exp(-B * DT / M)
    n = 3000
    t = np.arange(n) * DT
    tau_c = np.column_stack([3.0 * np.sin(2 * math.pi * 2.0 * t), 6.0 * np.cos(2 * math.pi * 3.0 * t)])
    dq = np.zeros((n, 2))
    tau, d_hat = np.empty((n, 2)), np.empty((n, 2))
    v = np.zeros(2)
    for i in range(n):
        dq[i] = v
        tau[i], d_hat[i] = dob.step(tau_c[i], v)
        v = a * v + (1.0 - a) / B * tau[i]
    assert np.all(np.abs(tau) <= limit + 1e-15)
    for j in range(2):
        at_limit = np.isclose(np.abs(tau[:, j]), limit[j], rtol=0, atol=1e-15)
        assert at_limit.sum() > 200  # the limit is actually active
        assert (~at_limit).sum() > 200  # and also inactive part of the time
        # no wind-up: the estimate is consistent with the torque actually applied
        rhs = _ss_filter(dob.q_filters[j], tau[:, j]) - _ss_filter(dob.qpn_filters[j], dq[:, j])
        np.testing.assert_allclose(d_hat[:, j], rhs, atol=1e-9)


def test_torque_limit_applies_with_dob_disabled():
    """With the observer off, tau = clip(tau_c, -limit, limit) and d_hat = 0."""
    dob = DisturbanceObserver(DOBConfig(enabled=False), DT, torque_limit=(1.0, 1.0))
    tau, d_hat = dob.step((3.0, -0.4), (10.0, 10.0))
    np.testing.assert_array_equal(tau, [1.0, -0.4])
    np.testing.assert_array_equal(d_hat, [0.0, 0.0])


def test_discretise_is_scipy_tustin_bit_for_bit():
    """discretise (written to keep scipy.signal's second of import time out of every process) gives
    scipy.signal.tf2ss + cont2discrete(method="bilinear")'s matrices exactly, for the observer's and
    estimator's filters and random proper first- and second-order ones, at several rates."""
    from scipy import signal

    from dolc_gym.control import dirty_derivative_tf

    rng = np.random.default_rng(7)
    cases = [q_filter_tf(1, 50.0), q_filter_tf(2, 80.0, 0.6), q_pn_inverse_tf(1, 100.0, MN[0], BN[0]),
             q_pn_inverse_tf(2, 40.0, MN[1], BN[1], 0.8), dirty_derivative_tf(200.0), ([2.5], [4.0])]
    for _ in range(300):
        n = int(rng.integers(1, 3))
        cases.append((rng.uniform(-5, 5, int(rng.integers(1, n + 2))), np.r_[rng.uniform(0.1, 3), rng.uniform(0.1, 100, n)]))
    for num, den in cases:
        for dt in (1e-3, 1e-2, 3.7e-4):
            ad, bd, cd, dd, _ = signal.cont2discrete(signal.tf2ss(num, den), dt, method="bilinear")
            f, n = discretise(num, den, dt), ad.shape[0]
            assert np.array_equal(f.A[:n, :n], ad) and np.array_equal(f.B[:n], bd[:, 0]), (num, den, dt)
            assert np.array_equal(f.C[:n], cd[0]) and f.D == dd[0, 0], (num, den, dt)
            assert not f.A[n:].any() and not f.A[:, n:].any() and not f.B[n:].any() and not f.C[n:].any()

"""Tests of dolc_gym.physics against independent expectations.

Expectations come from the paper's Table 1, hand-derived values, first-principles kinetic and
potential energy of the two links written out here (not taken from the package), finite
differences and energy balances of simulated trajectories.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dolc_gym.physics import (
    PARAM_FIELDS,
    ArmParams,
    coriolis,
    coriolis_matrix,
    energy,
    forward_dynamics,
    forward_kinematics,
    friction,
    gravity,
    inverse_kinematics,
    jacobian,
    jacobian_dot,
    kinetic_energy,
    mass_matrix,
    potential_energy,
    rk4_step,
    simulate,
)

RNG_SEED = 20240601

# Paper Table 1, typed in by hand (not read from ArmParams).
TABLE1 = dict(m1=10.0, m2=10.0, I1=0.2, I2=0.15, l1=0.5, l2=0.5, lg1=0.2, lg2=0.2, b1=1.5, b2=1.0, g=9.81)

# A parameter set with Coulomb/Stribeck friction switched on.
STRIBECK = dict(fc1=2.0, fc2=1.0, fs1=3.0, fs2=1.5)


def _rng(k: int = 0) -> np.random.Generator:
    return np.random.default_rng(RNG_SEED + k)


# ---------------------------------------------------------------------------------------------
# First-principles helpers (written independently of the package's formulas).
# ---------------------------------------------------------------------------------------------


def _com_positions(p: ArmParams, q: np.ndarray):
    """Centres of mass of link 1 and link 2 (x, y) from the link geometry."""
    q = np.asarray(q, dtype=float)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    c1 = np.stack([p.lg1 * np.cos(q1), p.lg1 * np.sin(q1)], axis=-1)
    c2 = np.stack([p.l1 * np.cos(q1) + p.lg2 * np.cos(q12), p.l1 * np.sin(q1) + p.lg2 * np.sin(q12)], axis=-1)
    return c1, c2


def _hand_kinetic(p: ArmParams, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """Kinetic energy sum_i (1/2 m_i |v_ci|^2 + 1/2 I_i w_i^2) from explicit link velocities."""
    q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    w1, w12 = dq[..., 0], dq[..., 0] + dq[..., 1]
    v1x, v1y = -p.lg1 * np.sin(q1) * w1, p.lg1 * np.cos(q1) * w1
    v2x = -p.l1 * np.sin(q1) * w1 - p.lg2 * np.sin(q12) * w12
    v2y = p.l1 * np.cos(q1) * w1 + p.lg2 * np.cos(q12) * w12
    return 0.5 * (p.m1 * (v1x**2 + v1y**2) + p.I1 * w1**2 + p.m2 * (v2x**2 + v2y**2) + p.I2 * w12**2)


def _hand_potential(p: ArmParams, q: np.ndarray) -> np.ndarray:
    """Potential energy g (m1 y1 + m2 y2) of the two centres of mass."""
    c1, c2 = _com_positions(p, q)
    return p.g * (p.m1 * c1[..., 1] + p.m2 * c2[..., 1])


def _hand_friction(p: ArmParams, dq: np.ndarray) -> np.ndarray:
    """Friction B dq + [Fc + (Fs - Fc) exp(-(dq/vs)^2)] tanh(dq/v_eps), per joint."""
    dq = np.asarray(dq, dtype=float)
    b = np.array([p.b1, p.b2])
    fc = np.array([p.fc1, p.fc2])
    fs = np.array([p.fs1, p.fs2])
    return b * dq + (fc + (fs - fc) * np.exp(-((dq / p.vs) ** 2))) * np.tanh(dq / p.v_eps)


def _fd_grad(fun, x: np.ndarray, eps: float) -> np.ndarray:
    """Central finite-difference gradient of a scalar function of a 2-vector."""
    g = np.zeros(2)
    for k in range(2):
        e = np.zeros(2)
        e[k] = eps
        g[k] = (fun(x + e) - fun(x - e)) / (2 * eps)
    return g


def _dM_dq(p: ArmParams, q: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Partial derivatives dM/dq_k by central differences: array [k, i, j] = dM_ij/dq_k."""
    out = np.zeros((2, 2, 2))
    for k in range(2):
        e = np.zeros(2)
        e[k] = eps
        out[k] = (mass_matrix(p, q + e) - mass_matrix(p, q - e)) / (2 * eps)
    return out


def _random_states(n: int, k: int = 0):
    rng = _rng(k)
    q = rng.uniform(-math.pi, math.pi, size=(n, 2))
    dq = rng.uniform(-3.0, 3.0, size=(n, 2))
    tau = rng.uniform(-20.0, 20.0, size=(n, 2))
    return q, dq, tau


# ---------------------------------------------------------------------------------------------
# 1. Parameters
# ---------------------------------------------------------------------------------------------


def test_defaults_equal_table1():
    """ArmParams() defaults equal the paper's Table 1 values and Coulomb/Stribeck terms are off."""
    p = ArmParams()
    for name, value in TABLE1.items():
        assert getattr(p, name) == value, name
    for name in ("fc1", "fc2", "fs1", "fs2"):
        assert getattr(p, name) == 0.0


def test_to_vector_follows_param_fields_order():
    """to_vector() lists the fields in PARAM_FIELDS order and to_dict/from_dict round-trip."""
    p = ArmParams(m1=11.0, lg2=0.25, fc2=0.7)
    v = p.to_vector()
    assert v.shape == (len(PARAM_FIELDS),)
    assert v[PARAM_FIELDS.index("m1")] == 11.0
    assert v[PARAM_FIELDS.index("lg2")] == 0.25
    assert v[PARAM_FIELDS.index("fc2")] == 0.7
    assert ArmParams.from_dict(p.to_dict()) == p


@pytest.mark.parametrize(
    "field, value",
    [
        ("m1", -1.0),
        ("m2", 0.0),
        ("I1", 0.0),
        ("l2", -0.5),
        ("v_eps", 0.0),
        ("m1", float("nan")),
        ("lg2", float("nan")),
        ("I2", float("inf")),
        ("g", -float("inf")),
        ("b1", -0.1),
        ("b2", -1.0),
        ("fc1", -2.0),
        ("fs2", -0.5),
    ],
)
def test_invalid_values_raise_value_error_naming_field(field, value):
    """Non-positive masses, NaN, inf or negative friction raise ValueError naming the field."""
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        ArmParams(**{field: value})


@pytest.mark.parametrize("value", ["10", None, True, [1.0], 1 + 0j])
def test_non_number_raises_type_error(value):
    """A non-real-number field value (str, None, bool, list, complex) raises TypeError."""
    with pytest.raises(TypeError, match="m1"):
        ArmParams(m1=value)


def test_replace_revalidates():
    """replace() returns a validated copy: good changes apply, bad ones raise ValueError."""
    p = ArmParams().replace(b1=0, b2=0)
    assert (p.b1, p.b2) == (0.0, 0.0)
    assert p.m1 == TABLE1["m1"]
    with pytest.raises(ValueError, match="m2"):
        ArmParams().replace(m2=-3.0)


def test_from_dict_unknown_key_raises_type_error():
    """from_dict rejects an unknown key with TypeError naming it."""
    with pytest.raises(TypeError, match="mass3"):
        ArmParams.from_dict({"m1": 10.0, "mass3": 1.0})


def test_params_are_frozen():
    """ArmParams is immutable (frozen dataclass)."""
    p = ArmParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.m1 = 3.0  # type: ignore[misc]


# ---------------------------------------------------------------------------------------------
# 2. Mass matrix structure and batching
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "params",
    [ArmParams(), ArmParams(m1=1.0, m2=25.0, I1=0.01, I2=0.001, lg1=0.0, lg2=0.5, l1=0.8, l2=0.5)],
    ids=["table1", "extreme"],
)
def test_mass_matrix_symmetric_positive_definite_on_grid(params):
    """M(q) is symmetric positive definite on a q grid that includes q2 = 0 and q2 = +-pi."""
    q1 = np.linspace(-math.pi, math.pi, 9)
    q2 = np.concatenate([np.linspace(-math.pi, math.pi, 13), [0.0, math.pi / 2, math.pi]])
    Q = np.stack(np.meshgrid(q1, q2, indexing="ij"), axis=-1)
    M = mass_matrix(params, Q)
    assert M.shape == Q.shape[:-1] + (2, 2)
    np.testing.assert_array_equal(M, np.swapaxes(M, -1, -2))
    eig = np.linalg.eigvalsh(M)
    assert np.all(eig > 1e-6)


def test_mass_matrix_depends_only_on_q2():
    """Rotating the whole arm (changing q1) leaves M unchanged: M depends on q2 only."""
    p = ArmParams()
    q2 = np.linspace(-3, 3, 7)
    ref = mass_matrix(p, np.stack([np.zeros_like(q2), q2], axis=-1))
    for q1 in (-2.0, 0.7, 3.0):
        other = mass_matrix(p, np.stack([np.full_like(q2, q1), q2], axis=-1))
        np.testing.assert_allclose(other, ref, rtol=0, atol=1e-14)


def test_batch_shapes_and_broadcasting():
    """Functions map (..., 2) -> (..., 2) / (..., 2, 2) / (...) and broadcast q against dq."""
    p = ArmParams()
    rng = _rng(1)
    q = rng.uniform(-3, 3, size=(3, 4, 2))
    dq_single = np.array([0.7, -1.3])
    tau_row = rng.uniform(-5, 5, size=(4, 2))
    assert mass_matrix(p, q).shape == (3, 4, 2, 2)
    assert mass_matrix(p, q[0, 0]).shape == (2, 2)
    assert gravity(p, q).shape == (3, 4, 2)
    assert coriolis(p, q, dq_single).shape == (3, 4, 2)
    assert coriolis_matrix(p, q, dq_single).shape == (3, 4, 2, 2)
    assert kinetic_energy(p, q, dq_single).shape == (3, 4)
    assert energy(p, q, dq_single).shape == (3, 4)
    assert forward_dynamics(p, q, dq_single, tau_row).shape == (3, 4, 2)
    assert jacobian(p, q).shape == (3, 4, 2, 2)
    assert jacobian_dot(p, q, dq_single).shape == (3, 4, 2, 2)
    assert forward_kinematics(p, q).shape == (3, 4, 2)
    # Each batch element equals the unbatched evaluation at that element.
    M = mass_matrix(p, q)
    a = forward_dynamics(p, q, dq_single, tau_row)
    for i in range(3):
        for j in range(4):
            np.testing.assert_allclose(M[i, j], mass_matrix(p, q[i, j]), rtol=0, atol=1e-14)
            np.testing.assert_allclose(
                a[i, j], forward_dynamics(p, q[i, j], dq_single, tau_row[j]), rtol=1e-13, atol=1e-12
            )


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((4, 3)), 1.0])
def test_bad_shape_raises(bad):
    """An input whose last axis is not 2 raises ValueError."""
    with pytest.raises(ValueError):
        mass_matrix(ArmParams(), bad)


# ---------------------------------------------------------------------------------------------
# 3. Hand-derived values
# ---------------------------------------------------------------------------------------------


def test_gravity_hand_value_at_horizontal_stretch():
    """At q = (0, 0) gravity = ((m1 lg1 + m2 l1) g + m2 lg2 g, m2 lg2 g) = (88.29, 19.62) N m."""
    m1, m2, l1, lg1, lg2, g = 10.0, 10.0, 0.5, 0.2, 0.2, 9.81
    expected = np.array([(m1 * lg1 + m2 * l1) * g + m2 * lg2 * g, m2 * lg2 * g])
    np.testing.assert_allclose(expected, [88.29, 19.62], rtol=1e-14)
    np.testing.assert_allclose(gravity(ArmParams(), [0.0, 0.0]), expected, rtol=1e-13)


def test_gravity_vanishes_when_arm_points_up_and_with_g_zero():
    """Gravity torque is zero for the upright arm q = (pi/2, 0) and for any q when g = 0."""
    np.testing.assert_allclose(gravity(ArmParams(), [math.pi / 2, 0.0]), [0.0, 0.0], atol=1e-12)
    q = _random_states(5)[0]
    np.testing.assert_array_equal(gravity(ArmParams(g=0.0), q), np.zeros_like(q))


def test_mass_matrix_hand_values():
    """M at q2 = pi/2 and q2 = 0 equals the hand-evaluated Table 1 formulas."""
    m1, m2, I1, I2, l1, lg1, lg2 = 10.0, 10.0, 0.2, 0.15, 0.5, 0.2, 0.2
    # q2 = pi/2: cos q2 = 0.
    m11 = I1 + I2 + m1 * lg1**2 + m2 * (l1**2 + lg2**2)
    m12 = I2 + m2 * lg2**2
    m22 = I2 + m2 * lg2**2
    np.testing.assert_allclose([m11, m12, m22], [3.65, 0.55, 0.55], rtol=1e-14)
    np.testing.assert_allclose(mass_matrix(ArmParams(), [0.3, math.pi / 2]), [[m11, m12], [m12, m22]], atol=1e-13)
    # q2 = 0: cos q2 = 1.
    np.testing.assert_allclose(mass_matrix(ArmParams(), [-1.1, 0.0]), [[5.65, 1.55], [1.55, 0.55]], atol=1e-13)


def test_kinetic_and_potential_energy_match_first_principles():
    """kinetic/potential energy equal the sum over links of 1/2 m v^2 + 1/2 I w^2 and m g y."""
    for params in (ArmParams(), ArmParams(m1=3.0, m2=7.0, I1=0.05, I2=0.3, l1=0.7, lg1=0.4, lg2=0.1, g=3.7)):
        q, dq, _ = _random_states(50, k=2)
        np.testing.assert_allclose(kinetic_energy(params, q, dq), _hand_kinetic(params, q, dq), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(potential_energy(params, q), _hand_potential(params, q), rtol=1e-12, atol=1e-12)
        M = mass_matrix(params, q)
        np.testing.assert_allclose(
            np.einsum("ni,nij,nj->n", dq, M, dq), 2 * _hand_kinetic(params, q, dq), rtol=1e-12
        )


def test_friction_hand_values():
    """Friction equals B dq for viscous-only params and the Stribeck formula otherwise."""
    dq = np.array([[1.0, -2.0], [0.0, 0.0], [0.05, -0.003], [-4.0, 10.0]])
    np.testing.assert_allclose(friction(ArmParams(), dq[0]), [1.5, -2.0], rtol=1e-14)
    p = ArmParams(**STRIBECK)
    np.testing.assert_allclose(friction(p, dq), _hand_friction(p, dq), rtol=1e-13, atol=1e-14)
    # Far from zero velocity the Stribeck bump has died out: B dq + Fc sign(dq).
    np.testing.assert_allclose(friction(p, [5.0, -5.0]), [1.5 * 5 + 2.0, -1.0 * 5 - 1.0], rtol=1e-12)
    # Friction always opposes motion (non-negative power).
    assert np.all(np.sum(friction(p, dq) * dq, axis=-1) >= 0)


# ---------------------------------------------------------------------------------------------
# 4. Structural identities by finite differences
# ---------------------------------------------------------------------------------------------


def test_gravity_is_gradient_of_potential_energy():
    """gravity(q) equals the central finite-difference gradient of potential_energy."""
    p = ArmParams(m1=4.0, lg1=0.3, lg2=0.35, l1=0.6)
    q_all, _, _ = _random_states(20, k=3)
    for q in q_all:
        fd = _fd_grad(lambda x: float(potential_energy(p, x)), q, 1e-5)
        np.testing.assert_allclose(gravity(p, q), fd, rtol=0, atol=1e-6)
        # Independent potential too.
        fd_hand = _fd_grad(lambda x: float(_hand_potential(p, x)), q, 1e-5)
        np.testing.assert_allclose(gravity(p, q), fd_hand, rtol=0, atol=1e-6)


def test_coriolis_vector_equals_matrix_times_dq():
    """coriolis(q, dq) equals coriolis_matrix(q, dq) @ dq on random states."""
    p = ArmParams()
    q, dq, _ = _random_states(40, k=4)
    C = coriolis_matrix(p, q, dq)
    np.testing.assert_allclose(coriolis(p, q, dq), np.einsum("nij,nj->ni", C, dq), rtol=1e-12, atol=1e-12)


def test_mdot_minus_2c_is_skew_symmetric():
    """dM/dt - 2C is skew-symmetric, with dM/dt from central differences of M along dq."""
    p = ArmParams()
    q_all, dq_all, _ = _random_states(20, k=5)
    eps = 1e-6
    nontrivial = 0.0
    for q, dq in zip(q_all, dq_all):
        Mdot = (mass_matrix(p, q + eps * dq) - mass_matrix(p, q - eps * dq)) / (2 * eps)
        N = Mdot - 2 * coriolis_matrix(p, q, dq)
        np.testing.assert_allclose(N + N.T, np.zeros((2, 2)), atol=1e-7)
        nontrivial = max(nontrivial, abs(N[0, 1]))
    assert nontrivial > 0.1  # the skew part itself is not trivially zero


def test_coriolis_matches_christoffel_formula():
    """c_i = sum_jk 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) dq_j dq_k with dM/dq by differences."""
    for params in (ArmParams(), ArmParams(m2=4.0, l1=0.8, lg2=0.35)):
        q_all, dq_all, _ = _random_states(20, k=6)
        for q, dq in zip(q_all, dq_all):
            dM = _dM_dq(params, q)  # dM[k, i, j] = dM_ij / dq_k
            gamma = 0.5 * (
                np.einsum("kij->ijk", dM) + np.einsum("jik->ijk", dM) - np.einsum("ijk->ijk", dM)
            )
            # gamma[i, j, k] = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i)
            c = np.einsum("ijk,j,k->i", gamma, dq, dq)
            np.testing.assert_allclose(coriolis(params, q, dq), c, rtol=0, atol=1e-7)


# ---------------------------------------------------------------------------------------------
# 5. Forward dynamics
# ---------------------------------------------------------------------------------------------


def test_forward_dynamics_satisfies_equation_of_motion():
    """M ddq + v + g + f == tau for ddq = forward_dynamics(q, dq, tau), including Stribeck friction."""
    for params in (ArmParams(), ArmParams(**STRIBECK)):
        q, dq, tau = _random_states(50, k=7)
        dq[:5] *= 0.01  # some states in the steep part of the friction curve
        ddq = forward_dynamics(params, q, dq, tau)
        lhs = (
            np.einsum("nij,nj->ni", mass_matrix(params, q), ddq)
            + coriolis(params, q, dq)
            + gravity(params, q)
            + _hand_friction(params, dq)
        )
        np.testing.assert_allclose(lhs, tau, rtol=0, atol=1e-10)


def test_forward_dynamics_satisfies_lagrange_equations_by_finite_differences():
    """d/dt(dT/ddq) - dT/dq + dV/dq == tau - f, with T, V written from first principles here."""
    params = ArmParams(**STRIBECK)
    q_all, dq_all, tau_all = _random_states(10, k=8)
    d_in, d_out = 1e-3, 1e-4

    def momentum(q, dq):
        # T is quadratic in dq, so the central difference is exact up to round-off.
        return _fd_grad(lambda v: _hand_kinetic(params, q, v), dq, d_in)

    for q, dq, tau in zip(q_all, dq_all, tau_all):
        ddq = forward_dynamics(params, q, dq, tau)
        dpdt = (momentum(q + d_out * dq, dq + d_out * ddq) - momentum(q - d_out * dq, dq - d_out * ddq)) / (
            2 * d_out
        )
        dTdq = _fd_grad(lambda x: _hand_kinetic(params, x, dq), q, 1e-5)
        dVdq = _fd_grad(lambda x: _hand_potential(params, x), q, 1e-5)
        residual = dpdt - dTdq + dVdq - (tau - _hand_friction(params, dq))
        np.testing.assert_allclose(residual, 0.0, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# 6-7. Simulation energy checks
# ---------------------------------------------------------------------------------------------


def _energy_drift(p: ArmParams, dt: float, t_end: float = 5.0) -> float:
    n = int(round(t_end / dt))
    out = simulate(p, (0.3, -1.0), (1.0, -2.0), np.zeros((n, 2)), dt)
    assert out["q"].shape == (n + 1, 2) and out["dq"].shape == (n + 1, 2)
    e = energy(p, out["q"], out["dq"])
    return float(np.max(np.abs(e - e[0])))


def test_energy_conserved_without_friction_and_rk4_order():
    """With b = 0 and tau = 0, energy drift over 5 s is < 1e-5 J at 1 ms and scales ~h^4."""
    p = ArmParams().replace(b1=0, b2=0)
    drift_1ms = _energy_drift(p, 1e-3)
    drift_2ms = _energy_drift(p, 2e-3)
    assert drift_1ms < 1e-5
    ratio = drift_2ms / drift_1ms
    assert 10.0 < ratio < 24.0, ratio


@pytest.mark.parametrize(
    "params, substeps",
    [(ArmParams(), 100), (ArmParams().replace(**STRIBECK), 200)],
    ids=["viscous", "coulomb_stribeck"],
)
def test_energy_balance_with_friction_and_torque(params, substeps):
    """E(t) - E(0) + dissipated(t) - work(t) == 0 to 1e-9 J; dissipated never decreases."""
    dt, n = 1e-2, 100  # 1 s, inner RK4 step dt / substeps <= 1e-4 s
    q0 = np.array([[0.3, -1.0], [-1.2, 0.8]])
    dq0 = np.array([[1.0, -2.0], [-0.5, 3.0]])
    tau = np.broadcast_to(np.array([1.0, -0.5]), (n, 2))
    out = simulate(params, q0, dq0, tau, dt, substeps=substeps)
    assert out["q"].shape == (n + 1, 2, 2)
    assert out["dissipated"].shape == (n + 1, 2) and out["work"].shape == (n + 1, 2)
    e = energy(params, out["q"], out["dq"])
    balance = e - e[0] + out["dissipated"] - out["work"]
    assert np.max(np.abs(balance)) < 1e-9
    assert np.all(np.diff(out["dissipated"], axis=0) >= 0.0)
    # Non-trivial: friction removed real energy, the torque did real work, and velocities
    # crossed zero (the steep part of the Coulomb/Stribeck curve was exercised).
    assert np.all(out["dissipated"][-1] > 1.0)
    assert np.all(np.abs(out["work"][-1]) > 0.1)
    assert np.all(np.ptp(np.sign(out["dq"]), axis=0) == 2)


def test_work_equals_kinetic_energy_gain_without_gravity_or_friction():
    """With g = 0, no friction, from rest under constant tau, work equals the kinetic energy gained."""
    p = ArmParams(g=0.0, b1=0.0, b2=0.0)
    n = 50
    out = simulate(p, (0.2, -0.4), (0.0, 0.0), np.tile([2.0, -1.0], (n, 1)), 1e-2, substeps=10)
    ke = kinetic_energy(p, out["q"], out["dq"])
    np.testing.assert_allclose(out["work"], ke, atol=1e-9)
    np.testing.assert_array_equal(out["dissipated"], 0.0)
    assert ke[-1] > 1.0


# ---------------------------------------------------------------------------------------------
# 8. Kinematics
# ---------------------------------------------------------------------------------------------


def test_forward_kinematics_hand_values():
    """FK: q = (0, 0) gives (l1 + l2, 0); q = (pi/2, -pi/2) gives (l2, l1)."""
    p = ArmParams(l1=0.5, l2=0.3)
    np.testing.assert_allclose(forward_kinematics(p, [0.0, 0.0]), [0.8, 0.0], atol=1e-15)
    np.testing.assert_allclose(forward_kinematics(p, [math.pi / 2, -math.pi / 2]), [0.3, 0.5], atol=1e-15)


@pytest.mark.parametrize("elbow", [-1, 1])
@pytest.mark.parametrize("l2", [0.5, 0.3], ids=["equal_links", "unequal_links"])
def test_ik_fk_round_trip(elbow, l2):
    """FK(IK(x, elbow)) == x on random reachable points and sign(q2) == elbow."""
    p = ArmParams(l2=l2)
    rng = _rng(9)
    r_min, r_max = abs(p.l1 - p.l2) + 0.02, p.l1 + p.l2 - 0.02
    r = rng.uniform(r_min, r_max, 200)
    a = rng.uniform(-math.pi, math.pi, 200)
    x = np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)
    q = inverse_kinematics(p, x, elbow=elbow)
    assert q.shape == (200, 2)
    np.testing.assert_allclose(forward_kinematics(p, q), x, atol=1e-12)
    assert np.all(np.sign(q[:, 1]) == elbow)


def test_ik_inverts_fk_on_joint_space():
    """IK(FK(q)) recovers q (mod 2 pi) when elbow matches the sign of q2."""
    p = ArmParams()
    rng = _rng(10)
    q = np.stack([rng.uniform(-math.pi, math.pi, 100), rng.uniform(0.1, math.pi - 0.1, 100)], axis=-1)
    q[::2, 1] *= -1
    for sign in (-1, 1):
        sel = np.sign(q[:, 1]) == sign
        q_back = inverse_kinematics(p, forward_kinematics(p, q[sel]), elbow=sign)
        diff = np.angle(np.exp(1j * (q_back - q[sel])))
        np.testing.assert_allclose(diff, 0.0, atol=1e-9)


def test_ik_out_of_reach_raises():
    """Targets beyond l1 + l2, inside |l1 - l2|, non-finite, or a bad elbow raise ValueError."""
    p = ArmParams()
    with pytest.raises(ValueError, match="reach"):
        inverse_kinematics(p, [1.01, 0.0])
    with pytest.raises(ValueError, match="reach"):
        inverse_kinematics(p, [[0.5, 0.5], [0.0, 1.2]])
    with pytest.raises(ValueError, match="reach"):
        inverse_kinematics(ArmParams(l2=0.3), [0.1, 0.05])
    with pytest.raises(ValueError):
        inverse_kinematics(p, [float("nan"), 0.3])
    with pytest.raises(ValueError, match="elbow"):
        inverse_kinematics(p, [0.5, 0.5], elbow=0)


def test_jacobian_matches_finite_differences_of_fk():
    """jacobian(q) equals central differences of forward_kinematics (tol 1e-7)."""
    p = ArmParams(l1=0.6, l2=0.4)
    q_all, _, _ = _random_states(25, k=11)
    eps = 1e-6
    for q in q_all:
        fd = np.zeros((2, 2))
        for k in range(2):
            e = np.zeros(2)
            e[k] = eps
            fd[:, k] = (forward_kinematics(p, q + e) - forward_kinematics(p, q - e)) / (2 * eps)
        np.testing.assert_allclose(jacobian(p, q), fd, rtol=0, atol=1e-7)


def test_jacobian_dot_matches_finite_differences_along_dq():
    """jacobian_dot(q, dq) equals (J(q + eps dq) - J(q - eps dq)) / (2 eps)."""
    p = ArmParams(l1=0.6, l2=0.4)
    q_all, dq_all, _ = _random_states(25, k=12)
    eps = 1e-6
    for q, dq in zip(q_all, dq_all):
        fd = (jacobian(p, q + eps * dq) - jacobian(p, q - eps * dq)) / (2 * eps)
        np.testing.assert_allclose(jacobian_dot(p, q, dq), fd, rtol=0, atol=1e-7)


# ---------------------------------------------------------------------------------------------
# 9. Tip payload
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mp", [0.5, 3.0, 20.0])
def test_tip_payload_equals_point_mass_at_tip(mp):
    """Payload params: total mass m1+m2+mp, g += J^T (0, mp g), M += mp J^T J, T and V add a point mass."""
    p = ArmParams()
    pp = p.with_tip_payload(mp)
    assert pp.m1 + pp.m2 == pytest.approx(p.m1 + p.m2 + mp, rel=1e-15)
    assert (pp.m1, pp.I1, pp.l1, pp.l2, pp.lg1) == (p.m1, p.I1, p.l1, p.l2, p.lg1)
    # Link-2 first moment about joint 2 gains mp * l2.
    assert pp.m2 * pp.lg2 == pytest.approx(p.m2 * p.lg2 + mp * p.l2, rel=1e-13)
    # Link-2 inertia about joint 2 gains mp * l2^2 (parallel-axis rule).
    assert pp.I2 + pp.m2 * pp.lg2**2 == pytest.approx(p.I2 + p.m2 * p.lg2**2 + mp * p.l2**2, rel=1e-13)
    q, dq, _ = _random_states(30, k=13)
    J = jacobian(p, q)
    g_point = np.einsum("nji,j->ni", J, np.array([0.0, mp * p.g]))
    np.testing.assert_allclose(gravity(pp, q), gravity(p, q) + g_point, rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(
        mass_matrix(pp, q), mass_matrix(p, q) + mp * np.einsum("nki,nkj->nij", J, J), rtol=1e-12, atol=1e-12
    )
    tip = forward_kinematics(p, q)
    np.testing.assert_allclose(
        potential_energy(pp, q), potential_energy(p, q) + mp * p.g * tip[:, 1], rtol=1e-12, atol=1e-11
    )


def test_tip_payload_zero_and_invalid():
    """Zero payload leaves the parameters unchanged; negative or NaN payload raises ValueError."""
    p = ArmParams()
    assert p.with_tip_payload(0.0) == p
    with pytest.raises(ValueError):
        p.with_tip_payload(-1.0)
    with pytest.raises(ValueError):
        p.with_tip_payload(float("nan"))
    with pytest.raises(ValueError):
        p.with_tip_payload(float("inf"))


# ---------------------------------------------------------------------------------------------
# 10. rk4_step
# ---------------------------------------------------------------------------------------------


def test_rk4_step_batch_broadcasting():
    """rk4_step broadcasts q (5,2), dq (2,), tau (3,1,2) to (3,5,2), element-wise equal to single steps."""
    p = ArmParams()
    rng = _rng(14)
    q = rng.uniform(-2, 2, size=(5, 2))
    dq = np.array([0.4, -0.9])
    tau = rng.uniform(-10, 10, size=(3, 1, 2))
    qn, dqn = rk4_step(p, q, dq, tau, 1e-3, substeps=2)
    assert qn.shape == (3, 5, 2) and dqn.shape == (3, 5, 2)
    for i in range(3):
        for j in range(5):
            qs, dqs = rk4_step(p, q[j], dq, tau[i, 0], 1e-3, substeps=2)
            np.testing.assert_allclose(qn[i, j], qs, rtol=1e-13, atol=1e-14)
            np.testing.assert_allclose(dqn[i, j], dqs, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("substeps", [0, -1, 1.5, "2"])
def test_rk4_step_bad_substeps_raise(substeps):
    """substeps must be a positive integer."""
    with pytest.raises(ValueError, match="substeps"):
        rk4_step(ArmParams(), [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], 1e-3, substeps=substeps)


@pytest.mark.parametrize("dt", [0.0, -1e-3, float("nan"), float("inf")])
def test_rk4_step_bad_dt_raise(dt):
    """dt must be positive and finite."""
    with pytest.raises(ValueError, match="dt"):
        rk4_step(ArmParams(), [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], dt)


def test_free_fall_from_horizontal_rest():
    """From horizontal rest with tau = 0 joint 1 accelerates downwards at -M^-1 g (hand values)."""
    p = ArmParams()
    # Hand values at q = (0, 0): M = [[5.65, 1.55], [1.55, 0.55]], g = (88.29, 19.62).
    M0 = np.array([[5.65, 1.55], [1.55, 0.55]])
    ddq_hand = np.linalg.solve(M0, -np.array([88.29, 19.62]))
    assert ddq_hand[0] < 0
    np.testing.assert_allclose(forward_dynamics(p, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]), ddq_hand, rtol=1e-12)
    dt = 1e-3
    q1, dq1 = rk4_step(p, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], dt)
    assert dq1[0] < 0 and q1[0] < 0
    # Taylor expansion from rest. At dq = 0 the jerk is d(ddq)/dt = -M^-1 B ddq (the q-dependence
    # enters only through dq = 0 and Coriolis terms are quadratic in dq), so
    # dq = ddq dt + jerk dt^2 / 2 + O(dt^3) and q = ddq dt^2 / 2 + jerk dt^3 / 6 + O(dt^4).
    jerk = -np.linalg.solve(M0, np.diag([1.5, 1.0]) @ ddq_hand)
    np.testing.assert_allclose(dq1, ddq_hand * dt + 0.5 * jerk * dt**2, rtol=1e-4)
    np.testing.assert_allclose(q1, 0.5 * ddq_hand * dt**2 + jerk * dt**3 / 6, rtol=1e-4)


def test_rk4_substeps_equal_repeated_steps():
    """rk4_step(dt, substeps=4) equals four successive rk4_step(dt/4) calls."""
    p = ArmParams(**STRIBECK)
    q, dq, tau = np.array([0.3, -1.0]), np.array([1.0, -2.0]), np.array([3.0, -1.0])
    qa, dqa = rk4_step(p, q, dq, tau, 4e-3, substeps=4)
    qb, dqb = q, dq
    for _ in range(4):
        qb, dqb = rk4_step(p, qb, dqb, tau, 1e-3)
    np.testing.assert_allclose(qa, qb, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(dqa, dqb, rtol=1e-14, atol=1e-15)


def test_rk4_step_converges_with_fourth_order():
    """The one-step global error of rk4_step over 0.2 s shrinks ~16x when the step is halved."""
    p = ArmParams()
    q0, dq0, tau = np.array([0.3, -1.0]), np.array([1.0, -2.0]), np.array([5.0, -2.0])
    q_ref, _ = rk4_step(p, q0, dq0, tau, 0.2, substeps=1600)
    errs = [np.max(np.abs(rk4_step(p, q0, dq0, tau, 0.2, substeps=n)[0] - q_ref)) for n in (10, 20)]
    assert 10.0 < errs[0] / errs[1] < 24.0

"""Two-link rigid arm in a vertical plane: parameters, dynamics, kinematics, RK4.

Conventions (paper Sec. 4, Fig. 3, Table 1)
-------------------------------------------
* ``q1`` is link 1's angle from the +x axis, ``q2`` is link 2's angle relative to link 1
  (rad, counter-clockwise positive). Gravity ``g`` acts along -y; ``g = 0`` gives a horizontal arm.
* Link ``i`` has mass ``m_i`` (kg), inertia ``I_i`` about its own centre of mass (kg m^2), length
  ``l_i`` (m), and its centre of mass ``lg_i`` (m) from its proximal joint along the link.
* Joint friction ``f(dq) = B dq + [Fc + (Fs - Fc) exp(-(dq/vs)^2)] tanh(dq/v_eps)`` per joint:
  viscous (Table 1) plus optional Coulomb/Stribeck terms (zero by default) smoothed by ``tanh``.
* Equation of motion, paper eq. (1)-(2) with the friction written out::

      M(q) ddq + v(q, dq) + f(dq) + g(q) = tau        (tau: total joint torque, N m)

Derivation (Lagrangian). With ``c2 = cos q2``, ``c1 = cos q1``, ``c12 = cos(q1 + q2)`` and the
centres of mass at ``p1 = lg1 (c1, s1)`` and ``p2 = l1 (c1, s1) + lg2 (c12, s12)``::

    T = 1/2 dq^T M(q) dq,
    M11 = I1 + I2 + m1 lg1^2 + m2 (l1^2 + lg2^2 + 2 l1 lg2 c2)
    M12 = M21 = I2 + m2 (lg2^2 + l1 lg2 c2),      M22 = I2 + m2 lg2^2
    V = g (m1 lg1 s1 + m2 (l1 s1 + lg2 s12))
    g(q) = dV/dq = (g ((m1 lg1 + m2 l1) c1 + m2 lg2 c12),  g m2 lg2 c12)
    v(q, dq) = C(q, dq) dq with h = m2 l1 lg2 s2 and the Christoffel-symbol matrix
    C = [[-h dq2, -h (dq1 + dq2)], [h dq1, 0]],  so v = (-h (2 dq1 dq2 + dq2^2),  h dq1^2).

Implementation note: every formula is written once, in a scalar-component function decorated
with :func:`numba.extending.register_jitable` (inlined into the caller, so that the compiled kernel's
loop over arms is one straight-line body the compiler can vectorise). The public functions below
call those functions on NumPy arrays of shape ``(..., 2)`` (batch first, broadcasting), and the
compiled closed-loop kernel (:mod:`dolc_gym.loop`) calls the very same functions on floats: one
physics for single and batched environments. Sines and cosines come from :func:`_sincos`, plain
arithmetic (no call into the C library), about 2.5x faster than the library's and vectorisable;
within 1 ulp of the C library's ``sin``/``cos`` (tested).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba.extending import register_jitable

from ._checks import SettingTypeError, got, is_real

__all__ = [
    "ArmParams",
    "PARAM_FIELDS",
    "inverse_dynamics",
    "holding_torque",
    "mass_matrix",
    "coriolis",
    "coriolis_matrix",
    "gravity",
    "friction",
    "forward_dynamics",
    "energy",
    "kinetic_energy",
    "potential_energy",
    "forward_kinematics",
    "jacobian",
    "jacobian_dot",
    "inverse_kinematics",
    "rk4_step",
    "simulate",
]

#: Order of :class:`ArmParams` fields in the flat vector used by the compiled kernel.
PARAM_FIELDS = (
    "m1", "m2", "I1", "I2", "l1", "l2", "lg1", "lg2", "b1", "b2", "g",
    "fc1", "fc2", "fs1", "fs2", "vs", "v_eps",
)
_P = {name: i for i, name in enumerate(PARAM_FIELDS)}


@dataclass(frozen=True)
class ArmParams:
    """Physical parameters of the two-link arm; defaults are the paper's Table 1.

    Attributes:
        m1, m2: link masses (kg).
        I1, I2: link inertias about each link's centre of mass (kg m^2).
        l1, l2: link lengths (m).
        lg1, lg2: joint-to-centre-of-mass distances (m), ``0 <= lg_i <= l_i``.
        b1, b2: viscous joint friction (N m s/rad).
        g: gravitational acceleration along -y (m/s^2); 0 for a horizontal arm.
        fc1, fc2: Coulomb friction torques (N m); 0 by default.
        fs1, fs2: static (Stribeck break-away) friction torques (N m); 0 by default.
        vs: Stribeck velocity (rad/s).
        v_eps: velocity scale of the ``tanh`` that smooths ``sign(dq)`` (rad/s).
    """

    m1: float = 10.0
    m2: float = 10.0
    I1: float = 0.2
    I2: float = 0.15
    l1: float = 0.5
    l2: float = 0.5
    lg1: float = 0.2
    lg2: float = 0.2
    b1: float = 1.5
    b2: float = 1.0
    g: float = 9.81
    fc1: float = 0.0
    fc2: float = 0.0
    fs1: float = 0.0
    fs2: float = 0.0
    vs: float = 0.1
    v_eps: float = 0.01

    def __post_init__(self) -> None:
        for name in PARAM_FIELDS:
            value = getattr(self, name)
            if not is_real(value):  # also a ValueError
                raise SettingTypeError(f"ArmParams.{name} must be a real number (float), got {got(value)}")
            if not math.isfinite(float(value)):
                raise ValueError(f"ArmParams.{name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("m1", "m2", "I1", "I2", "l1", "l2", "vs", "v_eps"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"ArmParams.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("lg1", "lg2", "b1", "b2", "g", "fc1", "fc2", "fs1", "fs2"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"ArmParams.{name} must be non-negative, got {getattr(self, name)!r}")
        for lg, l in (("lg1", "l1"), ("lg2", "l2")):
            if getattr(self, lg) > getattr(self, l) * (1.0 + 1e-12):  # (rounding slack for with_tip_payload)
                raise ValueError(f"ArmParams.{lg} (centre of mass, m) must lie on its link: 0 <= {lg} <= {l} = "
                                 f"{getattr(self, l)!r}, got {getattr(self, lg)!r}")

    def to_vector(self) -> np.ndarray:
        """Return the parameters as a float64 vector in :data:`PARAM_FIELDS` order."""
        return np.array([getattr(self, name) for name in PARAM_FIELDS], dtype=np.float64)

    def to_dict(self) -> dict[str, float]:
        """Return the parameters as a plain ``{name: value}`` dict (JSON-serialisable)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ArmParams":
        """Build from a dict; unknown keys raise ``TypeError`` naming them."""
        unknown = set(data) - set(PARAM_FIELDS)
        if unknown:
            raise TypeError(f"unknown ArmParams fields {sorted(unknown)}; valid: {list(PARAM_FIELDS)}")
        return cls(**data)

    def replace(self, **changes: float) -> "ArmParams":
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_tip_payload(self, mass_kg: float) -> "ArmParams":
        """Return the parameters with a point mass ``mass_kg`` (kg) rigidly fixed at link 2's tip.

        The payload is folded into link 2 exactly: new mass ``m2 + mp``, centre of mass
        ``(m2 lg2 + mp l2) / (m2 + mp)`` and inertia about the new centre by the parallel-axis rule.
        """
        mp = float(mass_kg)
        if not math.isfinite(mp) or mp < 0.0:
            raise ValueError(f"payload mass must be finite and non-negative, got {mass_kg!r}")
        m2 = self.m2 + mp
        lg2 = (self.m2 * self.lg2 + mp * self.l2) / m2
        I2 = self.I2 + self.m2 * (self.lg2 - lg2) ** 2 + mp * (self.l2 - lg2) ** 2
        return self.replace(m2=m2, lg2=lg2, I2=I2)


# ---------------------------------------------------------------------------------------------
# sin and cos in plain arithmetic (vectorisable): fdlibm's kernels after a Cody-Waite reduction
# ---------------------------------------------------------------------------------------------
_TWO_OVER_PI = 6.36619772367581382433e-01
_SINCOS_MAX_RAD = 1048576.0 * 1.5707963267948966  # 2^20 pi/2: the range of the two-part reduction
_PIO2_HI = 1.57079632673412561417e+00  # first 33 bits of pi/2: k * _PIO2_HI is exact for |k| < 2^20
_PIO2_LO = 6.07710050650619224932e-11  # pi/2 - _PIO2_HI
_S1, _S2, _S3, _S4, _S5, _S6 = (-1.66666666666666324348e-01, 8.33333333332248946124e-03,
                                -1.98412698298579493134e-04, 2.75573137070700676789e-06,
                                -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C1, _C2, _C3, _C4, _C5, _C6 = (4.16666666666666019037e-02, -1.38888888888741095749e-03,
                                2.48015872894767294178e-05, -2.75573143513906633035e-07,
                                2.08757232129817482790e-09, -1.13596475577881948265e-11)


@register_jitable
def _sincos(x):
    """``(sin x, cos x)`` of an angle ``x`` (rad) in plain floating-point arithmetic.

    ``x = k pi/2 + r`` with ``|r| <= pi/4`` (Cody-Waite, ``r`` carried as ``r + t`` to ~2^-100),
    then fdlibm's minimax polynomials for ``sin r`` and ``cos r`` and the quadrant ``k mod 4`` chosen
    by exact multiplications by 0 and +-1 (no branches, so a loop over arms vectorises). Within
    1 ulp of the C library's ``sin``/``cos`` (the same number ~97 % of the time), or within ~1e-25
    absolute next to their zeros (the reduction carries pi/2 to 86 bits), for ``|x| < 2^20 pi/2``
    (joint angles are a few rad); beyond that it returns NaN (the C library would give the sine of
    the double, but only a diverged simulation gets there, and NaN stops it as non-finite rather
    than letting unbounded polynomials overflow the trial's sums). Works on floats (compiled) and
    NumPy arrays, bit for bit alike.
    """
    # beyond the reduction's range (a diverged simulation: 260,000 turns) the polynomials would
    # grow without bound: there the result is NaN, so the kernel stops the arm as non-finite. Adding
    # 0 + 0 (or 1e308 + 1e308 = inf) is exact, a select that also works on NumPy arrays.
    big = np.float64(abs(x) >= _SINCOS_MAX_RAD) * 1e308
    x = (x + big) + big
    k = np.rint(x * _TWO_OVER_PI)
    hi = x - k * _PIO2_HI
    r = hi - k * _PIO2_LO
    t = (hi - r) - k * _PIO2_LO
    z = r * r
    v = z * r
    ps = _S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))
    s = r - ((z * (0.5 * t - v * ps) - t) - v * _S1)
    w = z * z
    pc = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    u = 1.0 - hz
    c = u + (((1.0 - u) - hz) + (z * pc - r * t))
    # the quadrant's bits in floating point (exact: k is a whole number below 2^21), not by a conversion
    # to int64, which has no packed instruction before AVX-512 (a loop over arms would not vectorise)
    half = np.floor(0.5 * k)
    odd = k - 2.0 * half  # k mod 2
    even = 1.0 - odd
    sign_s = 1.0 - 2.0 * (half - 2.0 * np.floor(0.5 * half))  # bit 1 of k
    half1 = np.floor(0.5 * (k + 1.0))
    sign_c = 1.0 - 2.0 * (half1 - 2.0 * np.floor(0.5 * half1))  # bit 1 of k + 1
    return sign_s * (s * even + c * odd), sign_c * (c * even + s * odd)


# ---------------------------------------------------------------------------------------------
# Scalar-component formulas (one source for NumPy and the compiled kernel).
# ``pv`` is the flat parameter vector (ArmParams.to_vector()).
# ---------------------------------------------------------------------------------------------


@register_jitable
def _mass_of(pv, c2):
    """Inertia matrix entries (M11, M12, M22) in kg m^2 (module docstring), from ``c2 = cos q2``."""
    m1, m2, I1, I2, l1, lg1, lg2 = pv[0], pv[1], pv[2], pv[3], pv[4], pv[6], pv[7]
    m22 = I2 + m2 * lg2 * lg2
    m12 = m22 + m2 * l1 * lg2 * c2
    m11 = I1 + m1 * lg1 * lg1 + m2 * l1 * l1 + 2.0 * m12 - m22
    return m11, m12, m22


@register_jitable(inline="always")
def _mass_terms(pv, q2):
    """Inertia matrix entries (M11, M12, M22) in kg m^2 at ``q2`` (rad)."""
    _, c2 = _sincos(q2)
    return _mass_of(pv, c2)


@register_jitable
def _coriolis_of(pv, s2, dq1, dq2):
    """Centrifugal/Coriolis vector v(q, dq) of eq. (2), N m, from ``s2 = sin q2``."""
    h = pv[1] * pv[4] * pv[7] * s2
    return -h * (2.0 * dq1 * dq2 + dq2 * dq2), h * dq1 * dq1


@register_jitable(inline="always")
def _coriolis_terms(pv, q2, dq1, dq2):
    """Centrifugal/Coriolis vector v(q, dq) of eq. (2), N m."""
    s2, _ = _sincos(q2)
    return _coriolis_of(pv, s2, dq1, dq2)


@register_jitable
def _gravity_of(pv, s1, c1, s2, c2):
    """Gravity vector g(q) of eq. (2), N m (gravity along -y), from the sines and cosines of q1, q2.

    ``cos(q1 + q2)`` is formed by the addition rule so that one stage of the dynamics needs only
    the sines and cosines of ``q1`` and ``q2`` (two :func:`_sincos`, shared with the other terms).
    """
    m1, m2, l1, lg1, lg2, g = pv[0], pv[1], pv[4], pv[6], pv[7], pv[10]
    c12 = c1 * c2 - s1 * s2
    g2 = g * m2 * lg2 * c12
    return g * (m1 * lg1 + m2 * l1) * c1 + g2, g2


@register_jitable(inline="always")
def _gravity_terms(pv, q1, q2):
    """Gravity vector g(q) of eq. (2), N m (gravity along -y)."""
    s1, c1 = _sincos(q1)
    s2, c2 = _sincos(q2)
    return _gravity_of(pv, s1, c1, s2, c2)


@register_jitable(inline="always")
def _holding_terms(pv, q1, q2, te1, te2):
    """Torque that holds the arm at rest at ``q`` against gravity and an external torque ``tau_ext``
    (eq. 1 with dq = ddq = 0, where the smoothed friction vanishes): ``g(q) - tau_ext``, N m."""
    g1, g2 = _gravity_terms(pv, q1, q2)
    return g1 - te1, g2 - te2


@register_jitable
def _friction_terms(pv, dq1, dq2, coulomb):
    """Joint friction torques (viscous B dq of eq. 2 plus optional Coulomb/Stribeck), N m.

    ``coulomb``: evaluate the Coulomb/Stribeck terms where their parameters are non-zero; the
    kernel passes a compile-time ``False`` for batches without them (their ``exp``/``tanh`` calls
    would stop the loop over arms from vectorising), which gives the same numbers there.
    """
    vs, ve = pv[15], pv[16]
    f1 = pv[8] * dq1
    f2 = pv[9] * dq2
    if coulomb and (pv[11] != 0.0 or pv[13] != 0.0):
        f1 = f1 + (pv[11] + (pv[13] - pv[11]) * np.exp(-(dq1 / vs) ** 2)) * np.tanh(dq1 / ve)
    if coulomb and (pv[12] != 0.0 or pv[14] != 0.0):
        f2 = f2 + (pv[12] + (pv[14] - pv[12]) * np.exp(-(dq2 / vs) ** 2)) * np.tanh(dq2 / ve)
    return f1, f2


@register_jitable(inline="always")
def _accel_friction(pv, q1, q2, dq1, dq2, t1, t2, coulomb):
    """Forward dynamics ddq = M^-1 (tau - v - f - g) (rad/s^2, eq. 1-2, Cramer's rule) and f (N m)."""
    s1, c1 = _sincos(q1)
    s2, c2 = _sincos(q2)
    return _accel_friction_of(pv, s1, c1, s2, c2, dq1, dq2, t1, t2, coulomb)


@register_jitable(inline="always")
def _accel_friction_of(pv, s1, c1, s2, c2, dq1, dq2, t1, t2, coulomb):
    """:func:`_accel_friction` from the sines and cosines of q1, q2."""
    m11, m12, m22 = _mass_of(pv, c2)
    v1, v2 = _coriolis_of(pv, s2, dq1, dq2)
    g1, g2 = _gravity_of(pv, s1, c1, s2, c2)
    f1, f2 = _friction_terms(pv, dq1, dq2, coulomb)
    r1 = t1 - v1 - f1 - g1
    r2 = t2 - v2 - f2 - g2
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det, f1, f2


@register_jitable(inline="always")
def _accel(pv, q1, q2, dq1, dq2, t1, t2):
    """Forward dynamics ddq = M^-1 (tau - v - f - g), rad/s^2 (eq. 1-2)."""
    a1, a2, _, _ = _accel_friction(pv, q1, q2, dq1, dq2, t1, t2, True)
    return a1, a2


@register_jitable(inline="always")
def _rk4_stage(pv, q1, q2, dq1, dq2, v1, v2, b1, b2, t1, t2, step, coulomb):
    """An inner stage of :func:`_rk4`: the derivative at ``(q + step v, dq + step b)`` (``step`` in s).

    Returns the stage's velocity ``w = dq + step b`` (rad/s), its acceleration (rad/s^2) and its
    friction torques (N m). The compiled kernel runs each stage as its own loop over arms (fewer
    values live at once: AVX2 has 16 vector registers).
    """
    x1, x2, w1, w2 = q1 + step * v1, q2 + step * v2, dq1 + step * b1, dq2 + step * b2
    c1, c2, f1, f2 = _accel_friction(pv, x1, x2, w1, w2, t1, t2, coulomb)
    return w1, w2, c1, c2, f1, f2


@register_jitable(inline="always")
def _rk4(pv, q1, q2, dq1, dq2, t1, t2, h, coulomb):
    """One classical RK4 step of length ``h`` (s) with torque held constant (zero-order hold);
    ``coulomb`` as in :func:`_friction_terms`.

    Returns the new (q1, q2, dq1, dq2), the acceleration at the step's start (a1, a2) and, by the
    same RK4 quadrature, the energy dissipated by friction and the work done by ``tau`` (J).
    """
    s1, c1 = _sincos(q1)
    s2, c2 = _sincos(q2)
    return _rk4_of(pv, q1, q2, s1, c1, s2, c2, dq1, dq2, t1, t2, h, coulomb)


@register_jitable(inline="always")
def _rk4_of(pv, q1, q2, s1, c1, s2, c2, dq1, dq2, t1, t2, h, coulomb):
    """:func:`_rk4` given the sines and cosines of the start's q1, q2 (the kernel keeps them from
    the previous step's forward kinematics)."""
    a1, a2, f1, f2 = _accel_friction_of(pv, s1, c1, s2, c2, dq1, dq2, t1, t2, coulomb)
    wf = dq1 * f1 + dq2 * f2
    wi = dq1 * t1 + dq2 * t2
    hh = 0.5 * h
    v1, v2, b1, b2, f1, f2 = _rk4_stage(pv, q1, q2, dq1, dq2, dq1, dq2, a1, a2, t1, t2, hh, coulomb)
    wf += 2.0 * (v1 * f1 + v2 * f2)
    wi += 2.0 * (v1 * t1 + v2 * t2)
    kq1, kq2, kv1, kv2 = dq1 + 2.0 * v1, dq2 + 2.0 * v2, a1 + 2.0 * b1, a2 + 2.0 * b2
    v1, v2, b1, b2, f1, f2 = _rk4_stage(pv, q1, q2, dq1, dq2, v1, v2, b1, b2, t1, t2, hh, coulomb)
    wf += 2.0 * (v1 * f1 + v2 * f2)
    wi += 2.0 * (v1 * t1 + v2 * t2)
    kq1, kq2, kv1, kv2 = kq1 + 2.0 * v1, kq2 + 2.0 * v2, kv1 + 2.0 * b1, kv2 + 2.0 * b2
    v1, v2, b1, b2, f1, f2 = _rk4_stage(pv, q1, q2, dq1, dq2, v1, v2, b1, b2, t1, t2, h, coulomb)
    wf += v1 * f1 + v2 * f2
    wi += v1 * t1 + v2 * t2
    kq1, kq2, kv1, kv2 = kq1 + v1, kq2 + v2, kv1 + b1, kv2 + b2
    s = h / 6.0
    return (q1 + s * kq1, q2 + s * kq2, dq1 + s * kv1, dq2 + s * kv2, a1, a2, s * wf, s * wi)


@register_jitable(inline="always")
def _fk(pv, q1, q2):
    """End-effector position (x, y) in m."""
    s1, c1 = _sincos(q1)
    s2, c2 = _sincos(q2)
    return _fk_of(pv, s1, c1, s2, c2)


@register_jitable
def _fk_of(pv, s1, c1, s2, c2):
    """End-effector position (x, y) in m from the sines and cosines of q1, q2."""
    l1, l2 = pv[4], pv[5]
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    return l1 * c1 + l2 * c12, l1 * s1 + l2 * s12


@register_jitable(inline="always")
def _jac(pv, q1, q2):
    """End-effector Jacobian entries (J11, J12, J21, J22) of d(x, y)/d(q1, q2), m/rad."""
    l1, l2 = pv[4], pv[5]
    s1, c1 = _sincos(q1)
    s2, c2 = _sincos(q2)
    s12 = l2 * (s1 * c2 + c1 * s2)
    c12 = l2 * (c1 * c2 - s1 * s2)
    return -l1 * s1 - s12, -s12, l1 * c1 + c12, c12


# ---------------------------------------------------------------------------------------------
# Public batch-first API: arrays of shape (..., 2).
# ---------------------------------------------------------------------------------------------


def _pair(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2), got {a.shape}")
    return a


def _params(p: ArmParams) -> np.ndarray:
    if not isinstance(p, ArmParams):
        raise TypeError(f"expected ArmParams, got {type(p).__name__}")
    return p.to_vector()


def _stack2(a: Any, b: Any) -> np.ndarray:
    a, b = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return np.stack([a, b], axis=-1)


def mass_matrix(p: ArmParams, q: Any) -> np.ndarray:
    """Inertia matrix M(q) of eq. (1), kg m^2: ``q (..., 2)`` rad -> ``(..., 2, 2)``."""
    q = _pair(q, "q")
    m11, m12, m22 = _mass_terms(_params(p), q[..., 1])
    m11 = np.broadcast_to(m11, q.shape[:-1])
    return np.stack([_stack2(m11, m12), _stack2(m12, m22)], axis=-2)


def coriolis(p: ArmParams, q: Any, dq: Any) -> np.ndarray:
    """Centrifugal and Coriolis vector v(q, dq) of eq. (2), N m, shape ``(..., 2)``."""
    q, dq = _pair(q, "q"), _pair(dq, "dq")
    return _stack2(*_coriolis_terms(_params(p), q[..., 1], dq[..., 0], dq[..., 1]))


def coriolis_matrix(p: ArmParams, q: Any, dq: Any) -> np.ndarray:
    """Christoffel Coriolis matrix C(q, dq), N m s, ``(..., 2, 2)``, with ``C dq = v``."""
    _params(p)
    q, dq = _pair(q, "q"), _pair(dq, "dq")
    q, dq = np.broadcast_arrays(q, dq)
    h = p.m2 * p.l1 * p.lg2 * np.sin(q[..., 1])
    zero = np.zeros_like(h)
    row1 = _stack2(-h * dq[..., 1], -h * (dq[..., 0] + dq[..., 1]))
    row2 = _stack2(h * dq[..., 0], zero)
    return np.stack([row1, row2], axis=-2)


def gravity(p: ArmParams, q: Any) -> np.ndarray:
    """Gravity torque vector g(q) of eq. (2), N m, shape ``(..., 2)``."""
    q = _pair(q, "q")
    return _stack2(*_gravity_terms(_params(p), q[..., 0], q[..., 1]))


def friction(p: ArmParams, dq: Any) -> np.ndarray:
    """Joint friction torque (viscous ``B dq`` of eq. 2 plus Coulomb/Stribeck terms), N m."""
    dq = _pair(dq, "dq")
    return _stack2(*_friction_terms(_params(p), dq[..., 0], dq[..., 1], True))


def inverse_dynamics(p: ArmParams, q: Any, dq: Any, ddq: Any) -> np.ndarray:
    """Joint torque of eq. (1)-(2), ``M(q) ddq + v(q, dq) + f(dq) + g(q)`` (N m), batch-first ``(..., 2)``."""
    q, dq, ddq = (np.asarray(a, dtype=np.float64) for a in (q, dq, ddq))
    return ((mass_matrix(p, q) @ ddq[..., None])[..., 0] + coriolis(p, q, dq) + friction(p, dq)
            + gravity(p, q))


def holding_torque(p: ArmParams, q: Any, tau_ext: Any = 0.0) -> np.ndarray:
    """Torque that holds the arm at rest at ``q`` (rad) against gravity and ``tau_ext`` (N m):
    ``g(q) - tau_ext`` (eq. 1 at rest), N m, ``(..., 2)``."""
    q = np.asarray(q, dtype=np.float64)
    te = np.broadcast_to(np.asarray(tau_ext, dtype=np.float64), q.shape)
    return _stack2(*_holding_terms(_params(p), q[..., 0], q[..., 1], te[..., 0], te[..., 1]))


def forward_dynamics(p: ArmParams, q: Any, dq: Any, tau: Any) -> np.ndarray:
    """Joint acceleration ddq (rad/s^2) from eq. (1): ``M ddq = tau - v - f - g``."""
    q, dq, tau = _pair(q, "q"), _pair(dq, "dq"), _pair(tau, "tau")
    pv = _params(p)
    return _stack2(*_accel(pv, q[..., 0], q[..., 1], dq[..., 0], dq[..., 1], tau[..., 0], tau[..., 1]))


def kinetic_energy(p: ArmParams, q: Any, dq: Any) -> np.ndarray:
    """Kinetic energy ``1/2 dq^T M(q) dq`` in J, shape ``(...)``."""
    q, dq = _pair(q, "q"), _pair(dq, "dq")
    m11, m12, m22 = _mass_terms(_params(p), q[..., 1])
    d1, d2 = dq[..., 0], dq[..., 1]
    return 0.5 * (m11 * d1 * d1 + 2.0 * m12 * d1 * d2 + m22 * d2 * d2)


def potential_energy(p: ArmParams, q: Any) -> np.ndarray:
    """Gravitational potential energy in J (zero at y = 0 for both centres of mass)."""
    _params(p)
    q = _pair(q, "q")
    s1, s12 = np.sin(q[..., 0]), np.sin(q[..., 0] + q[..., 1])
    return p.g * (p.m1 * p.lg1 * s1 + p.m2 * (p.l1 * s1 + p.lg2 * s12))


def energy(p: ArmParams, q: Any, dq: Any) -> np.ndarray:
    """Total mechanical energy (kinetic + potential) in J, shape ``(...)``."""
    return kinetic_energy(p, q, dq) + potential_energy(p, q)


def forward_kinematics(p: ArmParams, q: Any) -> np.ndarray:
    """End-effector position ``(x, y)`` in m from joint angles ``q (..., 2)`` rad."""
    q = _pair(q, "q")
    return _stack2(*_fk(_params(p), q[..., 0], q[..., 1]))


def jacobian(p: ArmParams, q: Any) -> np.ndarray:
    """End-effector Jacobian ``d(x, y)/dq`` in m/rad, shape ``(..., 2, 2)``."""
    q = _pair(q, "q")
    j11, j12, j21, j22 = _jac(_params(p), q[..., 0], q[..., 1])
    return np.stack([_stack2(j11, j12), _stack2(j21, j22)], axis=-2)


def jacobian_dot(p: ArmParams, q: Any, dq: Any) -> np.ndarray:
    """Time derivative of the Jacobian along ``dq`` (m/(rad s)), shape ``(..., 2, 2)``."""
    _params(p)
    q, dq = _pair(q, "q"), _pair(dq, "dq")
    q, dq = np.broadcast_arrays(q, dq)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    w1, w12 = dq[..., 0], dq[..., 0] + dq[..., 1]
    a = p.l2 * np.cos(q12) * w12
    b = p.l2 * np.sin(q12) * w12
    row1 = _stack2(-p.l1 * np.cos(q1) * w1 - a, -a)
    row2 = _stack2(-p.l1 * np.sin(q1) * w1 - b, -b)
    return np.stack([row1, row2], axis=-2)


def inverse_kinematics(p: ArmParams, x: Any, elbow: int = -1) -> np.ndarray:
    """Joint angles (rad) that put the end effector at ``x (..., 2)`` (m).

    Args:
        p: arm parameters (only ``l1``, ``l2`` matter).
        x: target positions, shape ``(..., 2)``.
        elbow: sign of ``q2`` in the solution: ``-1`` (default, the task's configuration) or ``+1``.

    Raises:
        ValueError: a target is out of the annulus ``|l1 - l2| <= |x| <= l1 + l2``, or bad ``elbow``.
    """
    _params(p)
    if elbow not in (-1, 1):
        raise ValueError(f"elbow must be -1 (q2 < 0) or +1 (q2 > 0), got {elbow!r}")
    x = _pair(x, "x")
    if not np.all(np.isfinite(x)):
        raise ValueError("x must be finite")
    r2 = x[..., 0] ** 2 + x[..., 1] ** 2
    c2 = (r2 - p.l1**2 - p.l2**2) / (2.0 * p.l1 * p.l2)
    if np.any(np.abs(c2) > 1.0 + 1e-12):
        raise ValueError("target out of reach: need |l1 - l2| <= |x| <= l1 + l2")
    q2 = elbow * np.arccos(np.clip(c2, -1.0, 1.0))
    q1 = np.arctan2(x[..., 1], x[..., 0]) - np.arctan2(p.l2 * np.sin(q2), p.l1 + p.l2 * np.cos(q2))
    return _stack2(q1, q2)


def rk4_step(
    p: ArmParams, q: Any, dq: Any, tau: Any, dt: float, substeps: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Advance the arm by ``dt`` (s) with ``tau`` (N m) held constant, in ``substeps`` RK4 steps.

    Batch-first: ``q``, ``dq``, ``tau`` broadcast over ``(..., 2)``. Returns ``(q, dq)``.
    """
    q, dq, _, _ = _integrate(p, q, dq, tau, dt, substeps)
    return q, dq


def _integrate(p: ArmParams, q: Any, dq: Any, tau: Any, dt: float, substeps: int):
    if not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    q, dq, tau = _pair(q, "q"), _pair(dq, "dq"), _pair(tau, "tau")
    q, dq, tau = np.broadcast_arrays(q, dq, tau)
    pv = _params(p)
    q1, q2, d1, d2 = q[..., 0], q[..., 1], dq[..., 0], dq[..., 1]
    wf = np.zeros(q.shape[:-1])
    wi = np.zeros(q.shape[:-1])
    h = dt / substeps
    for _ in range(int(substeps)):
        q1, q2, d1, d2, _, _, dwf, dwi = _rk4(pv, q1, q2, d1, d2, tau[..., 0], tau[..., 1], h, True)
        wf = wf + dwf
        wi = wi + dwi
    return _stack2(q1, q2), _stack2(d1, d2), wf, wi


def simulate(
    p: ArmParams, q0: Any, dq0: Any, tau: Any, dt: float, substeps: int = 1
) -> dict[str, np.ndarray]:
    """Open-loop simulation with zero-order-hold torques ``tau (n_steps, ..., 2)`` (N m).

    Returns a dict with ``q``, ``dq`` of shape ``(n_steps + 1, ..., 2)`` and the cumulative
    friction dissipation ``dissipated`` and input work ``work`` (J) of shape ``(n_steps + 1, ...)``,
    both integrated by the same RK4 quadrature as the state.
    """
    tau = np.asarray(tau, dtype=np.float64)
    q, dq = np.broadcast_arrays(_pair(q0, "q0"), _pair(dq0, "dq0"))
    qs, dqs, wfs, wis = [q], [dq], [np.zeros(q.shape[:-1])], [np.zeros(q.shape[:-1])]
    for k in range(tau.shape[0]):
        q, dq, wf, wi = _integrate(p, q, dq, tau[k], dt, substeps)
        qs.append(q)
        dqs.append(dq)
        wfs.append(wfs[-1] + wf)
        wis.append(wis[-1] + wi)
    return {"q": np.stack(qs), "dq": np.stack(dqs), "dissipated": np.stack(wfs), "work": np.stack(wis)}

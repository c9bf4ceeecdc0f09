"""Disturbance observer (paper Sec. 2, Fig. 2, eq. 48), feedback law (eq. 14-15) and filters.

Disturbance observer, per joint ``j`` (realisable form of Fig. 2)::

    Pn_j(s) = 1 / (Mn_j s + Bn_j)                   nominal plant, torque -> joint velocity (eq. 48)
    tau     = tau_c + d_hat                          applied torque
    d_hat   = Q[tau] - (Q Pn^-1)[dq]                 disturbance estimate

``Q`` is a unity-DC-gain low-pass filter (first order ``wc/(s + wc)`` or second order
``wc^2/(s^2 + 2 zeta wc s + wc^2)``). Both ``Q`` and the biproper ``Q Pn^-1`` are discretised with
the bilinear (Tustin) transform (:func:`discretise`; the same operations as
:func:`scipy.signal.cont2discrete`, without the second of import time that ``scipy.signal`` costs
every process, tested bit for bit against it). Tustin gives ``Q`` a direct
term ``D_Q``, so ``tau`` appears on both sides; the loop is solved exactly::

    tau = (tau_c + w - y) / (1 - D_Q)

with ``w`` the part of ``Q[tau]`` due to past samples and ``y = (Q Pn^-1)[dq]``. If an actuator
torque limit is set, the saturated torque is the one fed back into ``Q[tau]`` (no wind-up) and used in ``d_hat``.

Every discrete filter is stored in one padded two-state form (9 numbers: ``A`` 2x2, ``B`` 2,
``C`` 2, ``D``) so the compiled kernel handles first- and second-order filters alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba.extending import register_jitable

from ._checks import NON_NEGATIVE, POSITIVE, boolean, integer, real, real_pair

__all__ = [
    "DOBConfig",
    "FeedbackGains",
    "filtered_error",
    "lumped_disturbance",
    "DiscreteFilter",
    "q_filter_tf",
    "q_pn_inverse_tf",
    "discretise",
    "design_dob",
    "dirty_derivative_tf",
    "feedback_torque",
    "DisturbanceObserver",
]


def _vec2(x: Any, name: str, positive: bool = True, unit: str = "") -> tuple[float, float]:
    """A real scalar or per-joint pair, positive (or, with ``positive=False``, non-negative) and finite."""
    accepts = ("positive" if positive else "non-negative") + " and finite" + (f", in {unit}" if unit else "")
    return real_pair(x, name, accepts, POSITIVE if positive else NON_NEGATIVE)


@dataclass(frozen=True)
class DOBConfig:
    """Disturbance-observer settings (paper eq. 48 defaults).

    Attributes:
        enabled: if False, ``tau = tau_c`` and ``d_hat = 0``.
        nominal_inertia: ``Mn`` per joint (kg m^2); paper: (1.0, 0.4).
        nominal_damping: ``Bn`` per joint (N m s/rad); paper: (1.0, 1.0).
        q_order: order of the Q low-pass filter, 1 or 2.
        cutoff_hz: Q-filter cutoff frequency (Hz).
        zeta: damping ratio of the second-order Q filter (default Butterworth ``1/sqrt(2)``).
    """

    enabled: bool = True
    nominal_inertia: tuple[float, float] = (1.0, 0.4)
    nominal_damping: tuple[float, float] = (1.0, 1.0)
    q_order: int = 1
    cutoff_hz: float = 100.0
    zeta: float = 1.0 / math.sqrt(2.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "enabled", boolean(self.enabled, "enabled"))
        object.__setattr__(self, "nominal_inertia", _vec2(self.nominal_inertia, "nominal_inertia", unit="kg m^2"))
        object.__setattr__(self, "nominal_damping", _vec2(self.nominal_damping, "nominal_damping", unit="N m s/rad"))
        object.__setattr__(self, "q_order", integer(self.q_order, "q_order", "1 or 2 (int)", lambda n: n in (1, 2)))
        object.__setattr__(self, "cutoff_hz", real(self.cutoff_hz, "cutoff_hz",
                                                   "a positive finite frequency in Hz (float)", POSITIVE))
        object.__setattr__(self, "zeta", real(self.zeta, "zeta", "a positive finite damping ratio (float)", POSITIVE))

    def check_rate(self, dt: float) -> None:
        """Raise ``ValueError`` if the observer is on and ``cutoff_hz`` is not below the Nyquist
        frequency ``0.5 / dt`` of its sample time ``dt`` (s)."""
        if self.enabled and dt > 0 and self.cutoff_hz >= 0.5 / dt:
            raise ValueError(f"dob cutoff_hz {self.cutoff_hz:g} Hz must be below the Nyquist frequency "
                             f"{0.5 / dt:g} Hz of sim_dt {dt:g} s")


@dataclass(frozen=True)
class FeedbackGains:
    """Diagonal gains of the feedback law eq. (14); defaults are eq. (49).

    Attributes:
        kp: position gain ``Kp`` per joint (N m/rad), finite and >= 0.
        kv: gain ``Kv`` on the filtered error ``r = e + de`` (N m/rad, r mixes rad and rad/s), finite
            and >= 0. Zero gains (no feedback) are allowed; negative ones are refused.
    """

    kp: tuple[float, float] = (300.0, 300.0)
    kv: tuple[float, float] = (20.0, 20.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", _vec2(self.kp, "kp", positive=False, unit="N m/rad"))
        object.__setattr__(self, "kv", _vec2(self.kv, "kv", positive=False, unit="N m/rad"))


@register_jitable(inline="always")
def _filtered_error(e, de):
    """Filtered tracking error of eq. (15): ``r = e + de`` (rad and rad/s added, as the paper does)."""
    return e + de


@register_jitable(inline="always")
def _feedback(kp, kv, mn, bn, e, de):
    """Feedback law eq. (14) for one joint: ``Kv r + Kp e + (Mn - Bn) de`` with ``r`` of eq. (15), N m."""
    return kv * _filtered_error(e, de) + kp * e + (mn - bn) * de


@register_jitable(inline="always")
def _command(tau_ff, tau_fb):
    """Command torque of eq. (17): the feed-forward (learning) torque plus the feedback, N m."""
    return tau_ff + tau_fb


@register_jitable(inline="always")
def _lumped_disturbance(tau, ddq, dq, mn, bn):
    """Lumped disturbance of eq. (3)-(4) against the nominal model ``Mn ddq + Bn dq`` (eq. 48), N m."""
    return tau - mn * ddq - bn * dq


def filtered_error(e: Any, de: Any) -> np.ndarray:
    """``r = e + de`` of eq. (15) for errors ``e`` (rad) and ``de`` (rad/s), ``(..., 2)``."""
    return _filtered_error(np.asarray(e, dtype=np.float64), np.asarray(de, dtype=np.float64))


def lumped_disturbance(dob: "DOBConfig", tau: Any, ddq: Any, dq: Any) -> np.ndarray:
    """``tau_d = tau - Mn ddq - Bn dq`` of eq. (3)-(4) (N m) for torque ``tau`` (N m), acceleration
    ``ddq`` (rad/s^2) and velocity ``dq`` (rad/s), ``(..., 2)``, with the observer's nominal values."""
    return _lumped_disturbance(np.asarray(tau, dtype=np.float64), np.asarray(ddq, dtype=np.float64),
                               np.asarray(dq, dtype=np.float64), np.asarray(dob.nominal_inertia),
                               np.asarray(dob.nominal_damping))


def feedback_torque(gains: FeedbackGains, dob: DOBConfig, e: Any, de: Any) -> np.ndarray:
    """Feedback torque of eq. (14) in N m for errors ``e`` (rad) and ``de`` (rad/s), ``(..., 2)``.

    ``Mn`` and ``Bn`` are the observer's nominal values (used even when the observer is off).
    """
    e, de = np.asarray(e, dtype=np.float64), np.asarray(de, dtype=np.float64)
    kp, kv = np.asarray(gains.kp), np.asarray(gains.kv)
    mn, bn = np.asarray(dob.nominal_inertia), np.asarray(dob.nominal_damping)
    return _feedback(kp, kv, mn, bn, e, de)


# ---------------------------------------------------------------------------------------------
# Filters
# ---------------------------------------------------------------------------------------------


def q_filter_tf(order: int, cutoff_hz: float, zeta: float = 1.0 / math.sqrt(2.0)) -> tuple[np.ndarray, np.ndarray]:
    """Continuous Q filter ``(num, den)`` (descending powers of s) with unit DC gain."""
    wc = 2.0 * math.pi * cutoff_hz
    if order == 1:
        return np.array([wc]), np.array([1.0, wc])
    if order == 2:
        return np.array([wc * wc]), np.array([1.0, 2.0 * zeta * wc, wc * wc])
    raise ValueError(f"Q-filter order must be 1 or 2, got {order!r}")


def q_pn_inverse_tf(order: int, cutoff_hz: float, mn: float, bn: float,
                    zeta: float = 1.0 / math.sqrt(2.0)) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ``Q(s) Pn(s)^-1 = Q(s) (Mn s + Bn)``, the velocity branch of the observer."""
    num, den = q_filter_tf(order, cutoff_hz, zeta)
    return np.polymul(num, [mn, bn]), den


def dirty_derivative_tf(cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Band-limited differentiator ``wv s / (s + wv)`` for velocity estimation from positions."""
    wv = 2.0 * math.pi * cutoff_hz
    return np.array([wv, 0.0]), np.array([1.0, wv])


@dataclass(frozen=True)
class DiscreteFilter:
    """A SISO discrete state-space filter ``x+ = A x + B u, y = C x + D u`` padded to 2 states."""

    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    C: np.ndarray = field(repr=False)
    D: float = 0.0
    dt: float = 1e-3

    def packed(self) -> np.ndarray:
        """Flat 9-vector ``[A00, A01, A10, A11, B0, B1, C0, C1, D]`` used by the kernel."""
        return np.concatenate([self.A.ravel(), self.B, self.C, [self.D]]).astype(np.float64)

    def steady_state(self, u0: float) -> np.ndarray:
        """State reached after a constant input ``u0`` has been applied forever."""
        return np.linalg.solve(np.eye(2) - self.A, self.B * u0)

    def dc_gain(self) -> float:
        """Gain at z = 1."""
        return float(self.C @ np.linalg.solve(np.eye(2) - self.A, self.B) + self.D)

    def frequency_response(self, f_hz: Any) -> np.ndarray:
        """Complex response at frequencies ``f_hz`` (Hz), evaluated on the unit circle."""
        z = np.exp(1j * 2.0 * math.pi * np.asarray(f_hz, dtype=np.float64) * self.dt)
        out = []
        for zi in np.atleast_1d(z):
            out.append(self.C @ np.linalg.solve(zi * np.eye(2) - self.A, self.B) + self.D)
        return np.asarray(out).reshape(np.shape(z))

    def lfilter(self, u: Any, x0: Any = None) -> np.ndarray:
        """Filter a 1-D sequence ``u`` from state ``x0`` (zeros by default); returns the outputs."""
        x = np.zeros(2) if x0 is None else np.array(x0, dtype=np.float64)
        y = np.empty(len(u))
        for k, uk in enumerate(np.asarray(u, dtype=np.float64)):
            y[k] = self.C @ x + self.D * uk
            x = self.A @ x + self.B * uk
        return y


def _controllable_form(num: Any, den: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State-space matrices ``(A, B, C, D)`` of ``num(s) / den(s)`` in controllable canonical form
    (:func:`scipy.signal.tf2ss`'s realisation)."""
    den = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=np.float64)), "f")
    num = np.atleast_1d(np.asarray(num, dtype=np.float64))
    if den.ndim != 1 or num.ndim != 1 or den.size == 0:
        raise ValueError(f"num and den must be 1-D coefficient sequences with den not all zero, got {num!r}, {den!r}")
    num, den = num / den[0], den / den[0]
    lead = 0
    while lead < num.size - 1 and abs(num[lead]) <= 1e-14:
        lead += 1
    num = num[lead:]
    if num.size > den.size:
        raise ValueError(f"improper transfer function: numerator {num!r} is longer than denominator {den!r}")
    num = np.concatenate([np.zeros(den.size - num.size), num])
    if den.size == 1:  # a static gain: one state that nothing drives
        return np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), num.reshape(1, 1)
    A = np.vstack([-den[1:][None, :], np.eye(den.size - 2, den.size - 1)])
    B = np.eye(den.size - 1, 1)
    C = (num[1:] - num[0] * den[1:])[None, :]
    return A, B, C, num[:1].reshape(1, 1)


def discretise(num: Any, den: Any, dt: float) -> DiscreteFilter:
    """Tustin (bilinear) discretisation of a proper continuous transfer function, sample ``dt`` s."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    A, B, C, D = _controllable_form(num, den)
    # generalised bilinear transform with alpha = 1/2, as scipy.signal.cont2discrete(method="bilinear")
    ima = np.eye(A.shape[0]) - 0.5 * dt * A
    Ad = np.linalg.solve(ima, np.eye(A.shape[0]) + 0.5 * dt * A)
    Bd = np.linalg.solve(ima, dt * B)
    Cd = np.linalg.solve(ima.transpose(), C.transpose()).transpose()
    Dd = D + 0.5 * np.dot(C, Bd)
    n = Ad.shape[0]
    if n > 2:
        raise ValueError(f"filters up to order 2 are supported, got order {n}")
    A2, B2, C2 = np.zeros((2, 2)), np.zeros(2), np.zeros(2)
    A2[:n, :n] = Ad
    B2[:n] = Bd[:, 0]
    C2[:n] = Cd[0, :]
    return DiscreteFilter(A=A2, B=B2, C=C2, D=float(Dd[0, 0]), dt=float(dt))


def design_dob(config: DOBConfig, dt: float) -> tuple[list[DiscreteFilter], list[DiscreteFilter]]:
    """Discrete observer filters per joint: ``(q_filters, q_pn_inverse_filters)``, Tustin at ``dt`` s.

    Raises ``ValueError`` if the observer is enabled with ``cutoff_hz`` at or above Nyquist.
    """
    config.check_rate(dt)
    q_f, qpn_f = [], []
    for j in range(2):
        q_f.append(discretise(*q_filter_tf(config.q_order, config.cutoff_hz, config.zeta), dt))
        qpn_f.append(
            discretise(
                *q_pn_inverse_tf(
                    config.q_order, config.cutoff_hz, config.nominal_inertia[j],
                    config.nominal_damping[j], config.zeta,
                ),
                dt,
            )
        )
    return q_f, qpn_f


@register_jitable(inline="always")
def _ss_step(f, x0, x1, u):
    """One sample of a packed second-order filter ``f`` (9 numbers: A row-major, B, C, D) at state
    ``(x0, x1)`` and input ``u``: returns the output ``C x + D u`` and the next state ``A x + B u``."""
    return (f[6] * x0 + f[7] * x1 + f[8] * u,
            f[0] * x0 + f[1] * x1 + f[4] * u, f[2] * x0 + f[3] * x1 + f[5] * u)


@register_jitable(inline="always")
def _dob_joint(fq, fqp, xq0, xq1, xqp0, xqp1, tau_c, dq, tau_max):
    """One observer sample for one joint (Fig. 2, filters of eq. 48).

    ``fq``/``fqp`` are the packed ``Q`` and ``Q Pn^-1`` filters (see :func:`_ss_step`), ``xq``/``xqp``
    their states, ``tau_c`` the command (N m), ``dq`` the measured velocity (rad/s), ``tau_max``
    the actuator limit (N m). The algebraic loop through ``D_Q`` is solved exactly::

        tau = (tau_c + C_Q x_Q - Q Pn^-1[dq]) / (1 - D_Q),  clipped to +-tau_max
        d_hat = Q[tau] - Q Pn^-1[dq]

    Returns ``(tau, d_hat, saturated, xq0', xq1', xqp0', xqp1')`` (a pure function: the next
    filter states are returned, nothing is written).
    """
    w = fq[6] * xq0 + fq[7] * xq1
    y, xqp0n, xqp1n = _ss_step(fqp, xqp0, xqp1, dq)
    tau = (tau_c + w - y) / (1.0 - fq[8])
    sat = False
    if tau > tau_max:
        tau, sat = tau_max, True
    elif tau < -tau_max:
        tau, sat = -tau_max, True
    d_hat = fq[8] * tau + w - y
    _, xq0n, xq1n = _ss_step(fq, xq0, xq1, tau)
    return tau, d_hat, sat, xq0n, xq1n, xqp0n, xqp1n


class DisturbanceObserver:
    """Two-joint discrete disturbance observer with state (thin wrapper over the kernel formula).

    Args:
        config: observer settings.
        dt: sample time (s).
        torque_limit: optional actuator limit per joint (N m); ``None`` for none.
    """

    def __init__(self, config: DOBConfig, dt: float, torque_limit: Any = None) -> None:
        self.config = config
        self.dt = float(dt)
        q_f, qpn_f = design_dob(config, dt)
        self.q_filters, self.qpn_filters = q_f, qpn_f
        self._fq = np.stack([f.packed() for f in q_f])
        self._fqp = np.stack([f.packed() for f in qpn_f])
        self.torque_limit = np.full(2, np.inf) if torque_limit is None else np.array(_vec2(torque_limit, "torque_limit"))
        self.reset()

    def reset(self, tau0: Any = (0.0, 0.0), dq0: Any = (0.0, 0.0)) -> None:
        """Steady state of a loop that has applied ``tau0`` (N m) at constant velocity ``dq0`` (rad/s)."""
        tau0, dq0 = np.broadcast_to(tau0, (2,)), np.broadcast_to(dq0, (2,))
        self.xq = np.stack([self.q_filters[j].steady_state(tau0[j]) for j in range(2)])
        self.xqp = np.stack([self.qpn_filters[j].steady_state(dq0[j]) for j in range(2)])

    def step(self, tau_c: Any, dq: Any) -> tuple[np.ndarray, np.ndarray]:
        """One sample: commanded torque ``tau_c`` (N m), measured velocity ``dq`` (rad/s).

        Returns ``(tau, d_hat)``: the torque to apply and the disturbance estimate (N m).
        """
        tau_c, dq = np.broadcast_to(tau_c, (2,)), np.broadcast_to(dq, (2,))
        if not self.config.enabled:
            return np.clip(tau_c, -self.torque_limit, self.torque_limit), np.zeros(2)
        tau, d_hat = np.empty(2), np.empty(2)
        for j in range(2):
            xq, xqp = self.xq[j], self.xqp[j]
            tau[j], d_hat[j], _, xq[0], xq[1], xqp[0], xqp[1] = _dob_joint(
                self._fq[j], self._fqp[j], xq[0], xq[1], xqp[0], xqp[1], float(tau_c[j]), float(dq[j]),
                float(self.torque_limit[j]),
            )
        return tau, d_hat

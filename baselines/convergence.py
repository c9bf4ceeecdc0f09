"""Predicted trial-to-trial convergence of the learning laws on the *sampled* closed loop.

The paper's Theorem 1 (eq. 29-47) proves convergence of eq. (16) in continuous time with an
ideal observer (``Q = 1``: the arm *is* the nominal model eq. 11). The simulated loop is
sampled at ``sim_dt``, its observer has a finite-bandwidth ``Q`` (eq. 48, Fig. 2), the feedback
acts on samples held over one step, and the arm's true inertia differs from ``Mn``. This module
predicts what the learning law does on *that* loop (see ``docs/convergence.md``).

Model (per frozen point ``t`` of the reference, everything in perturbations about it)::

    plant   M(q_d) d2q + (dv/ddq + df/ddq) dq + (d(v + g)/dq) q = tau      (eq. 1-2 linearised),
            ZOH-discretised at sim_dt (the kernel's RK4 with the torque held over the step)
    meas.   qm = q,  dqm = dq, or the band-limited derivative of qm (sensor_noise)
    fb      tau_c = u + Kv r + Kp e + (Mn - Bn) de,  e = -qm, de = -dqm, r = e + de   (eq. 14-15, 17)
    DOB     tau = (tau_c + Q[tau]_past - (Q Pn^-1)[dqm]) / (1 - D_Q)             (Fig. 2, eq. 48, Tustin)

gives the discrete state-space ``x+ = A x + B u``, ``e = -Ce x``, ``de = -Cde x`` with no direct term:
the feed-forward ``u(i)`` applied over ``[t_i, t_{i+1})`` first shows in the sample ``i + 1`` (the
one-sample delay). ``Ge(z) = Ce (zI - A)^-1 B``, ``Gde(z) = Cde (zI - A)^-1 B`` and ``G = Ge + Gde``
(2 x 2 per frequency: the joints are coupled through ``M(q)``), so ``r = r0 - G u``.

Learning laws, per frequency ``w`` (``z = exp(j w dt)``) and trial ``k``:

* eq. (16) as the paper writes it (:class:`~baselines.rlc.RepetitiveLearningController`,
  ``mode="repetitive"``): ``u_k = u_{k-1} + Kl r_k`` with the *current* ``r_k``, so inside a trial
  ``Kl`` acts as extra feedback on ``r`` and ``r_k = (I + G Kl)^-1 r_{k-1}``; a zero-phase memory
  filter ``F(w) = |H_butter(w)|^2`` (real, :func:`baselines.filters.zero_phase_lowpass`) applied to
  the memory gives the map ``T(w) = F(w) (I + Kl G(w))^-1`` (push-through identity).
  The inner loop ``A - B Kl (Ce + Cde)`` must itself be stable (:attr:`Prediction.loop_radius`).
* PD-type ILC (:class:`~baselines.ilc.PDTypeILC`): ``u_{k+1} = F[u_k + Lp e_k(i + l) + Ld de_k(i + l)]``
  gives ``T(w) = F(w) (I - z^l (Lp Ge(w) + Ld Gde(w)))``.

The estimated per-trial growth factor is ``rho = max over w (0 .. Nyquist, the trial's harmonics
m / T) and over the frozen points of the spectral radius of T(w)``; the loop is predicted to
converge (to zero, or to a floor set by F) when ``rho <= 1 + GROWTH_TOL`` and to diverge otherwise.
``rho`` is an estimate, not a bound: the loop is time-varying along the reference and frozen here
at points of it, the map is that of an infinitely long trial, and a spectral radius bounds no
norm (a finite trial's lifted map without a memory filter is unit lower-triangular: all its
eigenvalues are 1, whatever its transient). Frozen-time: a component localised near ``t`` grows at
the local rate, and the fastest wins, hence the maximum over ``t`` (it tends to over-estimate: a
low-frequency component cannot be localised in a short stretch of the reference;
:attr:`Prediction.growth_mean` averages over the reference instead). How well it does on the
simulation (precision and recall of its divergence call, measured over predicted growth) is what
``dolc-atlas`` reports; in the default atlas it is close for the low- and mid-frequency modes, and
a mode near Nyquist shows in the Cartesian error only once it dominates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from dolc_gym.control import DOBConfig, FeedbackGains, design_dob, dirty_derivative_tf, discretise
from dolc_gym.physics import ArmParams, coriolis, forward_dynamics, friction, gravity, mass_matrix
from dolc_gym.task import CircleTask

__all__ = [
    "GROWTH_TOL",
    "LoopModel",
    "Prediction",
    "linearised_plant",
    "sampled_loop",
    "frozen_loops",
    "trial_frequencies",
    "memory_filter_gain",
    "predict_rlc",
    "predict_pd_ilc",
    "theorem1_margin",
]

#: Growth factors within ``1 +- GROWTH_TOL`` per trial count as converging (0.2 %/trial: x1.1 in 50 trials).
GROWTH_TOL = 2e-3


def linearised_plant(params: ArmParams, q: Any, dq: Any, ddq: Any, rel_step: float = 1e-6):
    """Jacobians of the forward dynamics at ``(q, dq, tau_d)`` with ``tau_d`` the inverse dynamics of
    ``ddq``: ``d ddq = Jq dq + Jdq d(dq) + Jtau d(tau)``, each ``(2, 2)`` (central differences)."""
    q, dq, ddq = (np.asarray(v, dtype=np.float64) for v in (q, dq, ddq))
    M = mass_matrix(params, q)
    tau = M @ ddq + coriolis(params, q, dq) + friction(params, dq) + gravity(params, q)

    def jac(which: int, x0: np.ndarray, scale: float) -> np.ndarray:
        out = np.empty((2, 2))
        for i in range(2):
            h = rel_step * max(scale, abs(x0[i]))
            args = [q, dq, tau]
            xp, xm = x0.copy(), x0.copy()
            xp[i] += h
            xm[i] -= h
            args[which] = xp
            fp = forward_dynamics(params, *args)
            args[which] = xm
            fm = forward_dynamics(params, *args)
            out[:, i] = (fp - fm) / (2.0 * h)
        return out

    return jac(0, q, 1.0), jac(1, dq, 1.0), np.linalg.inv(M)


@dataclass(frozen=True)
class LoopModel:
    """The sampled closed loop at one frozen point of the reference (module docstring).

    ``x+ = A x + B u``, ``e = -Ce x``, ``de = -Cde x`` (perturbations; ``u`` feed-forward, N m).
    """

    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    Ce: np.ndarray = field(repr=False)
    Cde: np.ndarray = field(repr=False)
    dt: float = 1e-3
    t_s: float = 0.0

    def frequency_response(self, f_hz: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(Ge, Gde)`` at ``f_hz``, each ``(nf, 2, 2)``: ``e = e0 - Ge u``, ``de = de0 - Gde u``."""
        z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=np.float64) * self.dt)
        n = self.A.shape[0]
        lhs = z[:, None, None] * np.eye(n) - self.A
        x = np.linalg.solve(lhs, np.broadcast_to(self.B.astype(complex), (len(z),) + self.B.shape))
        return self.Ce @ x, self.Cde @ x

    def radius(self, kr: Any = (0.0, 0.0)) -> float:
        """Spectral radius of the loop closed with an extra feedback ``u = -Kr r`` (``Kr`` per joint)."""
        kr = np.diag(np.broadcast_to(np.asarray(kr, dtype=np.float64), (2,)))
        return float(np.max(np.abs(np.linalg.eigvals(self.A - self.B @ kr @ (self.Ce + self.Cde)))))

    def impulse_response(self, n: int) -> np.ndarray:
        """Markov parameters of ``u -> (e, de)`` (sign as measured: ``-C A^(m-1) B``), ``(n, 4, 2)``;
        row ``m`` is the response at sample ``i + m`` to a unit ``u`` held over step ``i``."""
        out = np.zeros((n, 4, 2))
        C = np.vstack([self.Ce, self.Cde])
        x = self.B.copy()
        for m in range(1, n):
            out[m] = -C @ x
            x = self.A @ x
        return out


def _filter_blocks(f) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    return f.A, f.B, f.C, f.D


def sampled_loop(params: ArmParams, dob: DOBConfig, gains: FeedbackGains, dt: float, q: Any, dq: Any, ddq: Any,
                 velocity_cutoff_hz: float | None = None, t_s: float = 0.0) -> LoopModel:
    """The discrete closed loop at ``sim_dt = dt`` about the reference point ``(q, dq, ddq)``.

    State ``x = [q (2), dq (2), Q states (2 x 2), Q Pn^-1 states (2 x 2), estimator states (2 x 2)]``
    (filters in :class:`dolc_gym.control.DiscreteFilter`'s padded two-state form, as the kernel).
    """
    from scipy import signal  # (lazily: scipy.signal costs a second of import time)
    Jq, Jdq, Jtau = linearised_plant(params, q, dq, ddq)
    Ac = np.zeros((4, 4))
    Ac[0:2, 2:4] = np.eye(2)
    Ac[2:4, 0:2] = Jq
    Ac[2:4, 2:4] = Jdq
    Bc = np.zeros((4, 2))
    Bc[2:4] = Jtau
    Ap, Bp, *_ = signal.cont2discrete((Ac, Bc, np.eye(4), np.zeros((4, 2))), dt, method="zoh")
    ns = 16
    iq, idq, ixq, ixp, ixv = slice(0, 2), slice(2, 4), 4, 8, 12
    # measured position and velocity as linear maps of the state (Hq x, Hd x)
    Hq = np.zeros((2, ns))
    Hq[:, iq] = np.eye(2)
    Hd = np.zeros((2, ns))
    A = np.zeros((ns, ns))
    if velocity_cutoff_hz is None:
        Hd[:, idq] = np.eye(2)
    else:
        Av, Bv, Cv, Dv = _filter_blocks(discretise(*dirty_derivative_tf(velocity_cutoff_hz), dt))
        for j in range(2):
            s = slice(ixv + 2 * j, ixv + 2 * j + 2)
            Hd[j, s] = Cv
            Hd[j, j] += Dv  # D * qm
            A[s, s] = Av  # w+ = Av w + Bv qm
            A[s, j] += Bv
    kp, kv = np.asarray(gains.kp), np.asarray(gains.kv)
    mn, bn = np.asarray(dob.nominal_inertia), np.asarray(dob.nominal_damping)
    # tau = Kt x + Lt u
    Kt = -(np.diag(kv + kp) @ Hq + np.diag(kv + mn - bn) @ Hd)
    Lt = np.eye(2)
    if dob.enabled:
        q_f, qpn_f = design_dob(dob, dt)
        Kd = np.zeros((2, ns))
        scale = np.zeros(2)
        for j in range(2):
            Aq, Bq, Cq, Dq = _filter_blocks(q_f[j])
            Aqp, Bqp, Cqp, Dqp = _filter_blocks(qpn_f[j])
            sq, sp = slice(ixq + 2 * j, ixq + 2 * j + 2), slice(ixp + 2 * j, ixp + 2 * j + 2)
            scale[j] = 1.0 / (1.0 - Dq)
            Kd[j] = Kt[j]
            Kd[j, sq] += Cq
            Kd[j, sp] -= Cqp
            Kd[j] -= Dqp * Hd[j]
            # Q Pn^-1 is fed the measured velocity
            A[sp, sp] = Aqp
            A[sp] += np.outer(Bqp, Hd[j])
        Kt = np.diag(scale) @ Kd
        Lt = np.diag(scale)
        for j in range(2):
            Aq, Bq, _, _ = _filter_blocks(q_f[j])
            sq = slice(ixq + 2 * j, ixq + 2 * j + 2)
            A[sq, sq] = Aq
            A[sq] += np.outer(Bq, Kt[j])  # Q is fed the applied torque
        Bq_u = np.zeros((ns, 2))
        for j in range(2):
            sq = slice(ixq + 2 * j, ixq + 2 * j + 2)
            Bq_u[sq] = np.outer(q_f[j].B, Lt[j])
    else:
        Bq_u = np.zeros((ns, 2))
    A[0:4, :] += Bp @ Kt
    A[0:4, 0:4] += Ap
    B = Bq_u.copy()
    B[0:4] += Bp @ Lt
    return LoopModel(A=A, B=B, Ce=Hq, Cde=Hd, dt=float(dt), t_s=float(t_s))


def frozen_loops(params: ArmParams, dob: DOBConfig | None = None, gains: FeedbackGains | None = None,
                 sim_dt: float = 1e-3, task: CircleTask | None = None, n_points: int = 24,
                 velocity_cutoff_hz: float | None = None) -> list[LoopModel]:
    """:func:`sampled_loop` at ``n_points`` points ``t = m T / n_points`` of the reference."""
    dob, gains, task = dob or DOBConfig(), gains or FeedbackGains(), task or CircleTask()
    t = np.arange(n_points) * task.period_s / n_points
    q, dq, ddq = task.joint(params, t)
    return [sampled_loop(params, dob, gains, sim_dt, q[m], dq[m], ddq[m], velocity_cutoff_hz, t_s=float(t[m]))
            for m in range(n_points)]


def trial_frequencies(period_s: float, dt: float) -> np.ndarray:
    """The harmonics ``m / T`` of a trial, ``m = 0 .. n/2`` (``n = T / dt``), Hz."""
    n = int(round(period_s / dt))
    return np.arange(n // 2 + 1) / period_s


def memory_filter_gain(cutoff_hz: float | None, dt: float, f_hz: Any, order: int = 2) -> np.ndarray:
    """Gain ``|H(f)|^2`` of the zero-phase memory filter (forward-backward or circular Butterworth,
    :func:`baselines.filters.zero_phase_lowpass`); ones for ``None``."""
    from scipy import signal  # (lazily: scipy.signal costs a second of import time)
    f_hz = np.asarray(f_hz, dtype=np.float64)
    if cutoff_hz is None:
        return np.ones_like(f_hz)
    b, a = signal.butter(order, cutoff_hz, fs=1.0 / dt)
    _, h = signal.freqz(b, a, worN=f_hz, fs=1.0 / dt)
    return np.abs(h) ** 2


def _spectral_radius_2x2(T: np.ndarray) -> np.ndarray:
    """Spectral radius of ``(..., 2, 2)`` complex matrices (closed form)."""
    tr = T[..., 0, 0] + T[..., 1, 1]
    det = T[..., 0, 0] * T[..., 1, 1] - T[..., 0, 1] * T[..., 1, 0]
    disc = np.sqrt(tr * tr / 4.0 - det)
    return np.maximum(np.abs(tr / 2.0 + disc), np.abs(tr / 2.0 - disc))


@dataclass
class Prediction:
    """The predicted behaviour of one learner on one loop.

    Attributes:
        growth: estimated per-trial growth factor ``rho`` of the learning error (``inf`` if the
            loop is unstable within a trial): the maximum over frequency and frozen points of the
            spectral radius (an estimate, not a bound: module docstring).
        growth_mean: the same with the frozen points averaged (geometric mean over the reference)
            before the maximum over frequency: the rate of a component spread over the whole trial,
            a lower estimate where the growth varies along the reference.
        peak_hz: frequency (Hz) of the fastest-growing (or slowest-decaying) component.
        peak_t_s: frozen reference time (s) where it occurs.
        loop_radius: largest spectral radius, over the frozen points, of the loop the learner acts
            in during a trial (eq. 16: the feedback plus ``Kl r``); ``>= 1``: unstable within a trial.
        curve: ``rho(f)`` (max over the frozen points) at ``freqs``.
    """

    growth: float
    growth_mean: float
    peak_hz: float
    peak_t_s: float
    loop_radius: float
    freqs: np.ndarray = field(repr=False)
    curve: np.ndarray = field(repr=False)

    @property
    def loop_stable(self) -> bool:
        return self.loop_radius < 1.0

    @property
    def diverges(self) -> bool:
        """Predicted divergence: unstable within a trial, or growth beyond ``1 + GROWTH_TOL`` per trial."""
        return (not self.loop_stable) or not (self.growth <= 1.0 + GROWTH_TOL)


def _responses(loops: Sequence[LoopModel], f: np.ndarray):
    ge, gde = zip(*(lm.frequency_response(f) for lm in loops))
    return np.stack(ge), np.stack(gde)  # (nt, nf, 2, 2)


def _finish(T: np.ndarray, F: np.ndarray, f: np.ndarray, loops: Sequence[LoopModel], radius: float) -> Prediction:
    rho = F[None, :] * _spectral_radius_2x2(T)  # (nt, nf)
    it, iw = np.unravel_index(int(np.argmax(rho)), rho.shape)
    stable = radius < 1.0
    with np.errstate(divide="ignore"):
        mean = float(np.max(np.exp(np.mean(np.log(rho), axis=0))))
    return Prediction(growth=float(rho[it, iw]) if stable else math.inf, growth_mean=mean if stable else math.inf,
                      peak_hz=float(f[iw]), peak_t_s=loops[it].t_s, loop_radius=radius, freqs=f, curve=rho.max(axis=0))


def predict_rlc(loops: Sequence[LoopModel], kl: Any, memory_filter_hz: float | None = None,
                f_hz: Any = None, responses: tuple[np.ndarray, np.ndarray] | None = None,
                period_s: float = 2.0) -> Prediction:
    """Eq. (16) (repetitive mode) with an optional zero-phase memory filter: ``T = F (I + Kl G)^-1``.

    ``responses``: precomputed :meth:`LoopModel.frequency_response` of every loop at ``f_hz`` (to
    share them between gains).
    """
    dt = loops[0].dt
    f = trial_frequencies(period_s, dt) if f_hz is None else np.asarray(f_hz, dtype=np.float64)
    ge, gde = responses if responses is not None else _responses(loops, f)
    kl = np.broadcast_to(np.asarray(kl, dtype=np.float64), (2,))
    G = ge + gde
    T = np.linalg.inv(np.eye(2) + G * kl[None, None, None, :])  # G @ diag(kl)
    radius = max(lm.radius(kl) for lm in loops)
    return _finish(T, memory_filter_gain(memory_filter_hz, dt, f), f, loops, radius)


def predict_pd_ilc(loops: Sequence[LoopModel], lp: Any, ld: Any, lead: int, q_cutoff_hz: float | None,
                   f_hz: Any = None, responses: tuple[np.ndarray, np.ndarray] | None = None,
                   period_s: float = 2.0) -> Prediction:
    """PD-type ILC with phase lead and Q-filter: ``T = F (I - z^lead (Lp Ge + Ld Gde))``."""
    dt = loops[0].dt
    f = trial_frequencies(period_s, dt) if f_hz is None else np.asarray(f_hz, dtype=np.float64)
    ge, gde = responses if responses is not None else _responses(loops, f)
    lp = np.broadcast_to(np.asarray(lp, dtype=np.float64), (2,))
    ld = np.broadcast_to(np.asarray(ld, dtype=np.float64), (2,))
    zl = np.exp(2j * np.pi * f * dt * int(lead))[None, :, None, None]
    L = zl * (lp[None, None, :, None] * ge + ld[None, None, :, None] * gde)  # diag(Lp) @ Ge
    T = np.eye(2) - L
    radius = max(lm.radius() for lm in loops)
    return _finish(T, memory_filter_gain(q_cutoff_hz, dt, f), f, loops, radius)


def theorem1_margin(mn: float, kp: float, kv: float, kl: float, w: Any) -> np.ndarray:
    """``|1 + Kl G(jw)|`` of Theorem 1's setting (continuous time, ideal DOB, per joint):
    ``G(s) = (s + 1) / (Mn s^2 + (Kv + Mn) s + Kv + Kp)`` (eq. 28 with eq. 15); ``Re G > 0`` for all
    ``w``, so the value exceeds 1 and eq. (16) contracts every frequency."""
    s = 1j * np.asarray(w, dtype=np.float64)
    G = (s + 1.0) / (mn * s * s + (kv + mn) * s + kv + kp)
    return np.abs(1.0 + kl * G)

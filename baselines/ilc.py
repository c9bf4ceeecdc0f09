"""Classic iterative learning control (ILC) baselines acting through the feed-forward torque.

All three learners are *previous-trial* (off-line) ILC: trial ``k`` applies the memory ``u_k(i)``
(``i = 0..n-1`` the agent step, ``t = i dt``) unchanged, records the errors it observes, and the
update to ``u_{k+1}`` happens in :meth:`end_trial`. The memory is empty before the first trial (so
trial 1 applies zero: feedback + DOB alone, the paper's first trial) and persists across
episodes and checkpoints.

Sample convention. ``act()`` at step ``i`` receives the observation of sample ``i`` and the
feed-forward ``u(i)`` it returns is held over ``[t_i, t_{i+1})``; the observation after the last
step, sample ``n``, is the one given to ``end_trial(obs, info)``. ``u(i)`` can only influence the
samples ``i+1..n``, so the learners store the errors ``e_k(j) = q_d - q`` (obs[0:2], rad) and
``de_k(j) = dq_d - dq`` (obs[2:4], rad/s) of samples ``j = 1..n`` and index them with a lead of at
least one sample (the relative degree of the sampled plant).

Sign. ``e = q_d - q``: more feed-forward torque moves the joint forward and reduces ``e``, so all
learning gains are non-negative.

Learners:

* :class:`DTypeILC` -- Arimoto's D-type law [1].
* :class:`PDTypeILC` -- PD-type law with phase lead and a zero-phase Q-filter (robust ILC).
* :class:`NormOptimalILC` -- norm-optimal ILC [3, 7] in lifted form on the DOB-compensated
  nominal model.

A trial that diverges (``info["diverged"]``, ended early by the env) leaves the memory unchanged:
its error record is incomplete and the next trial repeats the same feed-forward.

Batches: with the native vector env (reset ``info["num_envs"] = B``, observations ``(B, 14)``,
:func:`baselines.runner.run_trials_vector`) the memory is ``(B, n, 2)``, one per arm, updated by
the same law; an arm whose trial diverged (``trial_metrics["diverged"][b]``) keeps its memory.

References (numbers as the paper cites them; its reference list is not part of the available
text, so the entries below are the standard works those citations point to):
    [1] Arimoto's group, "a learning control scheme based on a simple iteration rule" -- S. Arimoto,
        S. Kawamura, F. Miyazaki, "Bettering operation of robots by learning", J. Robotic
        Systems 1(2), 1984.
    [3, 7] "optimal learning control" -- quadratic cost on the next trial's error and input
        change, e.g. N. Amann, D. H. Owens, E. Rogers, "Iterative learning control for
        discrete-time systems with exponential rate of convergence", IEE Proc. Control Theory
        Appl. 143(2), 1996.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg
from numba import njit

from dolc_gym._checks import NON_NEGATIVE, POSITIVE, real_pair
from dolc_gym.control import DOBConfig, FeedbackGains
from dolc_gym.sim import OBS_SLICES

from .agent import Agent, FusedPlan, TrialTiming, follow_reference, memory_state, register, restore_memory, trial_memory
from .filters import zero_phase_lowpass

__all__ = ["DTypeILC", "PDTypeILC", "NormOptimalILC", "closed_loop_error_tf"]

#: Default memory limit of :class:`NormOptimalILC`'s lifted model (bytes): 2 GiB.
DEFAULT_MAX_LIFTED_BYTES = 2 << 30


def closed_loop_error_tf(mn: float, bn: float, kp: float, kv: float) -> tuple[np.ndarray, np.ndarray]:
    """``H(s) = 1 / (Mn s^2 + (Kv + Mn) s + (Kv + Kp))``, feed-forward -> (minus) joint error.

    With an ideal DOB a joint behaves as its nominal model ``Mn qdd + Bn qd = tau_c`` (the observer
    lumps everything else into the estimated disturbance), and the feedback law of eq. (14),
    ``tau_fb = Kv (e + de) + Kp e + (Mn - Bn) de``, plus the feed-forward ``u`` gives::

        Mn e'' + (Kv + Mn) e' + (Kv + Kp) e = Mn qdd_d + Bn qd_d - u

    so ``e = -H(s) u + (a part that repeats every trial)``; ``Bn`` cancels (eq. 14 feeds back
    ``(Mn - Bn) de``), it is an argument only for completeness. Returns ``(num, den)`` in
    descending powers of ``s``.
    """
    return np.array([1.0]), np.array([mn, kv + mn, kv + kp])


def riccati_gains(a: np.ndarray, b: np.ndarray, c: np.ndarray, w: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The backward Riccati pass of the norm-optimal update (:class:`NormOptimalILC`) for ``n`` steps:
    per step ``j`` the gain ``g_j = 1 / (B^T Q_j B + w)`` and ``K_j = g_j B^T Q_j A`` with
    ``Q_j = C^T C + P_{j+1}``, ``P_j = A^T Q_j A - A^T Q_j B K_j``, ``P_n = 0``; ``(g (n,), K (n, 2))``
    (compiled, scalar operations in a fixed order)."""
    return _riccati_gains(np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64),
                          np.ascontiguousarray(c, dtype=np.float64), float(w), int(n))


@njit(cache=True, nogil=True, error_model="numpy")
def _riccati_gains(a, b, c, w, n):  # pragma: no cover - compiled
    g, k = np.empty(n), np.empty((n, 2))
    a00, a01, a10, a11 = a[0, 0], a[0, 1], a[1, 0], a[1, 1]
    p00 = p01 = p11 = 0.0  # P, symmetric
    for j in range(n - 1, -1, -1):
        q00, q01, q11 = c[0] * c[0] + p00, c[0] * c[1] + p01, c[1] * c[1] + p11
        qb0, qb1 = q00 * b[0] + q01 * b[1], q01 * b[0] + q11 * b[1]  # Q B
        gj = 1.0 / ((b[0] * qb0 + b[1] * qb1) + w)
        k0, k1 = gj * (qb0 * a00 + qb1 * a10), gj * (qb0 * a01 + qb1 * a11)  # g B^T Q A
        g[j], k[j, 0], k[j, 1] = gj, k0, k1
        # A^T Q A - (A^T Q B) K
        qa00, qa01 = q00 * a00 + q01 * a10, q00 * a01 + q01 * a11
        qa10, qa11 = q01 * a00 + q11 * a10, q01 * a01 + q11 * a11
        atqb0, atqb1 = a00 * qb0 + a10 * qb1, a01 * qb0 + a11 * qb1
        p00 = (a00 * qa00 + a10 * qa10) - atqb0 * k0
        p11 = (a01 * qa01 + a11 * qa11) - atqb1 * k1
        p01 = 0.5 * (((a00 * qa01 + a10 * qa11) - atqb0 * k1) + ((a01 * qa00 + a11 * qa10) - atqb1 * k0))
    return g, k


def riccati_step(a: np.ndarray, b: np.ndarray, c: np.ndarray, g: np.ndarray, k: np.ndarray, e: np.ndarray,
                 lin: np.ndarray) -> np.ndarray:
    """``D = argmin ||e - G D||^2 + w ||D||^2 + 2 lin^T D`` for every row of ``e``, ``lin`` ``(R, n)``
    (``G`` the lifted model of ``(A, B, C)``, ``(g, k)`` from :func:`riccati_gains` with that ``w``):
    the solution of ``(G^T G + w I) D = G^T e - lin`` in ``O(n)`` by a backward pass for the
    co-state and a forward pass through the model (compiled; IEEE operations in a fixed order, no
    contraction). Row by row, so a row's numbers do not depend on the others (batched = single
    arm, bit for bit)."""
    e = np.ascontiguousarray(e, dtype=np.float64)
    lin = np.ascontiguousarray(lin, dtype=np.float64)
    return _riccati_rows(np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64),
                         np.ascontiguousarray(c, dtype=np.float64), np.ascontiguousarray(g), np.ascontiguousarray(k),
                         e, lin)


@njit(cache=True, nogil=True, error_model="numpy")
def _riccati_rows(a, b, c, g, k, e, lin):  # pragma: no cover - compiled
    rows, n = e.shape
    x = np.empty((rows, n))
    beta = np.empty(n)
    a00, a01, a10, a11 = a[0, 0], a[0, 1], a[1, 0], a[1, 1]
    for r in range(rows):
        p0 = 0.0
        p1 = 0.0
        for j in range(n - 1, -1, -1):  # co-state: p_j = A^T q_j - K_j^T beta_j, q_j = C^T e_{j+1} + p_{j+1}
            q0 = c[0] * e[r, j] + p0
            q1 = c[1] * e[r, j] + p1
            bt = (b[0] * q0 + b[1] * q1) - lin[r, j]
            beta[j] = bt
            p0 = (a00 * q0 + a10 * q1) - k[j, 0] * bt
            p1 = (a01 * q0 + a11 * q1) - k[j, 1] * bt
        s0 = 0.0
        s1 = 0.0
        for j in range(n):  # the optimal input and the model's state under it, from rest
            xj = g[j] * beta[j] - (k[j, 0] * s0 + k[j, 1] * s1)
            x[r, j] = xj
            s0, s1 = (a00 * s0 + a01 * s1) + b[0] * xj, (a10 * s0 + a11 * s1) + b[1] * xj
    return x


class _TrialILC(Agent):
    """Shared machinery: per-trial memory ``(n, 2)`` (or ``(B, n, 2)``), error records, checkpoints."""

    learns = True

    def __init__(self) -> None:
        super().__init__()
        self.memory: np.ndarray | None = None  # u_k over the trial, (n, 2) or (B, n, 2) N m
        self._e: np.ndarray | None = None  # e of samples 1..n of the current trial (rad)
        self._de: np.ndarray | None = None  # de of samples 1..n (rad/s)

    # -- trial protocol -------------------------------------------------------------------------
    def begin_trial(self, info: dict[str, Any]) -> None:
        """Allocate the (zero) memory on the first trial; check the timing on later ones.

        With a vector env (``info["num_envs"] = B``) the memory is ``(B, n, 2)``, one per arm.
        """
        self._check_trial(TrialTiming.from_info(info))
        super().begin_trial(info)
        assert self.timing is not None  # set by Agent.begin_trial
        self.memory = trial_memory(self.memory, info, self.timing.steps_per_trial)
        shape = self.memory.shape
        self._prepare_trial()
        self._e = np.zeros(shape)
        self._de = np.zeros(shape)

    def _check_trial(self, timing: TrialTiming) -> None:
        """Subclass hook: validate settings against the new trial's timing (e.g. lead, filter cutoff)."""

    def _prepare_trial(self) -> None:
        """Subclass hook: per-timing precomputation, once the trial's timing is accepted."""

    def _check_timing(self, timing: TrialTiming, mismatch: str) -> None:
        """A new reference resamples the memory over the phase; other settings than the memory's are
        refused (a checkpoint's: :class:`~baselines.agent.CheckpointError`): :func:`~baselines.agent.follow_reference`."""
        follow_reference(self, timing, mismatch)

    def _record(self, j: int, obs: np.ndarray) -> None:
        """Store ``e``, ``de`` of sample ``j`` (1..n) at row ``j - 1``."""
        assert self._e is not None and self._de is not None  # allocated by begin_trial
        o = np.asarray(obs, dtype=np.float64)
        self._e[..., j - 1, :] = o[..., OBS_SLICES["e"]]
        self._de[..., j - 1, :] = o[..., OBS_SLICES["de"]]

    def _trial_input(self) -> np.ndarray | None:
        """The feed-forward this trial applies, ``(n, 2)`` or ``(B, n, 2)`` N m: the memory (subclasses
        may add a probe)."""
        return self.memory

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The trial's feed-forward ``u_k(i)`` (N m) at the current step; records the observation."""
        i = self.step_index
        u = self._trial_input()
        if self._e is None or u is None or i >= u.shape[-2]:
            raise RuntimeError("act() called outside a trial or past its end; call begin_trial() first")
        if i >= 1:
            self._record(i, obs)
        self.step_index = i + 1
        return u[..., i, :].copy()

    def fused_plan(self) -> FusedPlan | None:
        """Vector envs: the memory as the compiled loop's (read-only) table, with the error log."""
        if self.memory is None or self.memory.ndim != 3:
            return None
        self.memory = np.ascontiguousarray(self.memory, dtype=np.float64)
        return FusedPlan(self.memory, log=True)

    def fused_replay(self, log: np.ndarray | None) -> None:
        # a fused trial follows begin_trial, with the log this agent's plan asks for
        assert self.memory is not None and self._e is not None and self._de is not None and log is not None
        n = self.memory.shape[-2]
        self._e[...] = log[:, 1:n + 1, 0:2]  # samples 1..n, as act() records them
        self._de[...] = log[:, 1:n + 1, 2:4]
        self.step_index = n

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Record sample ``n`` (``obs``) and update the memory; a diverged trial leaves it unchanged."""
        super().end_trial(obs, info)
        if self._e is None or self._de is None or self.memory is None:
            raise RuntimeError("end_trial() called without begin_trial()")
        n = self.memory.shape[-2]
        if self.step_index != n:
            if self.memory.ndim == 2 and np.all(info.get("diverged", False)):
                self._e = self._de = None
                self.memory_restored = True
                return  # incomplete record: keep u_k for the next trial
            raise RuntimeError(f"trial ended after {self.step_index} of {n} steps; "
                               "the memory would be indexed inconsistently")
        self._record(n, obs)  # sample n
        e, de, self._e, self._de = self._e, self._de, None, None
        new = self._update(self.memory, e, de)
        if new.shape != self.memory.shape:
            raise AssertionError(f"update returned shape {new.shape}, expected {self.memory.shape}")
        if self.memory.ndim == 3:  # arms whose trial diverged keep their memory
            metrics = info.get("trial_metrics") or {}
            diverged = np.broadcast_to(np.asarray(metrics.get("diverged", info.get("diverged", False)), dtype=bool),
                                       (self.memory.shape[0],))
            new = np.where(diverged[:, None, None], self.memory, new)
            self.memory_restored = diverged.copy()
        if not np.all(np.isfinite(new)):
            raise FloatingPointError("the ILC update produced a non-finite memory")
        self.memory = new

    def _update(self, u: np.ndarray, e: np.ndarray, de: np.ndarray) -> np.ndarray:
        """``u_{k+1}`` from ``u_k`` and the errors of samples 1..n (rows 0..n-1 of axis -2)."""
        raise NotImplementedError

    # -- state ----------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), **memory_state(self.memory, self.timing)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore the memory: shape ``(n, 2)`` (or ``(B, n, 2)``) with ``n = period_s / control_dt_s``."""
        super().load_state_dict(state)
        self._e = self._de = None
        self.step_index = 0
        self.memory, self.timing = restore_memory(state)


@register
class DTypeILC(_TrialILC):
    """Arimoto's D-type ILC [1]: ``u_{k+1}(i) = u_k(i) + Gamma de_k(i + 1)``.

    ``de_k(i + 1)`` is the velocity error (obs[2:4]) at the sample after step ``i`` (one-step lead
    for the relative degree). For the DOB-compensated loop of :func:`closed_loop_error_tf` the
    trial-to-trial error map at frequency ``w`` is ``1 - Gamma jw H(jw)``, and with
    ``H = 1 / (Mn s^2 + b s + a)``, ``b = Kv + Mn``, ``a = Kv + Kp``::

        |1 - Gamma jw H(jw)|^2 = 1 - (2 b Gamma - Gamma^2) w^2 |H(jw)|^2

    so the D-type law contracts every frequency exactly when ``0 < Gamma < 2 (Kv + Mn)``, fastest
    for ``Gamma = Kv + Mn``; whatever the gain it learns low frequencies slowly (``de`` is small
    there, contraction ~``1 - (b w / a)^2``).

    Default ``Gamma = Kv + Mn = (21.0, 20.4)`` N m s/rad (eq. 48-49: ``Mn = (1.0, 0.4)``,
    ``Kv = 20``): the fastest gain above, and the fastest of the gains tried on the default env.
    The unfiltered law does not converge for ever on the real loop (a 15 Hz component grows back
    after about 50-100 trials): use :class:`PDTypeILC` (Q-filter) for long runs. Gains tried and
    the long-run behaviour: docs/tuning_history.md, "DTypeILC".

    Args:
        gamma: learning gain ``Gamma`` per joint (N m per rad/s), non-negative scalar or pair.
    """

    key = "ilc_d"
    label = "Arimoto D-type ILC"

    def __init__(self, gamma: Any = (21.0, 20.4)) -> None:
        super().__init__()
        self.gamma = np.array(real_pair(gamma, "gamma", "non-negative and finite", NON_NEGATIVE))

    def _update(self, u, e, de):
        return u + self.gamma * de

    def config(self) -> dict[str, Any]:
        return {"gamma": self.gamma.tolist()}


@register
class PDTypeILC(_TrialILC):
    """PD-type robust ILC: ``u_{k+1} = Q[u_k + Lp e_k(i + lead) + Ld de_k(i + lead)]``.

    ``e_k(j)``, ``de_k(j)`` are the errors of sample ``j`` of trial ``k``; samples beyond the trial
    end (``i + lead > n``) are held at sample ``n``. The time shift ``lead`` (samples, >= 1) is
    the phase lead that compensates the lag of the closed loop ``H`` at the frequencies being
    learned (the classic "ILC with phase lead"). ``Q`` is a zero-phase low-pass
    (:func:`baselines.filters.zero_phase_lowpass`, cutoff ``q_cutoff_hz``, effective ``|H|^2`` of a
    2nd-order Butterworth; circular when the env's ``reset_mode == "continuous"``) that stops the
    learning of high frequencies where ``|1 - L H| < 1`` fails; ``q_cutoff_hz=None`` disables it.
    This is the robust (Q-filtered) ILC of the ILC surveys; the PD learning function goes back to
    Arimoto's PID-type laws [1].

    Defaults ``Lp = 100`` N m/rad, ``Ld = 20`` N m s/rad, ``lead = 10`` samples, ``q_cutoff_hz = 30``,
    chosen by a grid on the default env at 1 kHz (both time laws, 200 trials; docs/tuning_history.md,
    "PDTypeILC"): on the nominal model the error at DC shrinks by ``1 - Lp/(Kv + Kp) = 0.69`` per
    trial; ``Ld = Kv`` is the paper's weight of ``de`` in ``r = e + de``; a 10-sample lead keeps both
    laws monotone over 200 trials. ``lead`` counts *agent* samples: the default is 10 ms at
    the default 1 kHz; with ``frame_skip=10`` (10 ms steps) use ``lead=1`` -- 10 samples = 100 ms
    there makes the learning diverge within 10 trials.

    Args:
        lp: proportional learning gain per joint (N m/rad), non-negative.
        ld: derivative learning gain per joint (N m s/rad), non-negative.
        lead: time shift in agent samples (integer >= 1, below the trial length).
        q_cutoff_hz: Q-filter cutoff (Hz, below the agent's Nyquist frequency) or ``None``.
    """

    key = "ilc_pd_q"
    label = "PD-type ILC with lead and Q-filter"

    def __init__(self, lp: Any = (100.0, 100.0), ld: Any = (20.0, 20.0), lead: int = 10,
                 q_cutoff_hz: float | None = 30.0) -> None:
        super().__init__()
        self.lp = np.array(real_pair(lp, "lp", "non-negative and finite", NON_NEGATIVE))
        self.ld = np.array(real_pair(ld, "ld", "non-negative and finite", NON_NEGATIVE))
        if isinstance(lead, bool) or not isinstance(lead, (int, np.integer)) or lead < 1:
            raise ValueError(f"lead must be an integer >= 1 (samples), got {lead!r}")
        self.lead = int(lead)
        if q_cutoff_hz is not None:
            if isinstance(q_cutoff_hz, bool) or not isinstance(q_cutoff_hz, (int, float, np.integer, np.floating)) \
                    or not (math.isfinite(q_cutoff_hz) and q_cutoff_hz > 0):
                raise ValueError(f"q_cutoff_hz must be positive or None, got {q_cutoff_hz!r}")
            q_cutoff_hz = float(q_cutoff_hz)
        self.q_cutoff_hz = q_cutoff_hz

    def _check_trial(self, timing: TrialTiming) -> None:
        if self.lead >= timing.steps_per_trial:
            raise ValueError(f"lead {self.lead} must be below the {timing.steps_per_trial} steps of a trial")
        if self.q_cutoff_hz is not None and self.q_cutoff_hz >= 0.5 / timing.control_dt_s:
            raise ValueError(f"q_cutoff_hz {self.q_cutoff_hz} must be below the Nyquist frequency "
                             f"{0.5 / timing.control_dt_s:g} Hz of the agent's step {timing.control_dt_s} s")

    def _update(self, u, e, de):
        n = u.shape[-2]
        idx = np.minimum(np.arange(n) + self.lead, n) - 1  # sample i + lead (held at n) -> row
        new = u + self.lp * e[..., idx, :] + self.ld * de[..., idx, :]
        if self.q_cutoff_hz is not None:
            new = zero_phase_lowpass(new, self.q_cutoff_hz, self.timing.control_dt_s,
                                     periodic=self.timing.reset_mode == "continuous", axis=-2)
        return new

    def config(self) -> dict[str, Any]:
        return {"lp": self.lp.tolist(), "ld": self.ld.tolist(), "lead": self.lead, "q_cutoff_hz": self.q_cutoff_hz}


@register
class NormOptimalILC(_TrialILC):
    """Norm-optimal ILC [3, 7] in lifted form on the DOB-compensated nominal model.

    Model (per joint, :func:`closed_loop_error_tf`): ``e = -H(s) u + (repeating part)``. With ``H``
    ZOH-discretised at the agent's step, the lifted lower-triangular Toeplitz ``G`` (``n x n``,
    ``G[i, j] = h_{i-j+1}``, the Markov parameters ``h_m = C A^{m-1} B``) maps ``u(0..n-1)`` to
    ``e(1..n)``, so between trials ``e_{k+1} = e_k - G (u_{k+1} - u_k)``.

    Update: ``u_{k+1}`` minimises ``J = ||e_{k+1}||^2 + w_du ||u_{k+1} - u_k||^2 + w_u ||u_{k+1}||^2``.
    With ``D = u_{k+1} - u_k``, ``dJ/dD = -2 G^T (e_k - G D) + 2 w_du D + 2 w_u (u_k + D) = 0``::

        u_{k+1} = u_k + (G^T G + (w_du + w_u) I)^{-1} (G^T e_k - w_u u_k)

    For ``w_u = 0`` and an exact model ``e_{k+1} = w_du (G G^T + w_du I)^{-1} e_k``, a contraction:
    ``||e_k||`` decreases monotonically to zero (w_u > 0 trades a residual error for a smaller
    input). Per frequency the error is multiplied by about ``w_du / (|H|^2 + w_du)``, so learning
    is fast where ``|H|^2 >> w_du`` (low frequencies; ``|H(0)| = 1/(Kv + Kp)``) and switched off
    at high frequencies, which is what makes it tolerate the model error there. The weights are in
    (rad / N m)^2: default ``w_du = 1e-6`` against ``|H(0)|^2 = 9.8e-6`` (an error reduction of
    ~0.09 per trial at low frequency on the model), ``w_u = 0``.

    The update is solved without forming ``G``: ``(G^T G + w I) D = G^T e - w_u u`` is the
    normal equation of a finite-horizon LQ problem on the joint's state-space model, solved by a
    backward Riccati pass (:func:`riccati_gains`, once per trial length) and a co-state/forward pass
    per trial (:func:`riccati_step`), in ``O(n)`` time and memory (the lifted Cholesky solve it
    replaces agrees to ~1e-15 relative, a test shows). A trial of another length (a
    ``reference_shift``) costs one more Riccati pass, ~0.1 s at n = 2000. :meth:`lifted_model`
    builds the lifted ``G`` itself (``n^2`` memory, :meth:`lifted_bytes`: 160 MB at n = 2000), for
    analysis and tests.

    Args:
        w_du: weight on the input change (> 0 unless ``w_u > 0``), (rad/N m)^2.
        w_u: weight on the input itself (>= 0), (rad/N m)^2.
        nominal_inertia, nominal_damping: ``Mn``, ``Bn`` of the observer (eq. 48).
        kp, kv: feedback gains (eq. 49).
        max_lifted_bytes: memory limit of :meth:`lifted_model` (bytes, default 2 GiB: up to n = 7327
            steps per trial); a resource setting, not part of :meth:`config` (the update needs ``O(n)``).
    """

    key = "ilc_norm_opt"
    label = "norm-optimal ILC (nominal model; Riccati solve of the lifted problem)"

    def __init__(self, w_du: float = 1e-6, w_u: float = 0.0, nominal_inertia: Any = None,
                 nominal_damping: Any = None, kp: Any = None, kv: Any = None,
                 max_lifted_bytes: int = DEFAULT_MAX_LIFTED_BYTES) -> None:
        super().__init__()
        if isinstance(max_lifted_bytes, bool) or not isinstance(max_lifted_bytes, (int, np.integer)) \
                or max_lifted_bytes <= 0:
            raise ValueError(f"max_lifted_bytes must be a positive integer number of bytes, got {max_lifted_bytes!r}")
        self.max_lifted_bytes = int(max_lifted_bytes)
        for nm, w in (("w_du", w_du), ("w_u", w_u)):
            if isinstance(w, bool) or not isinstance(w, (int, float, np.integer, np.floating)) \
                    or not (math.isfinite(w) and w >= 0):
                raise ValueError(f"{nm} must be a non-negative number, got {w!r}")
        if w_du + w_u <= 0:
            raise ValueError("w_du + w_u must be positive (G^T G alone is ill-conditioned)")
        self.w_du, self.w_u = float(w_du), float(w_u)
        dob, fb = DOBConfig(), FeedbackGains()
        self.mn = np.array(real_pair(dob.nominal_inertia if nominal_inertia is None else nominal_inertia,
                                     "nominal_inertia", "positive and finite, in kg m^2", POSITIVE))
        self.bn = np.array(real_pair(dob.nominal_damping if nominal_damping is None else nominal_damping,
                                     "nominal_damping", "non-negative and finite", NON_NEGATIVE))
        self.kp = np.array(real_pair(fb.kp if kp is None else kp, "kp", "non-negative and finite", NON_NEGATIVE))
        self.kv = np.array(real_pair(fb.kv if kv is None else kv, "kv", "non-negative and finite", NON_NEGATIVE))
        if np.any(self.kp + self.kv <= 0):
            raise ValueError("kp + kv must be positive per joint (the nominal closed loop must be stable)")
        self._models: dict[tuple[int, float], list] = {}  # (n, dt) -> per joint (A, B, C, gains, K)

    # -- model ----------------------------------------------------------------------------------
    @staticmethod
    def lifted_bytes(n: int) -> int:
        """Peak memory (bytes) of the lifted model and its factors for ``n`` steps per trial:
        five ``n x n`` float64 matrices (``G`` for both joints, ``G^T G`` and two Cholesky factors)."""
        return 5 * 8 * int(n) * int(n)

    def _check_size(self, n: int) -> None:
        need = self.lifted_bytes(n)
        if need > self.max_lifted_bytes:
            raise ValueError(
                f"NormOptimalILC needs about {need / 2**30:.2f} GiB ({need} bytes) for the lifted n x n model of "
                f"n = {n} steps per trial, above max_lifted_bytes = {self.max_lifted_bytes} bytes; use fewer steps "
                "(a shorter period_s or a larger frame_skip) or raise max_lifted_bytes")

    def joint_model(self, j: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A (2, 2), B (2,), C (2,))`` of joint ``j``'s ``H`` ZOH-discretised at step ``dt`` (s):
        ``x' = A x + B u``, ``e = -C x`` (sign flipped, as the Markov parameters)."""
        from scipy import signal  # (lazily: scipy.signal costs a second of import time)
        num, den = closed_loop_error_tf(self.mn[j], self.bn[j], self.kp[j], self.kv[j])
        a, b, c, _ = signal.tf2ss(num, den)
        ad, bd, cd, _, _ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), dt, method="zoh")
        return ad, bd[:, 0].copy(), cd[0].copy()

    def impulse_response(self, n: int, dt: float) -> np.ndarray:
        """Markov parameters ``h_1..h_n`` of the ZOH-discretised ``H`` per joint, ``(n, 2)`` rad/(N m).

        ``h_m`` is the error response (sign flipped) at sample ``m`` to a unit feed-forward pulse
        held over the first sample.
        """
        h = np.empty((n, 2))
        for j in range(2):
            ad, bd, cd = self.joint_model(j, dt)
            x = bd.copy()
            for m in range(n):
                h[m, j] = cd @ x
                x = ad @ x
        return h

    def lifted_model(self, n: int, dt: float) -> np.ndarray:
        """Lifted ``G`` per joint, ``(2, n, n)``: lower-triangular Toeplitz, first column ``h_1..h_n``
        (the update solves the same problem without it, :func:`riccati_gains`).

        Raises ``ValueError`` (naming the size and ``max_lifted_bytes``) before allocating too much.
        """
        self._check_size(n)
        h = self.impulse_response(n, dt)
        return np.stack([scipy.linalg.toeplitz(h[:, j], np.zeros(n)) for j in range(2)])

    def _prepare_trial(self) -> None:
        assert self.timing is not None  # set by Agent.begin_trial
        key = (self.timing.steps_per_trial, self.timing.control_dt_s)
        if key not in self._models:
            w = self.w_du + self.w_u
            models = []
            for j in range(2):
                a, b, c = self.joint_model(j, key[1])
                models.append((a, b, c, *riccati_gains(a, b, c, w, key[0])))
            if len(self._models) >= 64:  # a reference_shift draws a few dozen trial lengths
                self._models.pop(next(iter(self._models)))
            self._models[key] = models

    def _update(self, u, e, de):
        assert self.timing is not None
        models = self._models[(self.timing.steps_per_trial, self.timing.control_dt_s)]
        new = np.empty_like(u)
        n = u.shape[-2]
        for j in range(2):
            ej, uj = e[..., j].reshape(-1, n), u[..., j].reshape(-1, n)  # (B, n) rows, one per arm
            new[..., j] = (uj + riccati_step(*models[j], ej, self.w_u * uj)).reshape(u.shape[:-1])
        return new

    def config(self) -> dict[str, Any]:
        return {"w_du": self.w_du, "w_u": self.w_u, "nominal_inertia": self.mn.tolist(),
                "nominal_damping": self.bn.tolist(), "kp": self.kp.tolist(), "kv": self.kv.tolist()}

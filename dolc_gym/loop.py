"""The closed loop of one simulation step, compiled once for single and batched environments.

Data flow of one step ``k -> k+1`` (``sim_dt`` s), for every arm ``b`` of a batch::

    measured qm, dqm (t_k) --> e = q_d - qm, de = dq_d - dqm, r = e + de         (eq. 15)
    tau_fb = Kv r + Kp e + (Mn - Bn) de                                         (eq. 14)
    tau_c  = tau_ff + tau_fb                                                    (eq. 17)
    tau    = tau_c + d_hat,  d_hat = Q[tau] - Q Pn^-1[dqm]                       (Fig. 2)
    plant RK4 over [t_k, t_k+1] with tau + tau_ext held (zero-order hold)       (eq. 1-2)
    measure qm = q + noise, dqm = dq (or a band-limited derivative of qm)

All arrays are batch-first. The kernel keeps every per-arm quantity in one float64 row of
``state`` (named offsets ``S_*``), writes the quantities of the last sub-step into ``out``
(offsets ``O_*``) and, if asked, one row per sample into ``rec`` (offsets ``R_*``).
"""

from __future__ import annotations

import ctypes
import math
import os
import site
import sys
import types

import numba
import numpy as np
from numba import njit, prange

from ._checks import integer
from .control import _command, _dob_joint, _feedback, _filtered_error, _lumped_disturbance, _ss_out, _ss_update
from .physics import _fk, _jac, _rk4

#: OpenMP settings applied (``os.environ.setdefault``: a value set before importing this module
#: wins) before numba loads its OpenMP runtime, which it does when it starts its threads at the
#: first threaded kernel call: idle OpenMP workers sleep at once instead of spinning (libgomp spins
#: ~3 ms after every parallel region by default, Intel's runtime 200 ms). Spinning workers compete
#: with the main thread for the cores: on 2 cores beside one busy process the threaded kernel ran
#: 2.4-4x slower (the 1000-seed learning-controller sweep 3x, 15-27x with more load beside it);
#: with sleeping workers 0.8-1.7x (``benchmarks/contention.py``). The price is a wake-up per call:
#: small batches (64 arms) run up to ~30 % slower on a quiet machine (larger ones and the sweep
#: do not). Set ``OMP_WAIT_POLICY=ACTIVE`` (or ``GOMP_SPINCOUNT``) first to spin instead.
OPENMP_DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}
for _name, _value in OPENMP_DEFAULTS.items():
    os.environ.setdefault(_name, _value)


def _load_pip_tbb() -> str | None:
    """Let numba find a pip-installed oneTBB (``pip install tbb``), its first-choice threading layer.

    TBB's work-stealing pool needs no barrier with a preempted worker: beside a busy process it was
    the fastest layer measured, and on a quiet machine as fast as spinning OpenMP or faster. pip puts
    ``libtbb.so.12`` in ``<prefix>/lib``, which the loader does not search in a virtualenv (numba
    issue 6108), so numba falls back to OpenMP; loading it by full path first makes numba's
    ``dlopen("libtbb.so.12")`` find it. Returns the path loaded, or None (nothing to do or found).
    """
    if not sys.platform.startswith("linux") or numba.config.THREADING_LAYER in ("omp", "workqueue"):
        return None
    try:
        ctypes.CDLL("libtbb.so.12")
        return None  # on the loader's path already
    except OSError:
        pass
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix, site.getuserbase())):
        path = os.path.join(prefix, "lib", "libtbb.so.12")
        if os.path.exists(path):
            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            except OSError:
                return None
            return path
    return None


TBB_LOADED = _load_pip_tbb()

# state row
S_Q, S_DQ, S_QM, S_DQM, S_XQ, S_XQP, S_XV, S_K = 0, 2, 4, 6, 8, 12, 16, 20
# per-trial accumulators (true errors, samples t_1..t_k): sum |ex|^2, sum |ex|, max |ex| (m),
# sum e^2 per joint (rad^2), sum tau^2 per joint (N^2 m^2), saturated steps, samples
S_SEX2, S_SEX, S_MEX, S_SEQ2, S_STAU2, S_NSAT, S_N = 21, 22, 23, 24, 26, 28, 29
S_FFSAT = 30  # agent steps whose feed-forward was clipped to the action bounds
NS = 31
# reference row (per sample k = 0..N)
REF_Q, REF_DQ, REF_X, REF_DX, REF_SIN, REF_COS = 0, 2, 4, 6, 8, 9  # sin/cos of 2 pi t / T
NREF = 10
# disturbance row (per sample): external torque (used on [t_k, t_k+1]) and measurement noise at t_k
D_TEXT, D_NOISE = 0, 2
ND = 4
# config vector
C_KP, C_KV, C_MN, C_BN, C_TMAX, C_DT, C_RK4, C_DOB, C_EST, C_MAXERR, C_MAXVEL, C_PERIOD = 0, 2, 4, 6, 8, 10, 11, 12, 13, 14, 15, 16
C_AMAX = 17  # feed-forward (action) bound per joint, N m
NC = 19
# out row: state after the last sub-step and the torques of that sub-step
(O_Q, O_DQ, O_QM, O_DQM, O_QD, O_DQD, O_X, O_XD, O_E, O_DE, O_R,
 O_TFB, O_TFF, O_TAU, O_DHAT, O_TD, O_TEXT) = range(0, 34, 2)
O_REW, O_NSUB, O_TSAT, O_SIN, O_COS, O_FFSAT = 34, 35, 36, 37, 38, 39
NO = 41
# observation row (the env's documented layout): e, de, q_meas, dq_meas, q_d, dq_d, sin, cos
NOBS = 14
# record row (per sample k = 1..N; row 0 holds the initial errors)
(R_EX, R_DEX, R_EQ, R_TAU, R_TFF, R_TFB, R_DHAT, R_TD, R_Q, R_DQ) = range(0, 20, 2)
R_TSAT = 20
NR = 21

#: Reward scale: the reward of one sim step is ``-(|x - x_d| / REWARD_SCALE_M)^2``.
REWARD_SCALE_M = 1e-3

#: Arm status: running; stopped by a non-finite state; stopped by a bound; held (not stepped this
#: call, e.g. an arm the vector env is resetting or keeps frozen). The kernel steps only STATUS_OK.
STATUS_OK, STATUS_NONFINITE, STATUS_BOUND, STATUS_HELD = 0, 1, 2, 3


def _run_substeps(pv, state, tau_ff, ref, dist, filt, cfg, n_sub, out, obs, rec, record, status):
    """Advance every arm of the batch by ``n_sub`` simulation steps with feed-forward ``tau_ff``.

    ``tau_ff (B, 2)`` is clipped in place to ``+-cfg[C_AMAX]`` (N m); clipped joints are flagged in
    ``out[:, O_FFSAT]`` and counted in ``state[:, S_FFSAT]``. ``obs (B, NOBS)`` receives the
    observations after the step.

    Shapes: ``pv (B, P)`` parameters, ``state (B, NS)``, ``tau_ff (B, 2)`` N m, ``ref (N+1, NREF)``,
    ``dist (Bd, Nd, ND)`` with ``Bd`` in {1, B} and ``Nd`` in {1, N+1} (broadcast: a batch without
    time-varying disturbances passes one zero row), ``filt (3, 2, 9)`` packed filters (Q,
    Q Pn^-1, velocity estimator), ``cfg (NC,)``, ``out (B, NO)``, ``rec (B, N+1, NR)`` (written only
    if ``record``), ``status (B,)``. Arms with a non-zero ``status`` are skipped; an arm whose next
    state would be non-finite or beyond the bounds is not advanced and gets ``status`` 1
    (non-finite) or 2 (bound). Compiled twice: :func:`run_substeps` (serial) and
    :func:`run_substeps_parallel` (threads over the batch).
    """
    nb = state.shape[0]
    d_per_env = 1 if dist.shape[0] > 1 else 0  # index multipliers for the broadcast rows
    d_per_step = 1 if dist.shape[1] > 1 else 0
    dt = cfg[C_DT]
    n_rk = int(cfg[C_RK4])
    h = dt / n_rk
    use_dob = cfg[C_DOB] != 0.0
    use_est = cfg[C_EST] != 0.0
    max_err = cfg[C_MAXERR]
    max_vel = cfg[C_MAXVEL]
    w_rew = 1.0 / (REWARD_SCALE_M * REWARD_SCALE_M)
    for b in prange(nb):
        if status[b] != 0:
            continue
        s = state[b]
        o = out[b]
        p = pv[b]
        db = b * d_per_env
        o[O_FFSAT] = 0.0
        o[O_FFSAT + 1] = 0.0
        if n_sub > 0:
            for j in range(2):
                lim = cfg[C_AMAX + j]
                if tau_ff[b, j] > lim:
                    tau_ff[b, j] = lim
                    o[O_FFSAT + j] = 1.0
                elif tau_ff[b, j] < -lim:
                    tau_ff[b, j] = -lim
                    o[O_FFSAT + j] = 1.0
            if o[O_FFSAT] != 0.0 or o[O_FFSAT + 1] != 0.0:
                s[S_FFSAT] += 1.0
        rew_sum = 0.0
        n_sat = 0
        n_done = 0
        for _ in range(n_sub):
            k = int(s[S_K])
            # feedback on measurements (eq. 14-15) and the command (eq. 17)
            e1 = ref[k, REF_Q] - s[S_QM]
            e2 = ref[k, REF_Q + 1] - s[S_QM + 1]
            de1 = ref[k, REF_DQ] - s[S_DQM]
            de2 = ref[k, REF_DQ + 1] - s[S_DQM + 1]
            fb1 = _feedback(cfg[C_KP], cfg[C_KV], cfg[C_MN], cfg[C_BN], e1, de1)
            fb2 = _feedback(cfg[C_KP + 1], cfg[C_KV + 1], cfg[C_MN + 1], cfg[C_BN + 1], e2, de2)
            tc1 = _command(tau_ff[b, 0], fb1)
            tc2 = _command(tau_ff[b, 1], fb2)
            # disturbance observer (Fig. 2)
            if use_dob:
                t1, dh1, sat1 = _dob_joint(filt[0, 0], filt[1, 0], s[S_XQ:S_XQ + 2], s[S_XQP:S_XQP + 2],
                                           tc1, s[S_DQM], cfg[C_TMAX])
                t2, dh2, sat2 = _dob_joint(filt[0, 1], filt[1, 1], s[S_XQ + 2:S_XQ + 4], s[S_XQP + 2:S_XQP + 4],
                                           tc2, s[S_DQM + 1], cfg[C_TMAX + 1])
            else:
                dh1 = 0.0
                dh2 = 0.0
                t1 = min(max(tc1, -cfg[C_TMAX]), cfg[C_TMAX])
                t2 = min(max(tc2, -cfg[C_TMAX + 1]), cfg[C_TMAX + 1])
                sat1 = t1 != tc1
                sat2 = t2 != tc2
            dk = k * d_per_step
            te1 = dist[db, dk, D_TEXT]
            te2 = dist[db, dk, D_TEXT + 1]
            # plant (eq. 1-2), RK4 with zero-order-hold torque
            q1, q2, dq1, dq2 = s[S_Q], s[S_Q + 1], s[S_DQ], s[S_DQ + 1]
            a1, a2, acc1, acc2 = 0.0, 0.0, 0.0, 0.0
            for i in range(n_rk):
                q1, q2, dq1, dq2, a1, a2, _, _ = _rk4(p, q1, q2, dq1, dq2, t1 + te1, t2 + te2, h)
                if i == 0:
                    acc1, acc2 = a1, a2
            # lumped disturbance of eq. (3)-(4) at t_k: tau_d = tau - Mn ddq - Bn dq
            td1 = _lumped_disturbance(t1, acc1, s[S_DQ], cfg[C_MN], cfg[C_BN])
            td2 = _lumped_disturbance(t2, acc2, s[S_DQ + 1], cfg[C_MN + 1], cfg[C_BN + 1])
            kn = k + 1
            finite = (math.isfinite(q1) and math.isfinite(q2) and math.isfinite(dq1) and math.isfinite(dq2))
            if not finite:
                status[b] = STATUS_NONFINITE
                break
            if (abs(ref[kn, REF_Q] - q1) > max_err or abs(ref[kn, REF_Q + 1] - q2) > max_err
                    or abs(dq1) > max_vel or abs(dq2) > max_vel):
                status[b] = STATUS_BOUND
                break
            # measurement at t_k+1
            dkn = kn * d_per_step
            qm1 = q1 + dist[db, dkn, D_NOISE]
            qm2 = q2 + dist[db, dkn, D_NOISE + 1]
            if use_est:
                dqm1 = _ss_out(filt[2, 0], s[S_XV:S_XV + 2], qm1)
                dqm2 = _ss_out(filt[2, 1], s[S_XV + 2:S_XV + 4], qm2)
                _ss_update(filt[2, 0], s[S_XV:S_XV + 2], qm1)
                _ss_update(filt[2, 1], s[S_XV + 2:S_XV + 4], qm2)
            else:
                dqm1 = dq1
                dqm2 = dq2
            s[S_Q], s[S_Q + 1], s[S_DQ], s[S_DQ + 1] = q1, q2, dq1, dq2
            s[S_QM], s[S_QM + 1], s[S_DQM], s[S_DQM + 1] = qm1, qm2, dqm1, dqm2
            s[S_K] = kn
            # true Cartesian tracking error at t_k+1
            x1, x2 = _fk(p, q1, q2)
            j11, j12, j21, j22 = _jac(p, q1, q2)
            ex1 = x1 - ref[kn, REF_X]
            ex2 = x2 - ref[kn, REF_X + 1]
            ex_sq = ex1 * ex1 + ex2 * ex2
            rew_sum -= ex_sq * w_rew
            eq1 = ref[kn, REF_Q] - q1
            eq2 = ref[kn, REF_Q + 1] - q2
            s[S_SEX2] += ex_sq
            ex_norm = math.sqrt(ex_sq)
            s[S_SEX] += ex_norm
            if ex_norm > s[S_MEX]:
                s[S_MEX] = ex_norm
            s[S_SEQ2] += eq1 * eq1
            s[S_SEQ2 + 1] += eq2 * eq2
            s[S_STAU2] += t1 * t1
            s[S_STAU2 + 1] += t2 * t2
            s[S_N] += 1.0
            if sat1 or sat2:
                n_sat += 1
                s[S_NSAT] += 1.0
            n_done += 1
            if record:
                r = rec[b, kn]
                r[R_EX], r[R_EX + 1] = ex1, ex2
                r[R_DEX] = j11 * dq1 + j12 * dq2 - ref[kn, REF_DX]
                r[R_DEX + 1] = j21 * dq1 + j22 * dq2 - ref[kn, REF_DX + 1]
                r[R_EQ], r[R_EQ + 1] = eq1, eq2
                r[R_TAU], r[R_TAU + 1] = t1, t2
                r[R_TFF], r[R_TFF + 1] = tau_ff[b, 0], tau_ff[b, 1]
                r[R_TFB], r[R_TFB + 1] = fb1, fb2
                r[R_DHAT], r[R_DHAT + 1] = dh1, dh2
                r[R_TD], r[R_TD + 1] = td1, td2
                r[R_Q], r[R_Q + 1] = q1, q2
                r[R_DQ], r[R_DQ + 1] = dq1, dq2
                r[R_TSAT] = 1.0 if (sat1 or sat2) else 0.0
            # quantities of this sub-step for info
            o[O_X], o[O_X + 1] = x1, x2
            o[O_TFB], o[O_TFB + 1] = fb1, fb2
            o[O_TFF], o[O_TFF + 1] = tau_ff[b, 0], tau_ff[b, 1]
            o[O_TAU], o[O_TAU + 1] = t1, t2
            o[O_DHAT], o[O_DHAT + 1] = dh1, dh2
            o[O_TD], o[O_TD + 1] = td1, td2
            o[O_TEXT], o[O_TEXT + 1] = te1, te2
        # state-derived outputs (valid also when the arm did not move)
        k = int(s[S_K])
        for j in range(2):
            o[O_Q + j] = s[S_Q + j]
            o[O_DQ + j] = s[S_DQ + j]
            o[O_QM + j] = s[S_QM + j]
            o[O_DQM + j] = s[S_DQM + j]
            o[O_QD + j] = ref[k, REF_Q + j]
            o[O_DQD + j] = ref[k, REF_DQ + j]
            o[O_XD + j] = ref[k, REF_X + j]
            o[O_E + j] = ref[k, REF_Q + j] - s[S_QM + j]
            o[O_DE + j] = ref[k, REF_DQ + j] - s[S_DQM + j]
            o[O_R + j] = _filtered_error(o[O_E + j], o[O_DE + j])
        if n_done == 0:
            x1, x2 = _fk(p, s[S_Q], s[S_Q + 1])
            o[O_X], o[O_X + 1] = x1, x2
        o[O_REW] = rew_sum / n_done if n_done > 0 else 0.0
        o[O_NSUB] = n_done
        o[O_TSAT] = n_sat
        o[O_SIN] = ref[k, REF_SIN]
        o[O_COS] = ref[k, REF_COS]
        ob = obs[b]
        for j in range(2):
            ob[0 + j] = o[O_E + j]
            ob[2 + j] = o[O_DE + j]
            ob[4 + j] = o[O_QM + j]
            ob[6 + j] = o[O_DQM + j]
            ob[8 + j] = o[O_QD + j]
            ob[10 + j] = o[O_DQD + j]
        ob[12] = o[O_SIN]
        ob[13] = o[O_COS]


def _renamed(fn, name: str):
    """A copy of ``fn`` under another name: numba's on-disk cache is keyed by the function's name,
    so the serial and the threaded compilations of one source need distinct names."""
    copy = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    copy.__qualname__ = name
    copy.__doc__ = fn.__doc__
    return copy


_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}
run_substeps = njit(**_JIT)(_renamed(_run_substeps, "run_substeps_serial"))
run_substeps_parallel = njit(parallel=True, **_JIT)(_renamed(_run_substeps, "run_substeps_threaded"))


def check_threads(threads) -> int | None:
    """Validate a kernel thread count: ``None`` (automatic) or an integer from 1 to numba's
    ``NUMBA_NUM_THREADS`` (the size of its thread pool, every core by default)."""
    if threads is None:
        return None
    limit = numba.config.NUMBA_NUM_THREADS
    return integer(threads, "threads", f"None or an integer from 1 to NUMBA_NUM_THREADS = {limit}",
                   lambda n: 1 <= n <= limit)


def run_on_threads(threads: int, kernel, args: tuple) -> None:
    """``kernel(*args)`` on ``threads`` threads; numba's (thread-local) thread count is restored."""
    previous = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        kernel(*args)
    finally:
        numba.set_num_threads(previous)


# ---------------------------------------------------------------------------------------------
# Fused trials: the agent's per-step work inside the compiled loop (no per-step Python)
# ---------------------------------------------------------------------------------------------
def _make_fused(step_kernel):
    """A whole-trial loop around ``step_kernel`` (serial or threaded :func:`_run_substeps`).

    Per agent step ``i`` and arm ``b``, from the observation ``obs`` of sample ``i`` (rows of the
    env's layout: ``e`` at 0:2, ``de`` at 2:4): optionally log ``e``, ``de`` (``log (B, n+1, 4)``,
    row ``i``), then the feed-forward ``tau_ff = table[b, i]``, or, with ``literal``, the learning
    law eq. (16) applied as ``r`` is measured, ``table[b, i] = table[b, i] + gain[b] * r`` with
    ``r = e + de`` (eq. 15), written back into the table (the memory); then ``fs`` simulation
    steps. The arithmetic is the step API's, operation for operation, so results are bit-identical.
    The observation after the last step is logged in row ``n``.
    """

    def fused(pv, state, table, gain, literal, ref, dist, filt, cfg, fs, out, obs, rec, record, status,
              log, do_log):
        nb = state.shape[0]
        n = table.shape[1]
        tau = np.empty((nb, 2))
        for i in range(n):
            for b in range(nb):
                e1, e2, de1, de2 = obs[b, 0], obs[b, 1], obs[b, 2], obs[b, 3]
                if do_log:
                    log[b, i, 0], log[b, i, 1], log[b, i, 2], log[b, i, 3] = e1, e2, de1, de2
                if literal:
                    table[b, i, 0] = table[b, i, 0] + gain[b, 0] * _filtered_error(e1, de1)
                    table[b, i, 1] = table[b, i, 1] + gain[b, 1] * _filtered_error(e2, de2)
                tau[b, 0] = table[b, i, 0]
                tau[b, 1] = table[b, i, 1]
            step_kernel(pv, state, tau, ref, dist, filt, cfg, fs, out, obs, rec, record, status)
        if do_log:
            for b in range(nb):
                log[b, n, 0], log[b, n, 1], log[b, n, 2], log[b, n, 3] = obs[b, 0], obs[b, 1], obs[b, 2], obs[b, 3]

    return fused


fused_trial = njit(**_JIT)(_renamed(_make_fused(run_substeps), "fused_trial_serial"))
fused_trial_parallel = njit(**_JIT)(_renamed(_make_fused(run_substeps_parallel), "fused_trial_threaded"))

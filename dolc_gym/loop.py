"""The closed loop of one simulation step, compiled once for single and batched environments.

Data flow of one step ``k -> k+1`` (``sim_dt`` s), for every arm ``b`` of a batch::

    measured qm, dqm (t_k) --> e = q_d - qm, de = dq_d - dqm, r = e + de         (eq. 15)
    tau_fb = Kv r + Kp e + (Mn - Bn) de                                         (eq. 14)
    tau_c  = tau_ff + tau_fb                                                    (eq. 17)
    tau    = tau_c + d_hat,  d_hat = Q[tau] - Q Pn^-1[dqm]                       (Fig. 2)
    plant RK4 over [t_k, t_k+1] with tau + tau_ext held (zero-order hold)       (eq. 1-2)
    measure qm = q + noise, dqm = dq (or a band-limited derivative of qm)

Layout: blocks of :data:`LANES` arms, structure of arrays inside a block (the arm index
innermost). Every per-arm quantity is one float64 row of a block of ``state (C, NS, LANES)``
(named offsets ``S_*``), the quantities of the last sub-step rows of ``out (C, NO, LANES)``
(offsets ``O_*``), the parameters rows of ``pv (C, P, LANES)``; so the kernel's loops over the
arms of a block read and write contiguous rows of one small piece of memory (and the sines and
cosines are plain arithmetic, :func:`dolc_gym.physics._sincos`), so LLVM vectorises the passes
over a block (8 arms per AVX-512 instruction). The per-arm ``status`` and ``tau_ff`` are copied
into block rows at the start of a call for the same reason (the status is written back at its
end). The Gymnasium-facing arrays stay batch-first:
actions ``tau_ff (B, 2)``, observations ``obs (B, NOBS)`` and, if asked, one record row per sample
``rec (B, N+1, NR)`` (offsets ``R_*``).
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import pickle
import site
import sys
import types
import warnings
from typing import Any, Callable

import numba
import numba.core.caching
import numba.core.dispatcher
import numpy as np
from numba import njit, prange
from numba.extending import register_jitable

from ._checks import integer
from .control import _command, _dob_joint, _feedback, _filtered_error, _lumped_disturbance, _ss_step
from .physics import _fk, _fk_of, _jac, _rk4, _rk4_of, _sincos

#: OpenMP settings applied (``os.environ.setdefault``: a value set before importing this module
#: wins) before numba loads its OpenMP runtime: idle OpenMP workers sleep at once instead of
#: spinning, because spinning workers compete with the main thread for the cores on a loaded
#: machine. Set ``OMP_WAIT_POLICY=ACTIVE`` (or ``GOMP_SPINCOUNT``) first to spin instead.
#: Measurements: docs/kernel_notes.md, "OpenMP wait policy".
OPENMP_DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}
for _name, _value in OPENMP_DEFAULTS.items():
    os.environ.setdefault(_name, _value)


def _load_pip_tbb() -> str | None:
    """Let numba find a pip-installed oneTBB (``pip install tbb``), its first-choice threading layer.

    TBB's work-stealing pool needs no barrier with a preempted worker (the fastest layer beside a
    busy process; docs/kernel_notes.md, "Threading layer"). pip puts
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

#: The sources compiled into this module's kernels. numba's cache stamps a function by the file it
#: is defined in (this one), so an edit to physics.py or control.py alone would leave stale kernels
#: in the cache: the kernels' stamp here is the hash of all three.
KERNEL_SOURCES = tuple(os.path.join(os.path.dirname(os.path.abspath(__file__)), name)
                       for name in ("loop.py", "physics.py", "control.py"))


def kernel_sources_stamp() -> bytes:
    """SHA-256 of :data:`KERNEL_SOURCES`' contents: the freshness stamp of the cached kernels."""
    digest = hashlib.sha256()
    for path in KERNEL_SOURCES:
        with open(path, "rb") as f:
            digest.update(f.read())
    return digest.digest()


def _kernel_locator(base: Any) -> Any:
    """numba cache locator ``base`` for this file's functions, stamped by :func:`kernel_sources_stamp`."""

    class KernelCacheLocator(base):
        def get_source_stamp(self):
            return kernel_sources_stamp()

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.abspath(py_file) != KERNEL_SOURCES[0]:
                return None  # not a kernel of this module: numba's own locators
            return super().from_function(py_func, py_file)

    KernelCacheLocator.__name__ = KernelCacheLocator.__qualname__ = f"Kernel{base.__name__}"
    return KernelCacheLocator


try:  # ahead of numba's own (NUMBA_CACHE_DIR's, then __pycache__'s); another numba: its own stamp
    numba.core.caching.CacheImpl._locator_classes[:0] = [
        _kernel_locator(numba.core.caching.UserProvidedCacheLocator),
        _kernel_locator(numba.core.caching.InTreeCacheLocator)]
except AttributeError:
    warnings.warn("numba's cache locators moved: kernels are cached by loop.py's own hash only", stacklevel=1)

# numba's inliner (``inline="always"``, used for some physics helpers; the others LLVM inlines)
# trips its own internal "pedantic" IR check, which asks to be reported upstream; the compiled code
# is unaffected (every kernel is tested bit for bit against the step API and the NumPy physics).
warnings.filterwarnings("ignore", message=r"variable '.*' is not in scope",
                        category=numba.core.errors.NumbaIRAssumptionWarning)

# state row
S_Q, S_DQ, S_QM, S_DQM, S_XQ, S_XQP, S_XV, S_K = 0, 2, 4, 6, 8, 12, 16, 20
# per-trial accumulators (true errors, samples t_1..t_k): sum |ex|^2, sum |ex|, max |ex| (m),
# sum e^2 per joint (rad^2), sum tau^2 per joint (N^2 m^2), saturated steps, samples
S_SEX2, S_SEX, S_MEX, S_SEQ2, S_STAU2, S_NSAT, S_N = 21, 22, 23, 24, 26, 28, 29
S_FFSAT = 30  # agent steps whose feed-forward was clipped to the action bounds
# sin q1, cos q1, sin q2, cos q2 of S_Q (physics._sincos): computed once per step by the forward
# kinematics of ``check``, used again by the next step's first RK4 stage; whoever writes S_Q writes
# these too (BatchSim.reset)
S_SC = 31
NS = 35
# reference row (per sample k = 0..N)
REF_Q, REF_DQ, REF_X, REF_DX, REF_SIN, REF_COS = 0, 2, 4, 6, 8, 9  # sin/cos of 2 pi t / T
NREF = 10
# disturbance row (per sample): external torque (used on [t_k, t_k+1]) and measurement noise at t_k
D_TEXT, D_NOISE = 0, 2
ND = 4
# config vector
C_KP, C_KV, C_MN, C_BN, C_TMAX, C_DT, C_RK4, C_DOB, C_EST, C_MAXERR, C_MAXVEL, C_PERIOD = 0, 2, 4, 6, 8, 10, 11, 12, 13, 14, 15, 16
C_AMAX = 17  # feed-forward (action) bound per joint, N m
C_RSRC = 19  # reward source: 0 true tip position, 1 forward kinematics of the measured joint angles
NC = 20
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


def _renamed(fn, name: str):
    """A copy of ``fn`` under another name: numba's on-disk cache is keyed by the function's name,
    so the compilations of one source (serial, threaded, with and without Coulomb friction) need
    distinct names."""
    copy = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    copy.__qualname__ = name
    copy.__doc__ = fn.__doc__
    return copy


_JIT: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy"}


def _closure_key(fn) -> bytes:
    """A per-process-stable digest of ``fn``'s bytecode and what it closes over: a compiled function
    in a cell by its name and (recursively) its own key, anything else by its pickle."""
    digest = hashlib.sha256(fn.__code__.co_code)
    for cell in fn.__closure__ or ():
        value = cell.cell_contents
        if isinstance(value, numba.core.dispatcher.Dispatcher):
            digest.update(value.py_func.__qualname__.encode() + _closure_key(value.py_func))
        else:
            digest.update(pickle.dumps(value))
    return digest.digest()


class _KernelCache(numba.core.caching.FunctionCache):
    """numba's function cache, keyed by :func:`_closure_key`. numba's own key pickles the closure,
    and a dispatcher pickles with a per-process uuid: every kernel that calls a pass in a cell missed
    the cache in each new process, was compiled again and added one more entry on disk."""

    def _index_key(self, sig, codegen):
        return sig, codegen.magic_tuple(), _closure_key(self._py_func).hex()


def _jit(fn, **options):
    """``njit(**_JIT, **options)(fn)`` cached by :class:`_KernelCache`."""
    dispatcher = njit(**_JIT, **options)(fn)
    dispatcher._cache = _KernelCache(dispatcher.py_func)
    return dispatcher

#: Arms per block: the kernel works through the batch in blocks of this many arms (8 AVX-512
#: vectors per row; a block's rows, ~150 x 64 x 8 B, stay in the L2 cache); the threaded kernel hands
#: blocks to threads. Block sizes measured: docs/kernel_notes.md, "Block size and row stride".
LANES = 64
#: Stride of a block's rows (doubles): unpadded (padding did not help; docs/kernel_notes.md).
ROW = LANES
# scratch rows per block (arm index innermost): the reference and disturbance samples of the step
(G_QD, G_DQD, G_QN, G_XN, G_TE, G_NZ) = range(0, 12, 2)
# ... the quantities of the step carried from one pass to the next, and per-call accumulators
(X_Q, X_DQ, X_T, X_TFB, X_DHAT, X_ACC, X_TAPP) = range(12, 26, 2)
X_SAT, X_RUN0, X_REW, X_NDONE, X_NSAT, X_OK = 26, 27, 28, 29, 30, 31
# ... and the arm's running flag, status code and feed-forward (copies of ``status`` and ``tau_ff``
# in the block, so that the passes over arms touch nothing but block rows)
X_RUN, X_STAT, X_TFF = 32, 33, 34
# ... the new state's tip (m), the step's lumped disturbance (N m), the measured reward error (m^2)
X_XT, X_TD, X_RSQ = 36, 38, 40
X_SC = 41  # ... and the sines and cosines of the new state's angles (S_SC)
X_XQ, X_RANSTEP = 45, 53  # ... the observer's next state (S_XQ, S_XQP) and whether the arm ran this step
NSCRATCH = 54


@register_jitable(inline="always")
def _packed(filt, which, joint):
    """Packed filter ``filt[which, joint]`` (9 numbers, see :func:`dolc_gym.control._ss_step`) as
    a tuple of floats, loaded once before a loop over arms."""
    f = filt[which, joint]
    return (f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8])


@register_jitable(inline="always")
def _lane_params(p, i):
    """The parameter vector of lane ``i`` of a block ``p (P, LANES)`` as a tuple of floats (a view
    would need reference counting, which stops the loop over arms from vectorising)."""
    return (p[0 * ROW + i], p[1 * ROW + i], p[2 * ROW + i], p[3 * ROW + i], p[4 * ROW + i], p[5 * ROW + i], p[6 * ROW + i], p[7 * ROW + i], p[8 * ROW + i], p[9 * ROW + i],
            p[10 * ROW + i], p[11 * ROW + i], p[12 * ROW + i], p[13 * ROW + i], p[14 * ROW + i], p[15 * ROW + i], p[16 * ROW + i])


#: The compiled inner passes over one block (``control``, ``integrate``, ``check``, ``measure_*``,
#: ``measured_reward``, ``account_*``, ``record_rows``) without (``False``) and with (``True``)
#: Coulomb friction, by name, for profiling them one by one
#: (benchmarks/kernel_profile.py).
INNER_PASSES: dict[bool, dict[str, Any]] = {}


def _make_control(coulomb: bool):
    """Pass 1 (``control`` below) for batches with or without Coulomb friction (:func:`_make_kernels`)."""

    def control(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status):
        """Pass 1 over the arms of a block (written to vectorise): feedback, command, observer, first RK4 step."""
        # settings of the step, loaded once (kept out of the loop over arms)
        kp1, kp2, kv1, kv2 = cfg[C_KP], cfg[C_KP + 1], cfg[C_KV], cfg[C_KV + 1]
        mn1, mn2, bn1, bn2 = cfg[C_MN], cfg[C_MN + 1], cfg[C_BN], cfg[C_BN + 1]
        tmax1, tmax2 = cfg[C_TMAX], cfg[C_TMAX + 1]
        h = cfg[C_DT] / int(cfg[C_RK4])
        use_dob = cfg[C_DOB] != 0.0
        fq1, fq2, fp1, fp2 = _packed(filt, 0, 0), _packed(filt, 0, 1), _packed(filt, 1, 0), _packed(filt, 1, 1)
        # feedback (eq. 14-15), command (eq. 17), observer (Fig. 2) and the first RK4 step of the plant
        # (eq. 1-2) with the torque held
        for i in range(hi - lo):
            e1 = sc[G_QD * ROW + i] - st[S_QM * ROW + i]
            e2 = sc[(G_QD + 1) * ROW + i] - st[(S_QM + 1) * ROW + i]
            de1 = sc[G_DQD * ROW + i] - st[S_DQM * ROW + i]
            de2 = sc[(G_DQD + 1) * ROW + i] - st[(S_DQM + 1) * ROW + i]
            fb1 = _feedback(kp1, kv1, mn1, bn1, e1, de1)
            fb2 = _feedback(kp2, kv2, mn2, bn2, e2, de2)
            tc1 = _command(sc[X_TFF * ROW + i], fb1)
            tc2 = _command(sc[(X_TFF + 1) * ROW + i], fb2)
            xq1, xq2, xq3, xq4 = st[S_XQ * ROW + i], st[(S_XQ + 1) * ROW + i], st[(S_XQ + 2) * ROW + i], st[(S_XQ + 3) * ROW + i]
            xp1, xp2, xp3, xp4 = st[S_XQP * ROW + i], st[(S_XQP + 1) * ROW + i], st[(S_XQP + 2) * ROW + i], st[(S_XQP + 3) * ROW + i]
            if use_dob:
                t1, dh1, sat1, xq1, xq2, xp1, xp2 = _dob_joint(fq1, fp1, xq1, xq2, xp1, xp2, tc1,
                                                               st[S_DQM * ROW + i], tmax1)
                t2, dh2, sat2, xq3, xq4, xp3, xp4 = _dob_joint(fq2, fp2, xq3, xq4, xp3, xp4, tc2,
                                                               st[(S_DQM + 1) * ROW + i], tmax2)
            else:
                dh1 = 0.0
                dh2 = 0.0
                t1 = min(max(tc1, -tmax1), tmax1)
                t2 = min(max(tc2, -tmax2), tmax2)
                sat1 = t1 != tc1
                sat2 = t2 != tc2
            # the observer's next state, committed by ``measure`` for every arm that ran this step
            sc[X_XQ * ROW + i], sc[(X_XQ + 1) * ROW + i], sc[(X_XQ + 2) * ROW + i], sc[(X_XQ + 3) * ROW + i] = xq1, xq2, xq3, xq4
            sc[(X_XQ + 4) * ROW + i], sc[(X_XQ + 5) * ROW + i], sc[(X_XQ + 6) * ROW + i], sc[(X_XQ + 7) * ROW + i] = xp1, xp2, xp3, xp4
            sc[X_RANSTEP * ROW + i] = sc[X_RUN * ROW + i]
            ta1 = t1 + sc[G_TE * ROW + i]
            ta2 = t2 + sc[(G_TE + 1) * ROW + i]
            q1, q2, dq1, dq2, a1, a2, _, _ = _rk4_of(_lane_params(p, i), st[S_Q * ROW + i], st[(S_Q + 1) * ROW + i],
                                                     st[S_SC * ROW + i], st[(S_SC + 1) * ROW + i], st[(S_SC + 2) * ROW + i],
                                                     st[(S_SC + 3) * ROW + i], st[S_DQ * ROW + i], st[(S_DQ + 1) * ROW + i],
                                                     ta1, ta2, h, coulomb)
            sc[X_Q * ROW + i], sc[(X_Q + 1) * ROW + i], sc[X_DQ * ROW + i], sc[(X_DQ + 1) * ROW + i] = q1, q2, dq1, dq2
            sc[X_ACC * ROW + i], sc[(X_ACC + 1) * ROW + i] = a1, a2
            sc[X_T * ROW + i], sc[(X_T + 1) * ROW + i] = t1, t2
            sc[X_TAPP * ROW + i], sc[(X_TAPP + 1) * ROW + i] = ta1, ta2
            sc[X_TFB * ROW + i], sc[(X_TFB + 1) * ROW + i] = fb1, fb2
            sc[X_DHAT * ROW + i], sc[(X_DHAT + 1) * ROW + i] = dh1, dh2
            sc[X_SAT * ROW + i] = 1.0 if (sat1 or sat2) else 0.0

    return _jit(_renamed(control, f"control{'_coulomb' if coulomb else ''}"))


def _make_gated(every: bool):
    """The passes that write only the arms that step (``measure``, ``account``; and ``measured_reward``,
    which writes every arm), for a block where every arm steps (``every=True``: plain stores) or not (a
    select per row). LLVM makes ``a[i] = x if ok else a[i]`` a masked store, which AMD's AVX2 cores run
    microcoded, ~10x slower than a store (docs/kernel_notes.md, "Portable speed", item 1); ``every``
    is a compile-time constant."""

    def measure(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status):
        """Pass 3 (written to vectorise): the measurement at t_k+1, committed with the new state."""
        use_est = cfg[C_EST] != 0.0
        fv1, fv2 = _packed(filt, 2, 0), _packed(filt, 2, 1)
        for i in range(hi - lo):
            ok = every or sc[X_OK * ROW + i] != 0.0
            q1, q2, dq1, dq2 = sc[X_Q * ROW + i], sc[(X_Q + 1) * ROW + i], sc[X_DQ * ROW + i], sc[(X_DQ + 1) * ROW + i]
            qm1 = q1 + sc[G_NZ * ROW + i]
            qm2 = q2 + sc[(G_NZ + 1) * ROW + i]
            xv1, xv2, xv3, xv4 = st[S_XV * ROW + i], st[(S_XV + 1) * ROW + i], st[(S_XV + 2) * ROW + i], st[(S_XV + 3) * ROW + i]
            if use_est:
                dqm1, xv1, xv2 = _ss_step(fv1, xv1, xv2, qm1)
                dqm2, xv3, xv4 = _ss_step(fv2, xv3, xv4, qm2)
            else:
                dqm1 = dq1
                dqm2 = dq2
            # commit the arms that stepped (the others keep their state)
            st[S_Q * ROW + i] = q1 if ok else st[S_Q * ROW + i]
            st[(S_Q + 1) * ROW + i] = q2 if ok else st[(S_Q + 1) * ROW + i]
            st[S_DQ * ROW + i] = dq1 if ok else st[S_DQ * ROW + i]
            st[(S_DQ + 1) * ROW + i] = dq2 if ok else st[(S_DQ + 1) * ROW + i]
            st[S_QM * ROW + i] = qm1 if ok else st[S_QM * ROW + i]
            st[(S_QM + 1) * ROW + i] = qm2 if ok else st[(S_QM + 1) * ROW + i]
            st[S_DQM * ROW + i] = dqm1 if ok else st[S_DQM * ROW + i]
            st[(S_DQM + 1) * ROW + i] = dqm2 if ok else st[(S_DQM + 1) * ROW + i]
            st[S_XV * ROW + i] = xv1 if ok else st[S_XV * ROW + i]
            st[(S_XV + 1) * ROW + i] = xv2 if ok else st[(S_XV + 1) * ROW + i]
            st[(S_XV + 2) * ROW + i] = xv3 if ok else st[(S_XV + 2) * ROW + i]
            st[(S_XV + 3) * ROW + i] = xv4 if ok else st[(S_XV + 3) * ROW + i]
            st[(S_SC + 0) * ROW + i] = sc[(X_SC + 0) * ROW + i] if ok else st[(S_SC + 0) * ROW + i]
            st[(S_SC + 1) * ROW + i] = sc[(X_SC + 1) * ROW + i] if ok else st[(S_SC + 1) * ROW + i]
            st[(S_SC + 2) * ROW + i] = sc[(X_SC + 2) * ROW + i] if ok else st[(S_SC + 2) * ROW + i]
            st[(S_SC + 3) * ROW + i] = sc[(X_SC + 3) * ROW + i] if ok else st[(S_SC + 3) * ROW + i]
            # the observer's state advances for every arm that ran (also one stopped by this step)
            ran = every or sc[X_RANSTEP * ROW + i] != 0.0
            st[(S_XQ + 0) * ROW + i] = sc[(X_XQ + 0) * ROW + i] if ran else st[(S_XQ + 0) * ROW + i]
            st[(S_XQ + 1) * ROW + i] = sc[(X_XQ + 1) * ROW + i] if ran else st[(S_XQ + 1) * ROW + i]
            st[(S_XQ + 2) * ROW + i] = sc[(X_XQ + 2) * ROW + i] if ran else st[(S_XQ + 2) * ROW + i]
            st[(S_XQ + 3) * ROW + i] = sc[(X_XQ + 3) * ROW + i] if ran else st[(S_XQ + 3) * ROW + i]
            st[(S_XQ + 4) * ROW + i] = sc[(X_XQ + 4) * ROW + i] if ran else st[(S_XQ + 4) * ROW + i]
            st[(S_XQ + 5) * ROW + i] = sc[(X_XQ + 5) * ROW + i] if ran else st[(S_XQ + 5) * ROW + i]
            st[(S_XQ + 6) * ROW + i] = sc[(X_XQ + 6) * ROW + i] if ran else st[(S_XQ + 6) * ROW + i]
            st[(S_XQ + 7) * ROW + i] = sc[(X_XQ + 7) * ROW + i] if ran else st[(S_XQ + 7) * ROW + i]

    def measured_reward(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status):
        """The squared error (m^2) of the measured angles' forward kinematics at t_k+1 (X_RSQ), for
        ``reward_source="measured"`` (a pass of its own: inside ``account``, LLVM would evaluate it
        for every batch, to vectorise the branch)."""
        for i in range(hi - lo):
            qm1 = sc[X_Q * ROW + i] + sc[G_NZ * ROW + i]  # as ``measure`` measures them
            qm2 = sc[(X_Q + 1) * ROW + i] + sc[(G_NZ + 1) * ROW + i]
            xm1, xm2 = _fk(_lane_params(p, i), qm1, qm2)
            em1 = xm1 - sc[G_XN * ROW + i]
            em2 = xm2 - sc[(G_XN + 1) * ROW + i]
            sc[X_RSQ * ROW + i] = em1 * em1 + em2 * em2

    def account(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status):
        """Pass 4 (written to vectorise): tracking errors at t_k+1, the trial's sums, the step's outputs."""
        use_meas = cfg[C_RSRC] != 0.0
        w_rew = 1.0 / (REWARD_SCALE_M * REWARD_SCALE_M)
        for i in range(hi - lo):
            ok = every or sc[X_OK * ROW + i] != 0.0
            # true Cartesian tracking error at t_k+1
            x1, x2 = sc[X_XT * ROW + i], sc[(X_XT + 1) * ROW + i]
            ex1 = x1 - sc[G_XN * ROW + i]
            ex2 = x2 - sc[(G_XN + 1) * ROW + i]
            ex_sq = ex1 * ex1 + ex2 * ex2
            ex_norm = math.sqrt(ex_sq)
            # the reward's error: the true tip's, or the measured angles' (reward_source; measured_reward)
            rew_sq = sc[X_RSQ * ROW + i] if use_meas else ex_sq
            eq1 = sc[G_QN * ROW + i] - sc[X_Q * ROW + i]
            eq2 = sc[(G_QN + 1) * ROW + i] - sc[(X_Q + 1) * ROW + i]
            t1, t2 = sc[X_T * ROW + i], sc[(X_T + 1) * ROW + i]
            sat = sc[X_SAT * ROW + i]
            st[S_K * ROW + i] = st[S_K * ROW + i] + 1.0 if ok else st[S_K * ROW + i]
            st[S_SEX2 * ROW + i] = st[S_SEX2 * ROW + i] + ex_sq if ok else st[S_SEX2 * ROW + i]
            st[S_SEX * ROW + i] = st[S_SEX * ROW + i] + ex_norm if ok else st[S_SEX * ROW + i]
            # (+ 0.0 on a non-negative number: the same bits, and a plain store instead of a masked one)
            st[S_MEX * ROW + i] = (ex_norm if (ok and ex_norm > st[S_MEX * ROW + i]) else st[S_MEX * ROW + i]) + 0.0
            st[S_SEQ2 * ROW + i] = st[S_SEQ2 * ROW + i] + eq1 * eq1 if ok else st[S_SEQ2 * ROW + i]
            st[(S_SEQ2 + 1) * ROW + i] = st[(S_SEQ2 + 1) * ROW + i] + eq2 * eq2 if ok else st[(S_SEQ2 + 1) * ROW + i]
            st[S_STAU2 * ROW + i] = st[S_STAU2 * ROW + i] + t1 * t1 if ok else st[S_STAU2 * ROW + i]
            st[(S_STAU2 + 1) * ROW + i] = st[(S_STAU2 + 1) * ROW + i] + t2 * t2 if ok else st[(S_STAU2 + 1) * ROW + i]
            st[S_N * ROW + i] = st[S_N * ROW + i] + 1.0 if ok else st[S_N * ROW + i]
            st[S_NSAT * ROW + i] = st[S_NSAT * ROW + i] + sat if ok else st[S_NSAT * ROW + i]
            sc[X_REW * ROW + i] = sc[X_REW * ROW + i] - rew_sq * w_rew if ok else sc[X_REW * ROW + i]
            sc[X_NSAT * ROW + i] = sc[X_NSAT * ROW + i] + sat if ok else sc[X_NSAT * ROW + i]
            sc[X_NDONE * ROW + i] = sc[X_NDONE * ROW + i] + 1.0 if ok else sc[X_NDONE * ROW + i]
            # quantities of this simulation step for info
            o[O_X * ROW + i] = x1 if ok else o[O_X * ROW + i]
            o[(O_X + 1) * ROW + i] = x2 if ok else o[(O_X + 1) * ROW + i]
            o[O_TFB * ROW + i] = sc[X_TFB * ROW + i] if ok else o[O_TFB * ROW + i]
            o[(O_TFB + 1) * ROW + i] = sc[(X_TFB + 1) * ROW + i] if ok else o[(O_TFB + 1) * ROW + i]
            o[O_TFF * ROW + i] = sc[X_TFF * ROW + i] if ok else o[O_TFF * ROW + i]
            o[(O_TFF + 1) * ROW + i] = sc[(X_TFF + 1) * ROW + i] if ok else o[(O_TFF + 1) * ROW + i]
            o[O_TAU * ROW + i] = t1 if ok else o[O_TAU * ROW + i]
            o[(O_TAU + 1) * ROW + i] = t2 if ok else o[(O_TAU + 1) * ROW + i]
            o[O_DHAT * ROW + i] = sc[X_DHAT * ROW + i] if ok else o[O_DHAT * ROW + i]
            o[(O_DHAT + 1) * ROW + i] = sc[(X_DHAT + 1) * ROW + i] if ok else o[(O_DHAT + 1) * ROW + i]
            o[O_TD * ROW + i] = sc[X_TD * ROW + i] if ok else o[O_TD * ROW + i]
            o[(O_TD + 1) * ROW + i] = sc[(X_TD + 1) * ROW + i] if ok else o[(O_TD + 1) * ROW + i]
            o[O_TEXT * ROW + i] = sc[G_TE * ROW + i] if ok else o[O_TEXT * ROW + i]
            o[(O_TEXT + 1) * ROW + i] = sc[(G_TE + 1) * ROW + i] if ok else o[(O_TEXT + 1) * ROW + i]

    tag = "_every" if every else "_some"
    return tuple(_jit(_renamed(f, f"{f.__name__}{tag}")) for f in (measure, measured_reward, account))


# measure and account for blocks where every arm steps, and where some do not
measure_every, _, account_every = _make_gated(True)
measure_some, measured_reward, account_some = _make_gated(False)  # (measured_reward writes every arm)


def check(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status):
    """Pass 2 (written to vectorise): the new state's tip, stop checks, status; the lumped disturbance."""
    n_last = float(ref.shape[0] - 1)  # an arm that reaches the trial's last sample stops there
    mn1, mn2, bn1, bn2 = cfg[C_MN], cfg[C_MN + 1], cfg[C_BN], cfg[C_BN + 1]
    max_err, max_vel = cfg[C_MAXERR], cfg[C_MAXVEL]
    for i in range(hi - lo):
        run = sc[X_RUN * ROW + i] != 0.0
        q1, q2, dq1, dq2 = sc[X_Q * ROW + i], sc[(X_Q + 1) * ROW + i], sc[X_DQ * ROW + i], sc[(X_DQ + 1) * ROW + i]
        # lumped disturbance of eq. (3)-(4) at t_k: tau_d = tau - Mn ddq - Bn dq
        sc[X_TD * ROW + i] = _lumped_disturbance(sc[X_T * ROW + i], sc[X_ACC * ROW + i], st[S_DQ * ROW + i], mn1, bn1)
        sc[(X_TD + 1) * ROW + i] = _lumped_disturbance(sc[(X_T + 1) * ROW + i], sc[(X_ACC + 1) * ROW + i],
                                                       st[(S_DQ + 1) * ROW + i], mn2, bn2)
        # a state whose tip position is not a number (angles beyond physics._sincos's range) is
        # non-finite too: its errors would poison the trial's sums
        s1, c1 = _sincos(q1)
        s2, c2 = _sincos(q2)
        xt1, xt2 = _fk_of(_lane_params(p, i), s1, c1, s2, c2)
        sc[X_SC * ROW + i], sc[(X_SC + 1) * ROW + i], sc[(X_SC + 2) * ROW + i], sc[(X_SC + 3) * ROW + i] = s1, c1, s2, c2
        finite = (math.isfinite(q1) and math.isfinite(q2) and math.isfinite(dq1) and math.isfinite(dq2)
                  and math.isfinite(xt1) and math.isfinite(xt2))
        bound = (abs(sc[G_QN * ROW + i] - q1) > max_err or abs(sc[(G_QN + 1) * ROW + i] - q2) > max_err
                 or abs(dq1) > max_vel or abs(dq2) > max_vel)
        ok = run and finite and not bound
        stat = sc[X_STAT * ROW + i]
        sc[X_STAT * ROW + i] = (float(STATUS_NONFINITE) if (run and not finite)
                                else (float(STATUS_BOUND) if (run and finite and bound) else stat))
        sc[X_RUN * ROW + i] = 1.0 if (ok and st[S_K * ROW + i] + 1.0 < n_last) else 0.0
        sc[X_OK * ROW + i] = 1.0 if ok else 0.0
        sc[X_XT * ROW + i], sc[(X_XT + 1) * ROW + i] = xt1, xt2

def record_rows(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status):
    """The record rows of the arms that stepped."""
    # -- the record (per-sample rows of the arms that stepped; single envs and tests)
    for b in range(lo, hi):
        i = b - lo
        if sc[X_OK * ROW + i] == 0.0:
            continue
        kn = int(st[S_K * ROW + i])
        pa = _lane_params(p, i)
        q1, q2, dq1, dq2 = st[S_Q * ROW + i], st[(S_Q + 1) * ROW + i], st[S_DQ * ROW + i], st[(S_DQ + 1) * ROW + i]
        j11, j12, j21, j22 = _jac(pa, q1, q2)
        r = rec[b, kn]
        r[R_EX], r[R_EX + 1] = o[O_X * ROW + i] - ref[kn, REF_X], o[(O_X + 1) * ROW + i] - ref[kn, REF_X + 1]
        r[R_DEX] = j11 * dq1 + j12 * dq2 - ref[kn, REF_DX]
        r[R_DEX + 1] = j21 * dq1 + j22 * dq2 - ref[kn, REF_DX + 1]
        r[R_EQ], r[R_EQ + 1] = ref[kn, REF_Q] - q1, ref[kn, REF_Q + 1] - q2
        r[R_TAU], r[R_TAU + 1] = o[O_TAU * ROW + i], o[(O_TAU + 1) * ROW + i]
        r[R_TFF], r[R_TFF + 1] = tau_ff[b, 0], tau_ff[b, 1]
        r[R_TFB], r[R_TFB + 1] = o[O_TFB * ROW + i], o[(O_TFB + 1) * ROW + i]
        r[R_DHAT], r[R_DHAT + 1] = o[O_DHAT * ROW + i], o[(O_DHAT + 1) * ROW + i]
        r[R_TD], r[R_TD + 1] = o[O_TD * ROW + i], o[(O_TD + 1) * ROW + i]
        r[R_Q], r[R_Q + 1] = q1, q2
        r[R_DQ], r[R_DQ + 1] = dq1, dq2
        r[R_TSAT] = sc[X_SAT * ROW + i]



check = _jit(check)
record_rows = _jit(record_rows)


def _none_stopped(lo, hi, status):
    """Whether no arm ``lo..hi-1`` has a non-zero status (all of a block's arms run this call)."""
    n_stopped = 0
    for b in range(lo, hi):
        n_stopped += 1 if status[b] != 0 else 0
    return n_stopped == 0


def begin_every(lo, hi, st, o, tau_ff, ref, cfg, sc):
    """``begin`` for a block whose arms all run a call of one or more steps (written to vectorise:
    the feed-forward copied into the block, clipped there with selects and plain stores, and copied
    back; the same numbers as ``begin``'s general path)."""
    n_ref = ref.shape[0] - 1
    lim1, lim2 = cfg[C_AMAX], cfg[C_AMAX + 1]
    for i in range(hi - lo):  # (B, 2) rows in, scalar
        sc[X_TFF * ROW + i], sc[(X_TFF + 1) * ROW + i] = tau_ff[lo + i, 0], tau_ff[lo + i, 1]
    for i in range(hi - lo):  # block rows only: vectorises
        sc[X_RUN0 * ROW + i] = 1.0
        sc[X_RUN * ROW + i] = 1.0 if st[S_K * ROW + i] < n_ref else 0.0
        sc[X_STAT * ROW + i] = 0.0
        sc[X_REW * ROW + i] = 0.0
        sc[X_NDONE * ROW + i] = 0.0
        sc[X_NSAT * ROW + i] = 0.0
        v1, v2 = sc[X_TFF * ROW + i], sc[(X_TFF + 1) * ROW + i]
        hi1, lo1, hi2, lo2 = v1 > lim1, v1 < -lim1, v2 > lim2, v2 < -lim2
        sc[X_TFF * ROW + i] = lim1 if hi1 else (-lim1 if lo1 else v1)
        sc[(X_TFF + 1) * ROW + i] = lim2 if hi2 else (-lim2 if lo2 else v2)
        o[O_FFSAT * ROW + i] = 1.0 if (hi1 or lo1) else 0.0
        o[(O_FFSAT + 1) * ROW + i] = 1.0 if (hi2 or lo2) else 0.0
        st[S_FFSAT * ROW + i] = st[S_FFSAT * ROW + i] + (1.0 if (hi1 or lo1 or hi2 or lo2) else 0.0)
    for i in range(hi - lo):  # the clipped feed-forward back, scalar
        tau_ff[lo + i, 0], tau_ff[lo + i, 1] = sc[X_TFF * ROW + i], sc[(X_TFF + 1) * ROW + i]


def _finish_every_ok(lo, hi, st, sc):
    """Whether ``finish_every`` applies: every arm ran this call and did a step, and all are at the
    same sample."""
    k0 = st[S_K * ROW]
    n_other = 0
    for i in range(hi - lo):
        n_other += 0 if (sc[X_RUN0 * ROW + i] != 0.0 and sc[X_NDONE * ROW + i] > 0.0
                         and st[S_K * ROW + i] == k0) else 1
    return n_other == 0


def finish_every(lo, hi, st, o, ref, obs, status, sc):
    """``finish`` for a block whose arms all ran and stepped this call and are at one sample (written
    to vectorise; the same numbers as ``finish``'s general path)."""
    k = int(st[S_K * ROW])
    qd1, qd2, dqd1, dqd2 = ref[k, REF_Q], ref[k, REF_Q + 1], ref[k, REF_DQ], ref[k, REF_DQ + 1]
    xd1, xd2, sn, cs = ref[k, REF_X], ref[k, REF_X + 1], ref[k, REF_SIN], ref[k, REF_COS]
    for i in range(hi - lo):
        q1, q2, dq1, dq2 = st[S_Q * ROW + i], st[(S_Q + 1) * ROW + i], st[S_DQ * ROW + i], st[(S_DQ + 1) * ROW + i]
        qm1, qm2, dqm1, dqm2 = st[S_QM * ROW + i], st[(S_QM + 1) * ROW + i], st[S_DQM * ROW + i], st[(S_DQM + 1) * ROW + i]
        e1, e2, de1, de2 = qd1 - qm1, qd2 - qm2, dqd1 - dqm1, dqd2 - dqm2
        o[O_Q * ROW + i], o[(O_Q + 1) * ROW + i], o[O_DQ * ROW + i], o[(O_DQ + 1) * ROW + i] = q1, q2, dq1, dq2
        o[O_QM * ROW + i], o[(O_QM + 1) * ROW + i], o[O_DQM * ROW + i], o[(O_DQM + 1) * ROW + i] = qm1, qm2, dqm1, dqm2
        o[O_QD * ROW + i], o[(O_QD + 1) * ROW + i], o[O_DQD * ROW + i], o[(O_DQD + 1) * ROW + i] = qd1, qd2, dqd1, dqd2
        o[O_XD * ROW + i], o[(O_XD + 1) * ROW + i] = xd1, xd2
        o[O_E * ROW + i], o[(O_E + 1) * ROW + i], o[O_DE * ROW + i], o[(O_DE + 1) * ROW + i] = e1, e2, de1, de2
        o[O_R * ROW + i], o[(O_R + 1) * ROW + i] = _filtered_error(e1, de1), _filtered_error(e2, de2)
        n_done = sc[X_NDONE * ROW + i]
        o[O_REW * ROW + i] = sc[X_REW * ROW + i] / n_done
        o[O_NSUB * ROW + i] = n_done
        o[O_TSAT * ROW + i] = sc[X_NSAT * ROW + i]
        o[O_SIN * ROW + i], o[O_COS * ROW + i] = sn, cs
    for i in range(hi - lo):  # the status and the batch-first observation (scalar stores)
        b = lo + i
        status[b] = int(sc[X_STAT * ROW + i])
        obs[b, 0], obs[b, 1] = o[O_E * ROW + i], o[(O_E + 1) * ROW + i]
        obs[b, 2], obs[b, 3] = o[O_DE * ROW + i], o[(O_DE + 1) * ROW + i]
        obs[b, 4], obs[b, 5] = o[O_QM * ROW + i], o[(O_QM + 1) * ROW + i]
        obs[b, 6], obs[b, 7] = o[O_DQM * ROW + i], o[(O_DQM + 1) * ROW + i]
        obs[b, 8], obs[b, 9] = qd1, qd2
        obs[b, 10], obs[b, 11] = dqd1, dqd2
        obs[b, 12], obs[b, 13] = sn, cs


_none_stopped = _jit(_none_stopped)
begin_every = _jit(begin_every)
_finish_every_ok = _jit(_finish_every_ok)
finish_every = _jit(finish_every)


def _make_kernels(coulomb: bool):
    """The step kernel's passes over one block of arms, for batches with (``coulomb=True``) or
    without Coulomb/Stribeck friction (a compile-time constant: without it the friction's
    ``exp``/``tanh`` library calls are compiled out of the loops over arms)."""

    def begin(c, lo, hi, state, tau_ff, ref, cfg, n_sub, out, status, sc):
        """Per call: which arms run (an arm at the trial's last sample is not stepped: there is no
        reference beyond it), the feed-forward clip to ``+-cfg[C_AMAX]`` (flags in ``out``)."""
        st, o = state[c], out[c]
        if n_sub > 0 and _none_stopped(lo, hi, status):
            begin_every(lo, hi, st, o, tau_ff, ref, cfg, sc)
            return
        n_ref = ref.shape[0] - 1
        for b in range(lo, hi):
            i = b - lo
            sc[X_RUN0 * ROW + i] = 1.0 if status[b] == 0 else 0.0
            sc[X_RUN * ROW + i] = 1.0 if (status[b] == 0 and st[S_K * ROW + i] < n_ref) else 0.0
            sc[X_STAT * ROW + i] = float(status[b])
            sc[X_REW * ROW + i] = 0.0
            sc[X_NDONE * ROW + i] = 0.0
            sc[X_NSAT * ROW + i] = 0.0
            if status[b] != 0:
                continue
            o[O_FFSAT * ROW + i] = 0.0
            o[(O_FFSAT + 1) * ROW + i] = 0.0
            if n_sub > 0:
                for j in range(2):
                    lim = cfg[C_AMAX + j]
                    if tau_ff[b, j] > lim:
                        tau_ff[b, j] = lim
                        o[(O_FFSAT + j) * ROW + i] = 1.0
                    elif tau_ff[b, j] < -lim:
                        tau_ff[b, j] = -lim
                        o[(O_FFSAT + j) * ROW + i] = 1.0
                if o[O_FFSAT * ROW + i] != 0.0 or o[(O_FFSAT + 1) * ROW + i] != 0.0:
                    st[S_FFSAT * ROW + i] += 1.0
            sc[X_TFF * ROW + i] = tau_ff[b, 0]
            sc[(X_TFF + 1) * ROW + i] = tau_ff[b, 1]

    def integrate(n, p, sc, h):
        """The further RK4 steps of this simulation step (``rk4_substeps > 1``), on rows X_Q, X_DQ."""
        for i in range(n):
            q1, q2, dq1, dq2, _, _, _, _ = _rk4(_lane_params(p, i), sc[X_Q * ROW + i], sc[(X_Q + 1) * ROW + i], sc[X_DQ * ROW + i],
                                                sc[(X_DQ + 1) * ROW + i], sc[X_TAPP * ROW + i], sc[(X_TAPP + 1) * ROW + i], h, coulomb)
            sc[X_Q * ROW + i], sc[(X_Q + 1) * ROW + i], sc[X_DQ * ROW + i], sc[(X_DQ + 1) * ROW + i] = q1, q2, dq1, dq2

    def substep(c, lo, hi, pv, state, tau_ff, ref, dist, filt, cfg, out, rec, record, status, sc):
        """One simulation step ``k -> k+1`` of the running arms ``lo..hi-1`` (module docstring)."""
        st, o, p = state[c], out[c], pv[c if pv.shape[0] > 1 else 0]
        n_ref = ref.shape[0] - 1
        d_per_env = 1 if dist.shape[0] > 1 else 0
        d_per_step = 1 if dist.shape[1] > 1 else 0
        # -- gather: reference and disturbance samples (one row per arm; a broadcast fill when
        #    every arm of the chunk is at the same sample, the usual case)
        k0 = st[S_K * ROW]
        n_other_k = 0
        for i in range(hi - lo):
            n_other_k += 1 if st[S_K * ROW + i] != k0 else 0
        if n_other_k == 0 and d_per_env == 0:
            k = min(int(k0), n_ref)
            kn = min(k + 1, n_ref)
            dk, dkn = k * d_per_step, kn * d_per_step
            for j in range(2):
                v_qd, v_dqd, v_qn, v_xn = ref[k, REF_Q + j], ref[k, REF_DQ + j], ref[kn, REF_Q + j], ref[kn, REF_X + j]
                v_te, v_nz = dist[0, dk, D_TEXT + j], dist[0, dkn, D_NOISE + j]
                for i in range(hi - lo):
                    sc[(G_QD + j) * ROW + i] = v_qd
                    sc[(G_DQD + j) * ROW + i] = v_dqd
                    sc[(G_QN + j) * ROW + i] = v_qn
                    sc[(G_XN + j) * ROW + i] = v_xn
                    sc[(G_TE + j) * ROW + i] = v_te
                    sc[(G_NZ + j) * ROW + i] = v_nz
        else:
            for b in range(lo, hi):
                i = b - lo
                k = min(int(st[S_K * ROW + i]), n_ref)
                kn = min(k + 1, n_ref)
                db, dk, dkn = b * d_per_env, k * d_per_step, kn * d_per_step
                for j in range(2):
                    sc[(G_QD + j) * ROW + i] = ref[k, REF_Q + j]
                    sc[(G_DQD + j) * ROW + i] = ref[k, REF_DQ + j]
                    sc[(G_QN + j) * ROW + i] = ref[kn, REF_Q + j]
                    sc[(G_XN + j) * ROW + i] = ref[kn, REF_X + j]
                    sc[(G_TE + j) * ROW + i] = dist[db, dk, D_TEXT + j]
                    sc[(G_NZ + j) * ROW + i] = dist[db, dkn, D_NOISE + j]
        n, n_rk4 = hi - lo, int(cfg[C_RK4])
        control(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status)
        for _ in range(n_rk4 - 1):
            integrate(n, p, sc, cfg[C_DT] / n_rk4)
        check(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status)
        n_ok = 0.0
        for i in range(n):
            n_ok += sc[X_OK * ROW + i]
        if cfg[C_RSRC] != 0.0:
            measured_reward(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status)
        if n_ok == n:
            measure_every(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status)
            account_every(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status)
        else:
            measure_some(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status)
            account_some(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status)
        if record:
            record_rows(lo, hi, st, o, p, sc, tau_ff, ref, filt, cfg, rec, status)

    def finish(c, lo, hi, pv, state, ref, out, obs, status, sc):
        """Per call: the status, the state-derived outputs and the observation of every arm that ran."""
        st, o, p = state[c], out[c], pv[c if pv.shape[0] > 1 else 0]
        if _finish_every_ok(lo, hi, st, sc):
            finish_every(lo, hi, st, o, ref, obs, status, sc)
            return
        for b in range(lo, hi):
            i = b - lo
            if sc[X_RUN0 * ROW + i] == 0.0:
                continue
            status[b] = int(sc[X_STAT * ROW + i])
            k = int(st[S_K * ROW + i])
            for j in range(2):
                o[(O_Q + j) * ROW + i] = st[(S_Q + j) * ROW + i]
                o[(O_DQ + j) * ROW + i] = st[(S_DQ + j) * ROW + i]
                o[(O_QM + j) * ROW + i] = st[(S_QM + j) * ROW + i]
                o[(O_DQM + j) * ROW + i] = st[(S_DQM + j) * ROW + i]
                o[(O_QD + j) * ROW + i] = ref[k, REF_Q + j]
                o[(O_DQD + j) * ROW + i] = ref[k, REF_DQ + j]
                o[(O_XD + j) * ROW + i] = ref[k, REF_X + j]
                o[(O_E + j) * ROW + i] = ref[k, REF_Q + j] - st[(S_QM + j) * ROW + i]
                o[(O_DE + j) * ROW + i] = ref[k, REF_DQ + j] - st[(S_DQM + j) * ROW + i]
                o[(O_R + j) * ROW + i] = _filtered_error(o[(O_E + j) * ROW + i], o[(O_DE + j) * ROW + i])
            n_done = sc[X_NDONE * ROW + i]
            if n_done == 0.0:
                x1, x2 = _fk(_lane_params(p, i), st[S_Q * ROW + i], st[(S_Q + 1) * ROW + i])
                o[O_X * ROW + i], o[(O_X + 1) * ROW + i] = x1, x2
            o[O_REW * ROW + i] = sc[X_REW * ROW + i] / n_done if n_done > 0.0 else 0.0
            o[O_NSUB * ROW + i] = n_done
            o[O_TSAT * ROW + i] = sc[X_NSAT * ROW + i]
            o[O_SIN * ROW + i] = ref[k, REF_SIN]
            o[O_COS * ROW + i] = ref[k, REF_COS]
            for j in range(2):
                obs[b, 0 + j] = o[(O_E + j) * ROW + i]
                obs[b, 2 + j] = o[(O_DE + j) * ROW + i]
                obs[b, 4 + j] = o[(O_QM + j) * ROW + i]
                obs[b, 6 + j] = o[(O_DQM + j) * ROW + i]
                obs[b, 8 + j] = o[(O_QD + j) * ROW + i]
                obs[b, 10 + j] = o[(O_DQD + j) * ROW + i]
            obs[b, 12] = o[O_SIN * ROW + i]
            obs[b, 13] = o[O_COS * ROW + i]

    # each pass its own compiled function: a loop over arms whose values do not outlive it
    # (numba would otherwise carry them out of the loop, which stops it from vectorising)
    tag = "_coulomb" if coulomb else ""
    integrate = _jit(_renamed(integrate, f"integrate{tag}"))
    control = _make_control(coulomb)
    inner = {"integrate": integrate}
    INNER_PASSES[coulomb] = {"control": control, **inner, "check": check,
                             "measure_every": measure_every, "measure_some": measure_some, "measured_reward": measured_reward,
                             "account_every": account_every, "account_some": account_some, "record_rows": record_rows}
    return begin, substep, finish


def vector_outputs(state, out, status, skip, any_skip, autoreset, n_steps, penalty):
    """A vector env step's per-arm outputs in one pass over the blocks (not a NumPy pass per quantity;
    docs/kernel_notes.md, "Portable speed, second round"): ``reward`` (the step's, minus ``penalty`` for
    an arm that diverged), ``terminated`` (diverged), ``truncated`` (trial complete), ``ff_sat (B,
    2)``, the sample index, ``diverged`` (terminated and not skipped) and whether any arm ended;
    ``skip`` arms (reset by this call or frozen) get reward 0 and, with ``autoreset``, neither flag."""
    nb = status.shape[0]
    reward = np.empty(nb)
    terminated = np.empty(nb, np.bool_)
    truncated = np.empty(nb, np.bool_)
    ff_sat = np.empty((nb, 2), np.bool_)
    step = np.empty(nb, np.int64)
    diverged = np.empty(nb, np.bool_)
    n_ended = 0
    for b in range(nb):
        c, i = b // LANES, b % LANES
        s = status[b]
        div = s == STATUS_NONFINITE or s == STATUS_BOUND
        k = state[c, S_K * ROW + i]
        trunc = k >= n_steps and not div
        r = out[c, O_REW * ROW + i]
        sk = any_skip and skip[b]
        if div and not sk:
            r -= penalty
        if sk:
            r = 0.0
            if autoreset:
                div = False
                trunc = False
        reward[b], terminated[b], truncated[b] = r, div, trunc
        ff_sat[b, 0] = out[c, O_FFSAT * ROW + i] != 0.0
        ff_sat[b, 1] = out[c, (O_FFSAT + 1) * ROW + i] != 0.0
        step[b] = int(k)
        diverged[b] = div and not sk
        n_ended += 1 if ((div or trunc) and not sk) else 0
    return reward, terminated, truncated, ff_sat, step, diverged, n_ended > 0


vector_outputs = _jit(vector_outputs)


#: Chunks of consecutive blocks per thread of numba's pool: each chunk has one block's scratch
#: rows (not one per block: at 16384 arms that was 5.9 MB of the last-level cache), and several per
#: thread let TBB balance the work beside a busy process.
CHUNKS_PER_THREAD = 4


def scratch_chunks(n_blocks: int) -> int:
    """How many scratch slots a batch of ``n_blocks`` blocks gets (see :data:`CHUNKS_PER_THREAD`)."""
    return max(1, min(n_blocks, CHUNKS_PER_THREAD * numba.config.NUMBA_NUM_THREADS))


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
# The kernels: the step API's (some simulation steps of every arm) and the fused trial (the agent's
# per-step work inside the compiled loop, no per-step Python); each serial and threaded, each with
# and without Coulomb friction. One source for all: the passes of :func:`_make_kernels`.
# ---------------------------------------------------------------------------------------------
def _make_step(begin, substep, finish):
    def run_substeps(pv, state, tau_ff, ref, dist, filt, cfg, n_sub, out, obs, rec, record, status, scratch):
        """Advance every running arm by ``n_sub`` simulation steps with feed-forward ``tau_ff``.

        ``tau_ff (B, 2)`` (N m) is clipped in place to ``+-cfg[C_AMAX]``; clipped joints are
        flagged in ``out[O_FFSAT]`` and counted in ``state[S_FFSAT]``. ``obs (B, NOBS)`` receives
        the observations after the step.

        Shapes (blocks of :data:`LANES` arms, arm index last, except the Gymnasium-facing
        ``tau_ff`` and ``obs``; ``C = ceil(B / LANES)``; row ``j`` of a block at ``j * ROW``):
        ``pv (C, P * ROW)`` parameters (or ``(1, P * ROW)``: one block every block shares),
        ``state (C, NS * ROW)``, ``out (C, NO * ROW)``, ``ref (N+1, NREF)``,
        ``dist (Bd, Nd, ND)`` with ``Bd`` in {1, B} and ``Nd`` in {1, N+1} (broadcast), ``filt
        (3, 2, 9)`` packed filters (Q, Q Pn^-1, velocity estimator), ``cfg (NC,)``, ``rec (B, N+1,
        NR)`` (written only if ``record``), ``status (B,)``, ``scratch (K, NSCRATCH * ROW)`` working
        rows for ``K`` chunks of consecutive blocks (:func:`scratch_chunks`; allocated once by the
        caller: per-call allocation made the step time erratic; docs/kernel_notes.md, "Scratch rows"). Arms with a non-zero ``status`` are
        skipped; an arm whose next state would be non-finite or beyond the bounds is not advanced
        and gets ``status`` 1 (non-finite) or 2 (bound).
        """
        nb, n_blocks, n_chunks = tau_ff.shape[0], state.shape[0], scratch.shape[0]
        for t in prange(n_chunks):  # a chunk of consecutive blocks per task, one scratch slot each
            sc = scratch[t]
            for c in range(t * n_blocks // n_chunks, (t + 1) * n_blocks // n_chunks):
                lo = c * LANES
                hi = min(lo + LANES, nb)
                begin(c, lo, hi, state, tau_ff, ref, cfg, n_sub, out, status, sc)
                for _ in range(n_sub):
                    substep(c, lo, hi, pv, state, tau_ff, ref, dist, filt, cfg, out, rec, record, status, sc)
                finish(c, lo, hi, pv, state, ref, out, obs, status, sc)

    return run_substeps


def _make_fused(begin, substep, finish):
    def fused(pv, state, table, gain, literal, ref, dist, filt, cfg, fs, out, obs, rec, record, status,
              log, do_log, scratch):
        """A whole trial: per agent step ``i`` and arm ``b``, from the observation ``obs`` of
        sample ``i`` (the env's layout: ``e`` at 0:2, ``de`` at 2:4), optionally log ``e``, ``de``
        (``log (B, n+1, 4)``, row ``i``), then the feed-forward ``tau_ff = table[b, i]``, or, with
        ``literal``, the learning law eq. (16) applied as ``r`` is measured, ``table[b, i] =
        table[b, i] + gain[b] * r`` with ``r = e + de`` (eq. 15), written back into the table (the
        learner's memory); then ``fs`` simulation steps. The arithmetic is the step API's, operation
        for operation, so results are bit-identical. The observation after the last step is logged
        in row ``n``. Each chunk of arms plays the whole trial on one thread.
        """
        nb = table.shape[0]
        n = table.shape[1]
        tau = np.zeros((nb, 2))
        n_blocks, n_chunks = state.shape[0], scratch.shape[0]
        for t in prange(n_chunks):  # a chunk of consecutive blocks per task, each block's whole trial in turn
            sc = scratch[t]
            for c in range(t * n_blocks // n_chunks, (t + 1) * n_blocks // n_chunks):
                lo = c * LANES
                hi = min(lo + LANES, nb)
                for i in range(n):
                    for b in range(lo, hi):
                        e1, e2, de1, de2 = obs[b, 0], obs[b, 1], obs[b, 2], obs[b, 3]
                        if do_log:
                            log[b, i, 0], log[b, i, 1], log[b, i, 2], log[b, i, 3] = e1, e2, de1, de2
                        if literal:
                            table[b, i, 0] = table[b, i, 0] + gain[b, 0] * _filtered_error(e1, de1)
                            table[b, i, 1] = table[b, i, 1] + gain[b, 1] * _filtered_error(e2, de2)
                        tau[b, 0] = table[b, i, 0]
                        tau[b, 1] = table[b, i, 1]
                    begin(c, lo, hi, state, tau, ref, cfg, fs, out, status, sc)
                    for _ in range(fs):
                        substep(c, lo, hi, pv, state, tau, ref, dist, filt, cfg, out, rec, record, status, sc)
                    finish(c, lo, hi, pv, state, ref, out, obs, status, sc)
                if do_log:
                    for b in range(lo, hi):
                        log[b, n, 0], log[b, n, 1], log[b, n, 2], log[b, n, 3] = obs[b, 0], obs[b, 1], obs[b, 2], obs[b, 3]

    return fused


#: The compiled passes (begin, substep, finish) without and with Coulomb friction, shared by the
#: serial and the threaded kernels.
_PASSES = {coulomb: tuple(_jit(_renamed(f, f"{f.__name__}{'_coulomb' if coulomb else ''}"))
                          for f in _make_kernels(coulomb)) for coulomb in (False, True)}


class Kernels:
    """The compiled kernels of one threading mode (``serial`` or ``threaded``).

    ``step`` / ``fused`` are the step API's and the fused trial's kernels for batches without
    Coulomb/Stribeck friction (no library calls in the loops over arms), ``step_coulomb`` / ``fused_coulomb`` those for batches
    with it (the friction's ``exp``/``tanh`` are library calls, so that loop runs one arm at a time;
    for arms without Coulomb friction both give the same numbers).
    """

    step: Callable[..., None]
    fused: Callable[..., None]
    step_coulomb: Callable[..., None]
    fused_coulomb: Callable[..., None]

    def __init__(self, mode: str) -> None:
        self.__name__ = f"run_substeps_{mode}"
        def jit(fn):
            return _jit(fn, parallel=mode == "threaded")

        p, pc = _PASSES[False], _PASSES[True]
        self.step = jit(_renamed(_make_step(*p), f"run_substeps_{mode}"))
        self.fused = jit(_renamed(_make_fused(*p), f"fused_trial_{mode}"))
        self.step_coulomb = jit(_renamed(_make_step(*pc), f"run_substeps_{mode}_coulomb"))
        self.fused_coulomb = jit(_renamed(_make_fused(*pc), f"fused_trial_{mode}_coulomb"))

    def __repr__(self) -> str:
        return f"<dolc_gym.loop.Kernels {self.__name__}>"

    # compiled code is shared, never copied: copies and pickles refer to the module's instances
    def __deepcopy__(self, memo: dict) -> "Kernels":
        return self

    def __copy__(self) -> "Kernels":
        return self

    def __reduce__(self) -> str:
        return "run_substeps" if self.__name__.endswith("serial") else "run_substeps_parallel"


run_substeps = Kernels("serial")
run_substeps_parallel = Kernels("threaded")

"""Validated settings and the batched closed-loop simulator shared by the single and vector envs.

:class:`SimSettings` holds every choice of an environment (task, arm, observer, gains, scenario,
rates, limits) and validates it once. :class:`BatchSim` is the thin state of ``B`` arms around the
compiled kernels :class:`dolc_gym.loop.Kernels`: the single environment is a batch of one, the
vector environment a batch of ``num_envs`` — one physics, one loop.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence, TypeVar, overload

import numpy as np

from . import loop as L
from ._checks import (
    NON_NEGATIVE,
    POSITIVE,
    POSITIVE_OR_INF,
    SettingTypeError,
    boolean,
    check_choice,
    integer,
    real,
    real_pair,
)
from .control import DOBConfig, FeedbackGains, design_dob, dirty_derivative_tf, discretise
from .metrics import metrics_from_sums, trial_metrics
from .physics import ArmParams, _fk, _holding_terms, _sincos
from .protocol import PROTOCOLS, REWARD_SOURCES
from .scenarios import Realisation, ReferenceShift, Scenario, TrialContext, make_scenario
from .task import TASKS, CircleTask, Task, make_task

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["SimSettings", "BatchSim", "RESET_MODES", "OBS_SLICES", "OBS_DIM", "BENCHMARK_LIMITS", "PAPER_LITERAL_LIMITS",
           "INFO_PAIRS", "INFO_NAMES"]

RESET_MODES = ("identical", "continuous")

#: Named slices of the observation vector.
OBS_SLICES = {
    "e": slice(0, 2),
    "de": slice(2, 4),
    "q": slice(4, 6),
    "dq": slice(6, 8),
    "q_d": slice(8, 10),
    "dq_d": slice(10, 12),
    "phase": slice(12, 14),
}
OBS_DIM = L.NOBS
#: Per-step info entries (name, offset in the kernel's out row), each a per-joint pair.
INFO_PAIRS = (
    ("q", L.O_Q), ("dq", L.O_DQ), ("q_meas", L.O_QM), ("dq_meas", L.O_DQM), ("q_d", L.O_QD),
    ("dq_d", L.O_DQD), ("e", L.O_E), ("de", L.O_DE), ("r", L.O_R), ("x", L.O_X), ("x_d", L.O_XD),
    ("tau_fb", L.O_TFB), ("tau_ff", L.O_TFF), ("tau", L.O_TAU), ("d_hat", L.O_DHAT), ("tau_d", L.O_TD),
    ("tau_ext", L.O_TEXT),
)
#: The environment's default safety limits: a +-100 N m feed-forward clip, and the trial stops at a
#: joint error beyond 1 rad or a joint speed beyond 50 rad/s. They are settings, not part of the
#: paper's method; every result records whether they engaged (``ff_saturated_steps``, ``diverged``).
BENCHMARK_LIMITS: dict[str, float] = {"action_limit_nm": 100.0, "max_joint_error_rad": 1.0,
                                      "max_joint_velocity_rad_s": 50.0}
#: The paper's setting: no actuator or feed-forward limit and no stop other than a non-finite state.
PAPER_LITERAL_LIMITS: dict[str, None] = {"action_limit_nm": None, "max_joint_error_rad": None,
                                         "max_joint_velocity_rad_s": None}
# what action_limit_nm / torque_limit_nm accept (``real_pair`` with POSITIVE_OR_INF; None: no bound)
_LIMIT_ACCEPTS = "None or positive (inf: no bound), in N m"
#: Names of the per-joint info entries in the order of an info row (offsets 0, 2, 4, ...).
INFO_NAMES = tuple(name for name, _ in sorted(INFO_PAIRS, key=lambda p: p[1]))
assert sorted(i for _, i in INFO_PAIRS) == list(range(0, 2 * len(INFO_PAIRS), 2))
#: Batch size from which the kernel may run threaded by default (``BatchSim(threads=None)``).
PARALLEL_MIN_BATCH = 64
#: With ``threads=None``, the arm-steps of one kernel call from which it runs threaded: below, waking
#: the threads costs more than they save (a 64-arm block is one thread's work; ~200 ns per arm-step).
THREADED_MIN_ARM_STEPS = 4096


class FreeCpus:
    """CPUs of this process's affinity that other processes left free over the last ~0.5 s, from
    ``/proc/stat`` (Linux; elsewhere every usable CPU), refreshed at most every ``every_s`` seconds.

    The threaded kernel beside a busy process waits for its preempted threads at every call (4.4x
    slower than one thread, issue 23); with ``threads=None`` it runs only when 2 or more are free."""

    def __init__(self, every_s: float = 0.5) -> None:
        from .results.provenance import usable_cpus

        self.every_s, self.usable = every_s, usable_cpus()
        self._t, self._busy, self._own = time.perf_counter(), *self._read()
        self.free = self.usable

    @staticmethod
    def _read() -> tuple[float, float]:
        """CPU seconds all cores spent busy since boot, and this process since it started (NaN if unknown)."""
        try:
            with open("/proc/stat") as f:
                v = [int(x) for x in f.readline().split()[1:8]]
            with open("/proc/self/stat") as f:
                own = f.read().rsplit(")", 1)[1].split()
        except (OSError, ValueError, IndexError):
            return math.nan, math.nan
        tick = float(os.sysconf("SC_CLK_TCK"))
        return (v[0] + v[1] + v[2] + v[5] + v[6]) / tick, (int(own[11]) + int(own[12])) / tick

    def count(self) -> int:
        """The free CPUs (at least 1)."""
        now = time.perf_counter()
        if now - self._t >= self.every_s:
            busy, own = self._read()
            other = (busy - self._busy - (own - self._own)) / (now - self._t)
            if math.isfinite(other):
                self.free = max(1, min(self.usable, self.usable - int(round(max(other, 0.0)))))
            self._t, self._busy, self._own = now, busy, own
        return self.free


_FREE_CPUS: FreeCpus | None = None


def free_cpus() -> int:
    """:meth:`FreeCpus.count` of the process's one meter."""
    global _FREE_CPUS
    if _FREE_CPUS is None:
        _FREE_CPUS = FreeCpus()
    return _FREE_CPUS.count()
# rows of the parameter vector (ArmParams.to_vector) holding the Coulomb/Stribeck friction levels
_COULOMB_ROWS = slice(11, 15)


def aligned_zeros(shape: tuple[int, ...], align_bytes: int = 64) -> np.ndarray:
    """A C-contiguous float64 array of zeros whose data starts on an ``align_bytes`` boundary
    (default 64 bytes, one cache line: the kernel's SIMD accesses of 8 doubles then span whole
    lines; NumPy itself aligns to 16 bytes)."""
    n = int(np.prod(shape))
    buf = np.zeros(n + align_bytes // 8)
    start = (-buf.ctypes.data % align_bytes) // 8
    return buf[start:start + n].reshape(shape)


class _Blocked:
    """Batch-first ``(B, K)`` indexing of a kernel array stored in blocks, ``flat (C, K * ROW)``
    (row ``j`` of block ``c`` at ``flat[c, j * ROW:j * ROW + LANES]``; see :data:`dolc_gym.loop.ROW`).

    ``a[rows, cols]`` and ``a[rows] = value`` take what a ``(B, K)`` array would (an arm index, a
    slice, an index array or a mask; a column index or slice) and give and take the same shapes;
    reads return copies.
    """

    def __init__(self, flat: np.ndarray, width: int, num: int) -> None:
        self.flat, self.width, self.num = flat, width, num

    @property
    def blocks(self) -> np.ndarray:
        """The ``(C, K, LANES)`` view of the flat storage."""
        return self.flat.reshape(self.flat.shape[0], self.width, L.ROW)[:, :, :L.LANES]

    @property
    def shape(self) -> tuple[int, int]:
        return self.num, self.width

    def _key(self, key: Any) -> tuple[Any, Any, Any]:
        rows, cols = key if isinstance(key, tuple) else (key, slice(None))
        if isinstance(rows, (int, np.integer)) and not isinstance(rows, bool) and 0 <= rows < self.num:
            return rows // L.LANES, cols, rows % L.LANES  # one arm: the single env's hot path
        idx = np.arange(self.num)[rows]
        return idx // L.LANES, cols, idx % L.LANES

    def __getitem__(self, key: Any) -> Any:
        rows, cols = key if isinstance(key, tuple) else (key, slice(None))
        if isinstance(rows, slice) and rows == slice(None):  # the whole batch: one strided copy
            part = self.blocks[:, cols, :]
            if part.ndim == 2:
                return part.reshape(-1)[:self.num]
            return part.transpose(0, 2, 1).reshape(-1, part.shape[1])[:self.num]
        return self.blocks[self._key(key)]

    def __setitem__(self, key: Any, value: Any) -> None:
        self.blocks[self._key(key)] = value

    def copy(self) -> np.ndarray:
        """The whole batch as a ``(B, K)`` array."""
        return self[:, :]


_T = TypeVar("_T")


def _coerce(value: Any, cls: type[_T], name: str) -> _T:
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        try:
            return cls(**value)
        except SettingTypeError:
            raise  # a bad value (names its field), not a bad keyword
        except TypeError as exc:
            raise TypeError(f"bad {name} settings {value!r}: {exc}") from exc
    raise TypeError(f"{name} must be a {cls.__name__}, a dict or None, got {type(value).__name__}")


def _stop_bound(value: Any, name: str, unit: str) -> float:
    """A divergence stop (``None``: off, ``inf``)."""
    if value is None:
        return math.inf
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not (value > 0) or math.isnan(value):
        raise ValueError(f"{name} must be None (no stop) or a positive number ({unit}), got {value!r}")
    return float(value)


def _bound_or_none(a: Any) -> Any:
    """``inf`` -> ``None`` (JSON form of "no limit")."""
    if isinstance(a, np.ndarray):
        return None if np.all(np.isinf(a)) else a.tolist()
    return None if math.isinf(a) else a


#: The env's flat task keywords (the circle's, as before tasks had names) and their defaults.
_FLAT_TASK_DEFAULTS = {"time_law": "smooth", "period_s": 2.0, "radius_m": 0.25, "centre_m": (0.4, 0.4), "direction": 1}


def _build_task(task: Any, task_kwargs: dict[str, Any] | None, flat: dict[str, Any]) -> Task:
    """The task of ``task`` (a name of :data:`dolc_gym.task.TASKS` or a :class:`Task`) and
    ``task_kwargs``; the flat keywords (``time_law``, ``period_s``, ...) are the circle's, and set the
    same-named fields of another task when given other than their (circle) defaults and
    ``task_kwargs`` leaves them unset; for a task without such a field they must keep their defaults."""
    if task_kwargs is not None and not isinstance(task_kwargs, dict):
        raise SettingTypeError(f"task_kwargs must be a dict of the task's settings or None, got {task_kwargs!r}")
    if isinstance(task, Task):
        if task_kwargs:
            raise ValueError("task_kwargs applies to a task given by name, not to a Task object")
        fields: set[str] = set()
    else:
        if not isinstance(task, str):
            raise SettingTypeError(f"task must be a task name or a Task, got {task!r} ({type(task).__name__})")
        kwargs = dict(task_kwargs or {})
        fields = {f.name for f in dataclasses.fields(TASKS[task])} if task in TASKS else set()
        for key, value in flat.items():
            if key in fields and key not in kwargs and (task == "circle" or not _equal(value, _FLAT_TASK_DEFAULTS[key])):
                kwargs[key] = value
        task = make_task(task, kwargs)
    for key, value in flat.items():
        if key not in fields and not _equal(value, _FLAT_TASK_DEFAULTS[key]):
            raise ValueError(f"{key}={value!r} is a setting of the circle task; task {task.name!r} takes its "
                             f"settings in task_kwargs")
    return task


def _equal(a: Any, b: Any) -> bool:
    try:
        return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
    except (TypeError, ValueError):
        return a == b


@dataclass(frozen=True)
class SimSettings:
    """Every setting of a dolc_gym environment, validated (see :class:`dolc_gym.envs.TwoLinkDOBEnv`)."""

    task: Task
    params: ArmParams
    dob: DOBConfig
    gains: FeedbackGains
    scenario: Scenario
    sim_dt: float
    n_steps: int
    frame_skip: int
    rk4_substeps: int
    reset_mode: str
    action_limit_nm: np.ndarray = field(repr=False)  # inf: no clip
    torque_limit_nm: np.ndarray | None
    max_joint_error_rad: float  # inf: no stop
    max_joint_velocity_rad_s: float  # inf: no stop
    divergence_penalty: float
    record: bool
    reward_source: str = "measured"
    protocol: str = "sim"

    @classmethod
    def build(
        cls,
        time_law: str = "smooth",
        period_s: float = 2.0,
        radius_m: float = 0.25,
        centre_m: tuple[float, float] = (0.4, 0.4),
        direction: int = 1,
        params: ArmParams | dict | None = None,
        dob: bool | DOBConfig | dict = True,
        gains: FeedbackGains | dict | None = None,
        scenario: Any = "nominal",
        scenario_params: dict[str, dict[str, Any]] | None = None,
        sim_dt: float = 1e-3,
        frame_skip: int = 1,
        rk4_substeps: int = 1,
        reset_mode: str = "identical",
        action_limit_nm: Any = BENCHMARK_LIMITS["action_limit_nm"],
        torque_limit_nm: Any = None,
        max_joint_error_rad: float | None = BENCHMARK_LIMITS["max_joint_error_rad"],
        max_joint_velocity_rad_s: float | None = BENCHMARK_LIMITS["max_joint_velocity_rad_s"],
        divergence_penalty: float = 1e4,
        record: bool = True,
        reward_source: str = "measured",
        protocol: str = "sim",
        task: Any = "circle",
        task_kwargs: dict[str, Any] | None = None,
    ) -> "SimSettings":
        """Validate the keyword arguments of the environments; raises on any bad value."""
        task = _build_task(task, task_kwargs, {"time_law": time_law, "period_s": period_s, "radius_m": radius_m,
                                               "centre_m": centre_m, "direction": direction})
        params = _coerce(params, ArmParams, "params")
        if isinstance(dob, bool):
            dob = DOBConfig(enabled=dob)
        dob = _coerce(dob, DOBConfig, "dob")
        gains = _coerce(gains, FeedbackGains, "gains")
        scen = make_scenario(scenario, scenario_params)
        sim_dt = real(sim_dt, "sim_dt", "a positive finite number of seconds (float)", POSITIVE)
        dob.check_rate(sim_dt)
        scen.check_rate(sim_dt)
        n = round(task.period_s / sim_dt)
        if n < 1 or abs(n * sim_dt - task.period_s) > 1e-9 * task.period_s:
            raise ValueError(f"period_s {task.period_s} must be a whole number of sim_dt {sim_dt}")
        integer(frame_skip, "frame_skip", f"a positive integer dividing T/sim_dt = {n} (int)",
                lambda k: k >= 1 and n % k == 0)
        integer(rk4_substeps, "rk4_substeps", "a positive integer (int)", lambda k: k >= 1)
        if not isinstance(reset_mode, str) or reset_mode not in RESET_MODES:
            raise ValueError(f"unknown reset_mode {reset_mode!r}; valid: {list(RESET_MODES)}")
        max_err = _stop_bound(max_joint_error_rad, "max_joint_error_rad", "rad")
        max_vel = _stop_bound(max_joint_velocity_rad_s, "max_joint_velocity_rad_s", "rad/s")
        real(divergence_penalty, "divergence_penalty", "a non-negative finite reward penalty (float)", NON_NEGATIVE)
        boolean(record, "record")
        check_choice(reward_source, "reward_source", REWARD_SOURCES)
        check_choice(protocol, "protocol", PROTOCOLS)
        task.check_reachable(params)
        for c in scen.components:
            if isinstance(c, ReferenceShift):  # its periods whole control steps
                c.check_control_step(sim_dt * frame_skip)
        return cls(
            task=task, params=params, dob=dob, gains=gains, scenario=scen, sim_dt=float(sim_dt), n_steps=int(n),
            frame_skip=int(frame_skip), rk4_substeps=int(rk4_substeps), reset_mode=reset_mode,
            action_limit_nm=np.full(2, np.inf) if action_limit_nm is None else np.array(
                real_pair(action_limit_nm, "action_limit_nm", _LIMIT_ACCEPTS, POSITIVE_OR_INF)),
            torque_limit_nm=None if torque_limit_nm is None else np.array(
                real_pair(torque_limit_nm, "torque_limit_nm", _LIMIT_ACCEPTS, POSITIVE_OR_INF)),
            max_joint_error_rad=max_err, max_joint_velocity_rad_s=max_vel,
            divergence_penalty=float(divergence_penalty), record=bool(record), reward_source=reward_source,
            protocol=protocol,
        )

    @property
    def limits(self) -> dict[str, Any]:
        """The safety limits in force (``None``: off): feed-forward clip, actuator limit (N m), stops."""
        d = self.to_dict()
        return {k: d[k] for k in ("action_limit_nm", "torque_limit_nm", "max_joint_error_rad",
                                  "max_joint_velocity_rad_s")}

    @property
    def steps_per_trial(self) -> int:
        """Agent steps per trial."""
        return self.n_steps // self.frame_skip

    @property
    def max_steps_per_trial(self) -> int:
        """Agent steps of the longest trial these settings can draw (a ``reference_shift`` lengthens
        the period by up to its ``period_spread``; a ``TimeLimit`` must not cut it)."""
        spread = max((c.period_spread for c in self.scenario.components if isinstance(c, ReferenceShift)), default=0.0)
        return math.ceil(self.steps_per_trial * (1.0 + spread)) + 1 if spread else self.steps_per_trial

    @property
    def control_dt(self) -> float:
        """Agent step (s)."""
        return self.sim_dt * self.frame_skip

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (the keyword arguments that rebuild it): the circle's settings as the
        flat keywords (as before tasks had names), any other task as ``task`` and ``task_kwargs``."""
        if type(self.task) is CircleTask and self.task.elbow == -1:
            task: dict[str, Any] = {"time_law": self.task.time_law, "period_s": self.task.period_s,
                                    "radius_m": self.task.radius_m, "centre_m": list(self.task.centre_m),
                                    "direction": self.task.direction}
        else:
            task = {"task": self.task.name, "task_kwargs": self.task.to_dict()}
        return {
            **task,
            "params": self.params.to_dict(),
            "dob": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(self.dob).items()},
            "gains": {"kp": list(self.gains.kp), "kv": list(self.gains.kv)},
            "scenario": self.scenario.name, "scenario_params": self.scenario.to_dict(),
            "sim_dt": self.sim_dt, "frame_skip": self.frame_skip, "rk4_substeps": self.rk4_substeps,
            "reset_mode": self.reset_mode, "action_limit_nm": _bound_or_none(self.action_limit_nm),
            "torque_limit_nm": None if self.torque_limit_nm is None else self.torque_limit_nm.tolist(),
            "max_joint_error_rad": _bound_or_none(self.max_joint_error_rad),
            "max_joint_velocity_rad_s": _bound_or_none(self.max_joint_velocity_rad_s),
            "divergence_penalty": self.divergence_penalty, "record": self.record,
            "reward_source": self.reward_source, "protocol": self.protocol,
        }


#: Seconds a kernel's first call in a process may take before it says what it is doing (numba
#: compiling it: 40-60 s per kernel on 2 cores the first time; loading it from the cache takes less).
ANNOUNCE_AFTER_S = 2.0


#: The kernels already called in this process.
_CALLED: set[Any] = set()


def _call_kernel(kernel: Any, args: tuple, threads: int | None) -> None:
    """``kernel(*args)`` (on ``threads`` threads if given). Its first call in this process, if it lasts
    over :data:`ANNOUNCE_AFTER_S`, is announced, and its end too: a newcomer's first run compiles for
    minutes, which must not look like a hang. INFO records of the ``dolc_gym.sim`` logger (a tool's
    ``--quiet`` hides them), on stderr by default: :func:`dolc_gym.cli.status_logger` adds a stderr
    handler if the application configured no logging, and leaves the choice to it if it did."""
    def call() -> None:
        if threads is not None:
            L.run_on_threads(threads, kernel, args)
        else:
            kernel(*args)

    if kernel in _CALLED:  # compiled or loaded in this process already (a set: .signatures costs 6 us)
        call()
        return
    if kernel.signatures:
        _CALLED.add(kernel)
        call()
        return
    from .cli import status_logger

    logger = status_logger(__name__)
    name, t0, said = kernel.py_func.__name__, time.perf_counter(), threading.Event()

    def announce() -> None:
        said.set()
        logger.info("compiling the %s kernel (its first use on this machine; numba caches it for later runs) ...", name)

    timer = threading.Timer(ANNOUNCE_AFTER_S, announce)
    timer.daemon = True
    timer.start()
    try:
        call()
        _CALLED.add(kernel)
    finally:
        timer.cancel()
        if said.is_set():
            logger.info("%s kernel ready in %.0f s", name, time.perf_counter() - t0)


class BatchSim:
    """State of ``num`` arms of one :class:`SimSettings`, stepped together by the compiled kernel.

    Args:
        settings: the validated settings (shared by all arms).
        num: batch size.
        params: per-arm nominal parameters (before the scenario), default ``settings.params`` for all.
        record: keep every arm's trial time series (memory ``num * (N+1) * 21`` floats).
        threads: threads of the compiled kernel. ``None`` (default): the serial kernel below
            :data:`PARALLEL_MIN_BATCH` arms; from there, per call, the threaded one when the call is
            big enough (:data:`THREADED_MIN_ARM_STEPS`) and 2 or more CPUs are free of other
            processes' work (:func:`free_cpus`), on at most that many of numba's threads
            (``numba.get_num_threads()``), else the serial one; ``1``: always the serial kernel;
            ``k > 1``: always the threaded kernel on ``k`` threads.
            Results are bit-identical for every choice.
    """

    def __init__(self, settings: SimSettings, num: int = 1, params: Sequence[ArmParams] | None = None,
                 record: bool | None = None, threads: int | None = None) -> None:
        st = settings
        self.settings = st  # the current trial's (its task, under reference_shift)
        self.base_task = st.task  # the task a reference_shift draws about
        self.num = int(num)
        if self.num < 1:
            raise ValueError(f"batch size must be >= 1, got {num!r}")
        if params is None:
            params = [st.params] * self.num
        params = list(params)
        if len(params) != self.num or not all(isinstance(p, ArmParams) for p in params):
            raise ValueError(f"params must be {self.num} ArmParams, got {len(params)} items")
        for p in dict.fromkeys(params):  # (arms usually share their parameters: check each distinct set once)
            st.task.check_reachable(p)
        self.base_params = params
        self.record = st.record if record is None else bool(record)
        # the reference depends only on the link lengths, shared by the batch
        if any((p.l1, p.l2) != (params[0].l1, params[0].l2) for p in params):
            raise ValueError("all arms of a batch must share the link lengths l1, l2 (one reference)")
        if self.num > 1 and st.scenario.shifts_task:
            raise ValueError(f"scenario {st.scenario.name!r} draws a new reference per arm and trial, and the arms of "
                             "a batch share one reference: use one arm per batch (num_envs=1)")
        self._load_reference(st.task)
        q_f, qpn_f = design_dob(st.dob, st.sim_dt)
        self.q_filters = q_f
        self.filt = np.zeros((3, 2, 9))
        self.filt[0] = [f.packed() for f in q_f]
        self.filt[1] = [f.packed() for f in qpn_f]
        self.est_cutoff_hz: float | None = None
        tmax = np.full(2, np.inf) if st.torque_limit_nm is None else st.torque_limit_nm
        cfg = np.zeros(L.NC)
        cfg[L.C_KP:L.C_KP + 2] = st.gains.kp
        cfg[L.C_KV:L.C_KV + 2] = st.gains.kv
        cfg[L.C_MN:L.C_MN + 2] = st.dob.nominal_inertia
        cfg[L.C_BN:L.C_BN + 2] = st.dob.nominal_damping
        cfg[L.C_TMAX:L.C_TMAX + 2] = tmax
        cfg[L.C_DT] = st.sim_dt
        cfg[L.C_RK4] = st.rk4_substeps
        cfg[L.C_DOB] = 1.0 if st.dob.enabled else 0.0
        cfg[L.C_MAXERR] = st.max_joint_error_rad
        cfg[L.C_MAXVEL] = st.max_joint_velocity_rad_s
        cfg[L.C_PERIOD] = st.task.period_s
        cfg[L.C_AMAX:L.C_AMAX + 2] = st.action_limit_nm
        cfg[L.C_RSRC] = 1.0 if st.reward_source == "measured" else 0.0
        self.cfg = cfg
        B = self.num
        # the kernel's arrays come in blocks of LANES arms (structure of arrays inside a block,
        # :mod:`dolc_gym.loop`); ``state``, ``out`` and ``pv`` index them batch-first, (B, ...)
        n_blocks = -(-B // L.LANES)
        self._state_k = aligned_zeros((n_blocks, L.NS * L.ROW))  # the kernel's: one flat row per block
        self._out_k = aligned_zeros((n_blocks, L.NO * L.ROW))
        self._scratch_k = aligned_zeros((L.scratch_chunks(n_blocks), L.NSCRATCH * L.ROW))  # its working rows
        self.state = _Blocked(self._state_k, L.NS, B)
        self._set_sincos(slice(None))
        self.out = _Blocked(self._out_k, L.NO, B)
        self._alloc_series()
        n_params = len(params[0].to_vector())
        self._pv_k = aligned_zeros((n_blocks, n_params * L.ROW))
        self.pv = _Blocked(self._pv_k, n_params, B)
        self.pv[:] = np.stack([p.to_vector() for p in params])
        # one parameter block that every block shares, while every arm has the same parameters (the
        # kernel then reads 17 rows of one block, not of every block: docs/kernel_notes.md)
        self._pv_one = aligned_zeros((1, n_params * L.ROW))
        self._pv_shared: bool | None = None  # None: to be checked before the next kernel call
        self._coulomb = bool(np.any(self.pv[:, _COULOMB_ROWS] != 0.0))
        self.tau_ff = np.zeros((B, 2))
        self.status = np.zeros(B, dtype=np.int64)
        self.obs = np.zeros((B, OBS_DIM))
        self.realisations: list[Realisation | None] = [None] * B
        self._nominal_cache: Realisation | None = None
        self.threads = L.check_threads(threads)
        if threads is None:
            self._kernel = L.run_substeps_parallel if B >= PARALLEL_MIN_BATCH else L.run_substeps
        else:
            self._kernel = L.run_substeps_parallel if threads > 1 else L.run_substeps

    def _load_reference(self, task: Task) -> None:
        """The reference table of ``task`` at samples ``k sim_dt``, k = 0..N (``self.ref``)."""
        st = self.settings
        t = np.arange(st.n_steps + 1) * st.sim_dt
        self.times_s = t
        p = self.base_params[0]
        q_d, dq_d, self.ddq_d = task.joint(p, t)
        x_d, dx_d, _ = task.cartesian(t, p)
        phase = 2.0 * np.pi * t / task.period_s
        self.ref = np.ascontiguousarray(np.concatenate(
            [q_d, dq_d, x_d, dx_d, np.sin(phase)[:, None], np.cos(phase)[:, None]], axis=1))

    def _alloc_series(self) -> None:
        """The per-sample arrays of a trial: the record and the time-varying disturbances."""
        B, n = self.num, self.settings.n_steps
        self.rec = np.zeros((B, n + 1, L.NR)) if self.record else np.zeros((1, 1, L.NR))
        self.dist = (np.zeros((B, n + 1, L.ND)) if self.settings.scenario.time_varying else np.zeros((1, 1, L.ND)))

    def _set_task(self, task: Task) -> None:
        """Make ``task`` the reference of the next trial (one arm per batch): the settings of this
        trial (:attr:`settings`, with its period's sample count), the reference and the series."""
        st = self.settings  # (the task was checked reachable where it was drawn)
        n = round(task.period_s / st.sim_dt)
        self.settings = dataclasses.replace(st, task=task, n_steps=n)
        self.cfg[L.C_PERIOD] = task.period_s
        self._load_reference(task)
        if n != st.n_steps:
            self._alloc_series()

    # ------------------------------------------------------------------ trials
    def draw(self, b: int, constants: list[dict[str, Any]], rng: np.random.Generator) -> Realisation:
        """Draw arm ``b``'s next trial from ``rng`` and load it into the batch arrays."""
        st = self.settings
        base = self.base_params[b]
        if st.scenario.shifts_task:  # a new reference first: the other components draw for its length
            task, drawn = st.scenario.shift_task(self.base_task, rng, base)
            if task != st.task:
                self._set_task(task)
                st = self.settings
        if not st.scenario.components and self._nominal_cache is not None and self._nominal_cache.params is base:
            real = self._nominal_cache  # nothing to draw: share one immutable realisation
        else:
            ctx = TrialContext(base, st.task.period_s, st.sim_dt, st.n_steps)
            real = st.scenario.realise(constants, rng, ctx)
            if st.scenario.shifts_task:
                real.drawn.update(drawn)
            if not st.scenario.components:
                self._nominal_cache = real
        if real is not self.realisations[b]:  # (the same immutable realisation again, nominal: its rows are loaded)
            self.realisations[b] = real
            self.pv[b] = real.params.to_vector()
            self._pv_shared = None
            # the kernel with Coulomb/Stribeck friction once any arm has it (it gives the same numbers
            # for arms without; the one without is the vectorised one)
            self._coulomb = self._coulomb or bool(np.any(self.pv[b, _COULOMB_ROWS] != 0.0))
        if st.scenario.time_varying:
            self.dist[b, :st.n_steps, L.D_TEXT:L.D_TEXT + 2] = real.tau_ext
            self.dist[b, st.n_steps, L.D_TEXT:L.D_TEXT + 2] = 0.0
            self.dist[b, :, L.D_NOISE:L.D_NOISE + 2] = real.q_noise
        if real.velocity_cutoff_hz != self.est_cutoff_hz:
            self._set_estimator(real.velocity_cutoff_hz)
        return real

    def _set_estimator(self, cutoff_hz: float | None) -> None:
        self.est_cutoff_hz = cutoff_hz
        if cutoff_hz is None:
            self.filt[2] = 0.0
            self.cfg[L.C_EST] = 0.0
        else:
            if cutoff_hz >= 0.5 / self.settings.sim_dt:
                raise ValueError(f"velocity estimator cutoff {cutoff_hz} Hz must be below Nyquist "
                                 f"{0.5 / self.settings.sim_dt} Hz")
            f = discretise(*dirty_derivative_tf(cutoff_hz), self.settings.sim_dt).packed()
            self.filt[2] = [f, f]
            self.cfg[L.C_EST] = 1.0

    def start_trial(self, b: Any, at_rest: bool) -> None:
        """Begin the trial of arm(s) ``b`` (an index or index array).

        ``at_rest``: at rest at ``q_d(0)`` with the observer (and velocity estimator) in the steady
        state that holds the arm there; otherwise continue from the current state (continuous mode).
        """
        idx = np.atleast_1d(np.asarray(b, dtype=np.int64))
        s = self.state
        if at_rest:
            q0 = self.ref[0, L.REF_Q:L.REF_Q + 2]
            noise0 = np.stack([self.realisations[i].q_noise[0] for i in idx])
            text0 = np.stack([self.realisations[i].tau_ext[0] for i in idx])
            s[idx] = 0.0
            s[idx, L.S_Q:L.S_Q + 2] = q0
            s[idx, L.S_QM:L.S_QM + 2] = q0 + noise0
            # holding torque at rest: M ddq + v + f + g = tau + tau_ext with dq = ddq = 0, where the
            # (smoothed) friction f(0) = 0
            tau0 = np.stack(_holding_terms(self.pv[idx].T, q0[0], q0[1], text0[:, 0], text0[:, 1]), axis=-1)
            for j in range(2):
                unit = self.q_filters[j].steady_state(1.0)
                s[idx, L.S_XQ + 2 * j:L.S_XQ + 2 * j + 2] = tau0[:, j:j + 1] * unit
                if self.cfg[L.C_EST]:
                    A, B = self.filt[2, j, :4].reshape(2, 2), self.filt[2, j, 4:6]
                    unit = np.linalg.solve(np.eye(2) - A, B)
                    s[idx, L.S_XV + 2 * j:L.S_XV + 2 * j + 2] = s[idx, L.S_QM + j:L.S_QM + j + 1] * unit
        else:
            s[idx, L.S_K] = 0.0
            s[idx, L.S_SEX2:L.S_FFSAT + 1] = 0.0
        self._set_sincos(idx)
        self.status[idx] = L.STATUS_OK
        self.tau_ff[idx] = 0.0
        if self.record:
            r = self.rec
            r[idx] = 0.0
            r[idx, 0, L.R_EQ:L.R_EQ + 2] = self.ref[0, L.REF_Q:L.REF_Q + 2] - s[idx, L.S_Q:L.S_Q + 2]
            r[idx, 0, L.R_Q:L.R_Q + 2] = s[idx, L.S_Q:L.S_Q + 2]
            r[idx, 0, L.R_DQ:L.R_DQ + 2] = s[idx, L.S_DQ:L.S_DQ + 2]

    def start_all(self, seed: int = 0) -> "BatchSim":
        """Draw and start a trial of every arm from ``seed`` (at rest): the benchmarks' batch."""
        rng = np.random.default_rng(seed)
        for b in range(self.num):
            self.draw(b, self.settings.scenario.draw_constants(rng), rng)
        self.start_trial(np.arange(self.num), at_rest=True)
        return self

    def _kernel_pv(self) -> np.ndarray:
        """The parameter blocks the kernel reads: one shared block while every arm's parameters
        are the same, otherwise every block's own."""
        if self._pv_shared is None:
            pv = self.pv[:, :]
            self._pv_shared = bool(np.all(pv.view(np.int64) == pv[0].view(np.int64)))  # bit for bit
            if self._pv_shared:
                _Blocked(self._pv_one, pv.shape[1], L.LANES)[:] = pv[0]
        return self._pv_one if self._pv_shared else self._pv_k

    def _set_sincos(self, idx: Any) -> None:
        """The kernel's copy of the sines and cosines of arm(s) ``idx``'s joint angles (state rows
        ``S_SC``, :mod:`dolc_gym.loop`), after the angles were written here."""
        s = self.state
        s1, c1 = _sincos(s[idx, L.S_Q])
        s2, c2 = _sincos(s[idx, L.S_Q + 1])
        s[idx, L.S_SC:L.S_SC + 4] = np.stack([s1, c1, s2, c2], axis=-1)

    def refresh(self) -> np.ndarray:
        """Recompute the outputs (observation, info) of the current state without stepping."""
        return self.step(0)

    # -------------------------------------------------------------------- step
    def step(self, n_sub: int, hold: np.ndarray | None = None) -> np.ndarray:
        """Advance every running arm by ``n_sub`` simulation steps with ``tau_ff`` (clipped in place).

        ``hold``: a ``(B,)`` bool mask of arms not to step this call (their state, status and
        outputs stay as they are). Returns the new observations ``(B, 14)`` (a fresh array; also
        kept as ``self.obs``).
        """
        saved = None
        if hold is not None and hold.any():
            saved = self.status[hold].copy()
            self.status[hold] = L.STATUS_HELD
        obs = self.obs.copy()
        args = (self._kernel_pv(), self._state_k, self.tau_ff, self.ref, self.dist, self.filt, self.cfg, n_sub,
                self._out_k, obs, self.rec, self.record and n_sub > 0, self.status, self._scratch_k)
        kernels, threads = self._kernels_for(self.num * max(n_sub, 1))
        kernel = kernels.step_coulomb if self._coulomb else kernels.step
        try:
            _call_kernel(kernel, args, threads)
        finally:
            if saved is not None:
                self.status[hold] = saved
        self.obs = obs
        return obs

    def run_trial_fused(self, table: np.ndarray, gain: np.ndarray | None = None,
                        log: bool = False) -> np.ndarray | None:
        """Play the rest of the current trial of every arm in one compiled call (the fused kernel of
        :class:`dolc_gym.loop.Kernels`).

        ``table (B, n, 2)``: the feed-forward (N m) of each agent step, ``n = steps_per_trial``;
        with ``gain (B, 2)`` the learning law eq. (16) is applied literally as each ``r`` is
        measured and written back into ``table`` (the learner's memory). ``log``: return the
        observed ``e``, ``de`` of samples ``0..n`` (``(B, n+1, 4)``: rad, rad, rad/s, rad/s).
        The same numbers as stepping the env ``n`` times with those actions, bit for bit.
        """
        B, n = self.num, self.settings.steps_per_trial
        if table.shape != (B, n, 2) or table.dtype != np.float64 or not table.flags.c_contiguous:
            raise ValueError(f"table must be a C-contiguous float64 array of shape {(B, n, 2)}, got "
                             f"{table.shape} {table.dtype}")
        literal = gain is not None
        g = np.zeros((B, 2)) if gain is None else np.ascontiguousarray(np.broadcast_to(gain, (B, 2)), dtype=np.float64)
        logbuf = np.zeros((B, n + 1, 4)) if log else np.zeros((1, 1, 4))
        obs = self.obs.copy()
        kernels, threads = self._kernels_for(B * n * self.settings.frame_skip)
        kernel = kernels.fused_coulomb if self._coulomb else kernels.fused
        args = (self._kernel_pv(), self._state_k, table, g, literal, self.ref, self.dist, self.filt, self.cfg,
                self.settings.frame_skip, self._out_k, obs, self.rec, self.record, self.status, logbuf, log,
                self._scratch_k)
        _call_kernel(kernel, args, threads)
        self.obs = obs
        return logbuf if log else None

    def _kernels_for(self, arm_steps: int) -> tuple[L.Kernels, int | None]:
        """The kernels of a call of ``arm_steps`` arm-steps and the threads to run them on (``None``:
        as they are). ``threads=None`` with a threaded batch: the threaded kernel only for calls of
        :data:`THREADED_MIN_ARM_STEPS` or more while :func:`free_cpus` finds 2 or more CPUs free, on
        that many threads at most; otherwise the serial one (the same numbers either way)."""
        if self.threads is not None:
            return self._kernel, (self.threads if self.threads > 1 else None)
        if self._kernel is L.run_substeps:
            return self._kernel, None
        if arm_steps < THREADED_MIN_ARM_STEPS:
            return L.run_substeps, None
        free = free_cpus()
        if free < 2:
            return L.run_substeps, None
        import numba

        return self._kernel, (min(free, numba.get_num_threads()) if free < numba.get_num_threads() else None)

    # --------------------------------------------------------------- accessors
    def set_feedforward(self, tau_ff: ArrayLike, b: Any = slice(None)) -> None:
        """Feed-forward torque (N m) of arm(s) ``b`` for the next :meth:`step` (clipped there)."""
        self.tau_ff[b] = tau_ff

    # one arm (an integer index): a bool; several (default: all): a (n,) bool array
    @overload
    def running(self, b: int | np.integer) -> bool: ...
    @overload
    def running(self, b: slice | np.ndarray = ...) -> np.ndarray: ...

    def running(self, b: Any = slice(None)) -> np.ndarray | bool:
        """Whether arm(s) ``b`` are still running (not stopped by divergence)."""
        r = self.status[b] == L.STATUS_OK
        return bool(r) if np.ndim(r) == 0 else r

    @overload
    def diverged(self, b: int | np.integer) -> bool: ...
    @overload
    def diverged(self, b: slice | np.ndarray = ...) -> np.ndarray: ...

    def diverged(self, b: Any = slice(None)) -> np.ndarray | bool:
        """Whether arm(s) ``b`` stopped by divergence (non-finite state or a stop bound)."""
        d = (self.status[b] == L.STATUS_NONFINITE) | (self.status[b] == L.STATUS_BOUND)
        return bool(d) if np.ndim(d) == 0 else d

    def divergence_reason(self, b: int) -> str | None:
        """``"non-finite state"``, ``"state beyond bounds"`` or ``None`` for arm ``b``."""
        return {L.STATUS_NONFINITE: "non-finite state", L.STATUS_BOUND: "state beyond bounds"}.get(
            int(self.status[b]))

    def trial_complete(self) -> np.ndarray:
        """Per arm: all ``n_steps`` samples of the trial are done, ``(B,)``."""
        return self.state[:, L.S_K] >= self.settings.n_steps

    def arm_outputs(self, b: int) -> tuple[np.ndarray, float, bool, int, np.ndarray, int]:
        """What an environment reports for arm ``b`` after a step, in one call (the single env's hot
        path): ``(info row copy, reward, diverged, samples done, ff_saturated (2,), torque-saturated
        steps)``; the info row is :meth:`info_row`'s layout."""
        c, i = divmod(b, L.LANES)
        o = self._out_k[c, i::L.ROW].copy()
        st = self.status.item(b)
        # (Python scalars via .item and astype(bool), which is ``!= 0.0`` also for NaN and -0.0:
        # this is the per-step cost of the single env, about half of it before)
        return (o, o.item(L.O_REW), st == L.STATUS_NONFINITE or st == L.STATUS_BOUND,
                int(self._state_k.item(c, L.S_K * L.ROW + i)), o[L.O_FFSAT:L.O_FFSAT + 2].astype(bool),
                int(o.item(L.O_TSAT)))

    def step_outputs(self, skip: np.ndarray, any_skip: bool, autoreset: bool) -> tuple[np.ndarray, ...]:
        """A vector env step's per-arm outputs after :meth:`step`, in one compiled pass
        (:func:`dolc_gym.loop.vector_outputs`): ``(reward, terminated, truncated, ff_saturated (B, 2),
        sample index, diverged, any ended)``; the divergence penalty is the settings'."""
        return L.vector_outputs(self._state_k, self._out_k, self.status, skip, any_skip, autoreset,
                                self.settings.n_steps, self.settings.divergence_penalty)

    def rewards(self) -> np.ndarray:
        """Tracking reward of each arm's last step, ``(B,)`` (mean over its simulation steps)."""
        return self.out[:, L.O_REW].copy()

    def ff_saturated(self) -> np.ndarray:
        """Per arm and joint: the last step's feed-forward was clipped to the action bound, ``(B, 2)``."""
        return self.out[:, L.O_FFSAT:L.O_FFSAT + 2] != 0.0

    def torque_saturated_steps(self) -> np.ndarray:
        """Per arm: simulation steps of the last step at the actuator limit, ``(B,)``."""
        return self.out[:, L.O_TSAT].astype(np.int64)

    def info_row(self, b: int | None = None, copy: bool = True) -> np.ndarray:
        """The per-joint info quantities of arm ``b`` (or all arms), as one flat row per arm in the
        order of :data:`INFO_PAIRS` (pairs at offsets ``0, 2, ...``); see :meth:`info_entries`."""
        o = self.out[:, :2 * len(INFO_PAIRS)] if b is None else self.out[b, :2 * len(INFO_PAIRS)]
        return o.copy() if copy else o

    @staticmethod
    def info_entries(row: np.ndarray) -> dict[str, np.ndarray]:
        """``{name: (..., 2) view}`` of an :meth:`info_row` (one arm or a batch)."""
        return {name: row[..., i:i + 2] for name, i in INFO_PAIRS}

    def arm_points(self, b: int) -> np.ndarray:
        """Base, elbow and tip of arm ``b`` now, ``(3, 2)`` m."""
        pv, s = self.pv[b], self.state[b]
        q1, q2 = float(s[L.S_Q]), float(s[L.S_Q + 1])
        elbow = (pv[4] * math.cos(q1), pv[4] * math.sin(q1))  # ArmParams.to_vector(): ..., l1 at 4
        return np.array([(0.0, 0.0), elbow, _fk(pv, q1, q2)])

    def tip_path(self, b: int) -> np.ndarray | None:
        """True tip positions of arm ``b`` over the current trial, samples ``0..k``, ``(k+1, 2)`` m
        (``None`` without ``record``)."""
        if not self.record:
            return None
        k = int(self.state[b, L.S_K])
        rec = self.rec[b]
        path = rec[:k + 1, L.R_EX:L.R_EX + 2] + self.ref[:k + 1, L.REF_X:L.REF_X + 2]
        path[0] = _fk(self.pv[b], float(rec[0, L.R_Q]), float(rec[0, L.R_Q + 1]))
        return path

    def state_key(self, b: int) -> bytes:
        """A byte string that changes whenever arm ``b``'s state does (caches keyed on it)."""
        return self.state[b].tobytes()

    def observations(self) -> np.ndarray:
        """Observation of every arm after the last step, ``(B, 14)`` (layout :data:`OBS_SLICES`)."""
        return self.obs.copy()

    @property
    def sample_index(self) -> np.ndarray:
        """Simulation samples done in the current trial, per arm ``(B,)``."""
        return self.state[:, L.S_K].astype(np.int64)

    def _state_errors(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True Cartesian error ``x - x_d`` (m) and joint error ``q_d - q`` (rad) of the current states."""
        s = self.state[idx]
        k = s[:, L.S_K].astype(np.int64)
        x = np.array([_fk(self.pv[i], s[n, L.S_Q], s[n, L.S_Q + 1]) for n, i in enumerate(idx)]).reshape(-1, 2)
        ex = x - self.ref[k, L.REF_X:L.REF_X + 2]
        eq = self.ref[k, L.REF_Q:L.REF_Q + 2] - s[:, L.S_Q:L.S_Q + 2]
        return ex, eq

    def metrics(self, b: int | slice | np.ndarray = slice(None)) -> dict[str, Any]:
        """Trial metrics from the kernel's running sums, for one arm or a selection of arms.

        A trial that ended before its first sample (divergence on the first step) reports the
        errors of the state it stopped in (one sample, zero torque) with ``n_samples = 0`` and
        ``diverged = True``, never NaN.
        """
        idx = np.arange(self.num)[b]
        s = self.state[idx].copy()
        empty = np.atleast_1d(s[..., L.S_N] == 0)
        if np.any(empty):
            where = np.atleast_1d(idx)[empty]
            ex, eq = self._state_errors(where)
            rows = s.reshape(-1, L.NS)[empty]
            d2 = np.sum(ex * ex, axis=1)
            rows[:, L.S_SEX2], rows[:, L.S_SEX], rows[:, L.S_MEX] = d2, np.sqrt(d2), np.sqrt(d2)
            rows[:, L.S_SEQ2:L.S_SEQ2 + 2] = eq * eq
            rows[:, L.S_STAU2:L.S_STAU2 + 2] = 0.0
            rows[:, L.S_N] = 1.0
            s.reshape(-1, L.NS)[empty] = rows
        m = metrics_from_sums(
            s[..., L.S_SEX2], s[..., L.S_SEX], s[..., L.S_MEX], s[..., L.S_SEQ2:L.S_SEQ2 + 2],
            s[..., L.S_STAU2:L.S_STAU2 + 2], s[..., L.S_NSAT], s[..., L.S_N], s[..., L.S_FFSAT],
            self.status[idx] != L.STATUS_OK,
        )
        n = self.state[idx, L.S_N].astype(np.int64)
        m["n_samples"] = int(n) if np.ndim(n) == 0 else n
        return m

    def series_metrics(self, b: int) -> dict[str, Any]:
        """Trial metrics of arm ``b`` recomputed from its recorded series (needs ``record``)."""
        k = int(self.state[b, L.S_K])
        r = self.rec[b, 1:k + 1]
        ex, eq, tau, sat = r[:, L.R_EX:L.R_EX + 2], r[:, L.R_EQ:L.R_EQ + 2], r[:, L.R_TAU:L.R_TAU + 2], r[:, L.R_TSAT]
        if k == 0:  # stopped before the first sample: the state it stopped in (see metrics)
            ex, eq = self._state_errors(np.array([b]))
            tau, sat = np.zeros((1, 2)), np.zeros(1)
        m = trial_metrics(ex, eq, tau, sat, ff_saturated_steps=int(self.state[b, L.S_FFSAT]),
                          diverged=bool(self.status[b] != L.STATUS_OK))
        m["n_samples"] = k
        return m

    def series(self, b: int) -> dict[str, np.ndarray]:
        """Recorded time series of arm ``b``'s current trial (see ``TwoLinkDOBEnv.trial_series``)."""
        if not self.record:
            raise RuntimeError("trial series need record=True")
        k = int(self.state[b, L.S_K])
        r = self.rec[b, :k + 1]
        cols = {"x_err": L.R_EX, "dx_err": L.R_DEX, "e_true": L.R_EQ, "tau": L.R_TAU, "tau_ff": L.R_TFF,
                "tau_fb": L.R_TFB, "d_hat": L.R_DHAT, "tau_d": L.R_TD, "q": L.R_Q, "dq": L.R_DQ}
        out = {"time_s": self.times_s[:k + 1].copy(), "x_d": self.ref[:k + 1, L.REF_X:L.REF_X + 2].copy()}
        out.update({name: r[:, c:c + 2].copy() for name, c in cols.items()})
        out["torque_saturated"] = r[:, L.R_TSAT] != 0
        return out

    def reference(self) -> dict[str, np.ndarray]:
        """The reference at samples ``t_k = k sim_dt``, k = 0..N."""
        r = self.ref
        return {"time_s": self.times_s.copy(), "q_d": r[:, 0:2].copy(), "dq_d": r[:, 2:4].copy(),
                "ddq_d": self.ddq_d.copy(), "x_d": r[:, 4:6].copy(), "dx_d": r[:, 6:8].copy()}

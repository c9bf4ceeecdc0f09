"""Reference tasks: the paper's circle (Sec. 4) and a family of further references, exact derivatives.

Every task is an immutable, validated dataclass registered in :data:`TASKS` by its ``name`` and built
by :func:`make_task`. It has a period ``T = period_s`` (one trial; times outside ``[0, T]`` wrap),
an elbow branch ``elbow`` (sign of ``q2``, fixed along the trial), a Cartesian reference
``cartesian(t, p=None) -> (x, dx, ddx)`` and an exact joint reference ``joint(p, t) -> (q, dq, ddq)``.

Cartesian tasks (``circle``, ``figure8``, ``rose``, ``pick_place``) give ``x_d(t)`` analytically;
``q_d`` is the analytic inverse kinematics on the elbow branch, ``dq_d = J^-1 dx_d`` and
``ddq_d = J^-1 (ddx_d - Jdot dq_d)``. The joint task (``joint_multisine``) gives ``q_d(t)``
analytically and ``x_d = FK(q_d)``, ``dx_d = J dq_d``, ``ddx_d = J ddq_d + Jdot dq_d``.

Curves (``circle``, ``figure8``, ``rose``): centre ``c`` (m), size ``R`` (m), a unit curve ``u(phi)``
of the path phase ``phi(t)`` (rad)::

    x_d   = c + R u(phi)
    dx_d  = R phi' u'(phi)
    ddx_d = R phi'' u'(phi) + R phi'^2 u''(phi)

    circle:  u = (cos phi, sin phi)                     (start c + (R, 0); direction +1: counter-clockwise)
    figure8: u = (sin phi, sin phi cos phi)             (lemniscate of Gerono, width 2R, height R; starts at c)
    rose:    u = cos(k phi) (cos phi, sin phi)          (rhodonea r = R cos(k theta); start c + (R, 0))

A rose with odd ``k`` has ``k`` petals, each traced twice per trial; with even ``k`` it has ``2 k``
petals, each traced once. Every curve is ``2 pi``-periodic in ``phi``, so both time laws below chain
trials smoothly. Time laws of ``phi``, with ``s = t / T`` (``phi`` times ``direction``):

* ``"smooth"`` (default): ``phi = 2 pi (10 s^3 - 15 s^4 + 6 s^5)``, rest to rest, so an arm at rest
  at ``q_d(0)`` starts with zero error and velocity (``dx_d = ddx_d = 0`` at ``t = 0, T``).
* ``"constant"``: ``phi = 2 pi s`` (the paper-literal constant phase rate ``2 pi / T``); a resting
  arm starts with a velocity error.

``pick_place``: waypoints ``w_0 .. w_{n-1}`` (``centre_m + scale * waypoints_m``) visited in order and
back to ``w_0``; segment ``i`` (``i = 0 .. n-1``) moves ``w_i -> w_{i+1 mod n}`` in ``move_s`` by the
minimum-jerk law then dwells ``dwell_s`` at ``w_{i+1}``, so ``T = n (move_s + dwell_s)``. With
``sigma = (t - t_i) / move_s`` in the move::

    x_d   = w_i + (w_{i+1} - w_i) (10 sigma^3 - 15 sigma^4 + 6 sigma^5)
    dx_d  = (w_{i+1} - w_i) 30 sigma^2 (1 - sigma)^2 / move_s
    ddx_d = (w_{i+1} - w_i) 60 sigma (1 - sigma) (1 - 2 sigma) / move_s^2

``joint_multisine``: harmonics ``w_k = 2 pi k / T``, ``k = 1 .. K``, ``K = floor(bandwidth_hz T)``
(the stated bandwidth: no content above ``bandwidth_hz``), equal amplitudes, Schroeder phases
``phi_k = -pi k (k - 1) / K`` (low crest factor, deterministic), joint 2 the same multisine delayed
by ``T/4`` (``phi_k - pi k / 2``). Per joint::

    r(t)  = sum_k sin(w_k t + phi_k) - sum_k sin(phi_k) - (r_s'(0) / w_1) sin(w_1 t)
    q_d   = q0 + A r(t) / max_t |r(t)|,   A = scale * amplitude_rad

where ``r_s'(0) = sum_k w_k cos(phi_k)``: the first-harmonic term makes ``dq_d(0) = 0`` and the
constant makes ``q_d(0) = q0``, so the arm starts at rest at ``q0`` (``ddq_d(0)`` is not zero in
general); the peak ``|q_d - q0|`` is ``A`` (the maximum over a 4001-point grid).

Margins (:meth:`Task.check_reachable`, sampled at :data:`REACH_SAMPLES` times over one period plus
the exact extremes where cheap): the distance ``|x|`` of the path from the base stays within
``|l1 - l2| + WORKSPACE_MARGIN_M <= |x| <= l1 + l2 - WORKSPACE_MARGIN_M`` and
``|sin q2| >= SINGULARITY_MARGIN`` (on the elbow branch, ``elbow sin q2 >= SINGULARITY_MARGIN``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ._checks import NON_NEGATIVE, POSITIVE, SettingTypeError, got, integer, real, real_pair
from .physics import ArmParams, forward_kinematics, inverse_dynamics, inverse_kinematics, jacobian, jacobian_dot

__all__ = ["Task", "CircleTask", "Figure8Task", "RoseTask", "PickPlaceTask", "JointMultisineTask", "TASKS",
           "TIME_LAWS", "SHIFT_KINDS", "WORKSPACE_MARGIN_M", "SINGULARITY_MARGIN", "REACH_SAMPLES", "make_task",
           "torque_peaks"]

TIME_LAWS = ("smooth", "constant")
#: Kinds of :attr:`Task.shift_fields`: ``"size"`` multiplies a number (m, rad or a dimensionless
#: scale) by a factor, ``"centre"`` adds an ``(x, y)`` offset (m) to a pair, ``"period"`` multiplies
#: a duration (s) by a factor.
SHIFT_KINDS = ("size", "centre", "period")
#: Distance (m) the path keeps from the inner ``|l1 - l2|`` and outer ``l1 + l2`` reach limits.
WORKSPACE_MARGIN_M = 0.01
#: Smallest ``|sin q2|`` along the path (distance from the elbow singularities ``q2 = 0, pi``).
SINGULARITY_MARGIN = 0.05
#: Samples over one period in :meth:`Task.check_reachable` (and the multisine's peak normalisation).
REACH_SAMPLES = 4001

_ELBOW = ("elbow", "-1 (q2 < 0) or +1 (int)", lambda d: d in (1, -1))


def _fmt(v: Any) -> str:
    """A parameter value for :attr:`Task.label`: numbers as ``%.6g``, pairs as ``(x, y)``."""
    if isinstance(v, (tuple, list)):
        inner = ", ".join(_fmt(x) for x in v)
        return f"({inner})" if isinstance(v, tuple) else f"[{inner}]"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _jsonable(v: Any) -> Any:
    return [_jsonable(x) for x in v] if isinstance(v, (tuple, list)) else v


@dataclass(frozen=True)
class Task:
    """Common interface of the reference tasks (frozen dataclasses; the parameters are the subclasses' fields).

    Attributes:
        name: registry key in :data:`TASKS` (class attribute).
        shift_fields: ``{parameter: kind}`` with kind in :data:`SHIFT_KINDS`: what a trial-to-trial
            reference shift may change (class attribute; see :meth:`shifted`).
        period_s: trial period ``T`` (s).
        elbow: sign of ``q2`` along the trial (``-1``: ``q2 < 0``), fixed.
    """

    name: ClassVar[str] = ""
    shift_fields: ClassVar[dict[str, str]] = {}
    _geometry: ClassVar[tuple[str, ...]] = ()  # parameters named when the task is refused
    _remedy: ClassVar[str] = ""  # what to change then

    @property
    def period_s(self) -> float:
        """Trial period ``T`` (s) (a field or a derived property of each task)."""
        raise NotImplementedError

    @property
    def elbow(self) -> int:
        """Sign of ``q2`` along the trial, fixed (a field of each task)."""
        raise NotImplementedError

    # -- the references ------------------------------------------------------------------------------
    def cartesian(self, t: Any, p: ArmParams | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired end-effector position (m), velocity (m/s), acceleration (m/s^2), each ``(..., 2)``.

        ``p`` (arm parameters) is needed by joint-space tasks only (forward kinematics)."""
        raise NotImplementedError

    def joint(self, p: ArmParams, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact joint reference ``q_d`` (rad), ``dq_d`` (rad/s), ``ddq_d`` (rad/s^2), each ``(..., 2)``."""
        raise NotImplementedError

    def check_reachable(self, p: ArmParams) -> None:
        """Raise ``ValueError`` naming the parameters unless the whole path keeps the workspace and
        singularity margins (:data:`WORKSPACE_MARGIN_M`, :data:`SINGULARITY_MARGIN`) for arm ``p``."""
        raise NotImplementedError

    # -- parameters ----------------------------------------------------------------------------------
    def _params(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}

    def to_dict(self) -> dict[str, Any]:
        """JSON-able keyword arguments (lists, not tuples): ``make_task(task.name, task.to_dict())`` rebuilds it."""
        return {k: _jsonable(v) for k, v in self._params().items()}

    @property
    def label(self) -> str:
        """The name plus the parameters that differ from the defaults, e.g. ``figure8(radius_m=0.15)``."""
        default = type(self)()._params()
        diff = [f"{k}={_fmt(v)}" for k, v in self._params().items() if v != default[k]]
        return f"{self.name}({', '.join(diff)})" if diff else self.name

    def replace(self, **changes: Any) -> Task:
        """A copy with some parameters changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def shifted(self, size: float = 1.0, centre: Any = (0.0, 0.0), period: float = 1.0) -> Task:
        """The task with its :attr:`shift_fields` changed: ``"size"`` fields times ``size``,
        ``"centre"`` fields plus ``centre`` (dx, dy) m, ``"period"`` fields times ``period``."""
        dx, dy = real_pair(centre, "centre", "finite, in metres", scalar=False, of="dx, dy")
        changes = {}
        for k, kind in self.shift_fields.items():
            v = getattr(self, k)
            changes[k] = (v[0] + dx, v[1] + dy) if kind == "centre" else v * (size if kind == "size" else period)
        return self.replace(**changes)

    def _refuse(self, what: str) -> ValueError:
        geometry = ", ".join(f"{k}={_fmt(getattr(self, k))}" for k in self._geometry)
        return ValueError(f"{self.name}: {geometry} {what}; {self._remedy}")

    def _check_sin_q2(self, sin_q2: np.ndarray, t: np.ndarray | None = None) -> None:
        """Refuse unless ``elbow sin q2 >= SINGULARITY_MARGIN`` at every sample (at times ``t``, s)."""
        margin = self.elbow * sin_q2
        if np.any(margin < SINGULARITY_MARGIN):
            i = int(np.argmin(margin))
            at = "" if t is None else f" at t = {t[i]:.4g} s"
            raise self._refuse(f"comes too close to the elbow singularity (q2 = 0 or pi): elbow sin q2 = "
                               f"{margin[i]:.3g}{at}, below the singularity margin {SINGULARITY_MARGIN} (elbow "
                               f"{self.elbow})")

    def _times(self) -> np.ndarray:
        return np.linspace(0.0, self.period_s, REACH_SAMPLES)


class CartesianTask(Task):
    """A task given in Cartesian space: joint reference by inverse kinematics on the elbow branch."""

    def joint(self, p: ArmParams, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact joint reference ``q_d`` (rad), ``dq_d`` (rad/s), ``ddq_d`` (rad/s^2), ``(..., 2)``.

        Raises ``ValueError`` if the path leaves the arm's workspace or passes a singularity.
        """
        x, dx, ddx = self.cartesian(t)
        q = inverse_kinematics(p, x, elbow=self.elbow)
        J = jacobian(p, q)
        if np.any(np.abs(np.linalg.det(J)) < 1e-9):
            raise ValueError(f"the {self.name} passes through a kinematic singularity (q2 = 0 or pi)")
        dq = np.linalg.solve(J, dx[..., None])[..., 0]
        rhs = ddx - (jacobian_dot(p, q, dq) @ dq[..., None])[..., 0]
        ddq = np.linalg.solve(J, rhs[..., None])[..., 0]
        return q, dq, ddq

    def _reach_range(self, r: np.ndarray) -> tuple[float, float]:
        """Smallest and largest distance (m) of the path from the base, from samples ``r``."""
        return float(r.min()), float(r.max())

    def check_reachable(self, p: ArmParams) -> None:
        """Raise ``ValueError`` naming the parameters unless the whole path keeps |l1 - l2| + margin <= |x|
        <= l1 + l2 - margin and |sin q2| >= :data:`SINGULARITY_MARGIN`, with q1 continuous (no wrap)."""
        t = self._times()
        x = self.cartesian(t)[0]
        lo, hi = self._reach_range(np.hypot(x[:, 0], x[:, 1]))
        inner, outer = abs(p.l1 - p.l2) + WORKSPACE_MARGIN_M, p.l1 + p.l2 - WORKSPACE_MARGIN_M
        if hi > outer or lo < inner:
            span = "the path encloses the base" if lo < 0 else f"the path spans {lo:.3f} m <= |x| <= {hi:.3f} m"
            raise self._refuse(f"leaves the workspace {inner:.3f} m <= |x| <= {outer:.3f} m (reach limits "
                               f"{abs(p.l1 - p.l2):.3f} and {p.l1 + p.l2:.3f} m less a margin of "
                               f"{WORKSPACE_MARGIN_M} m): {span}")
        r = np.array([lo, hi])  # |sin q2| is smallest at the extremes of |x|
        c2 = (r**2 - p.l1**2 - p.l2**2) / (2.0 * p.l1 * p.l2)
        self._check_sin_q2(self.elbow * np.sqrt(np.clip(1.0 - c2**2, 0.0, None)))
        q1 = inverse_kinematics(p, x, elbow=self.elbow)[:, 0]
        if np.max(np.abs(np.diff(q1))) > 1.0:
            raise self._refuse("winds around the base or crosses the -x axis behind it, where the inverse "
                               "kinematics' q1 wraps by 2 pi (the joint reference would jump)")


@dataclass(frozen=True)
class _CurveTask(CartesianTask):
    """A closed curve ``c + R u(phi)`` traced once per period by the time law (module docstring)."""

    centre_m: tuple[float, float] = (0.4, 0.4)
    radius_m: float = 0.25
    period_s: float = 2.0
    direction: int = 1
    time_law: str = "smooth"
    elbow: int = -1

    shift_fields: ClassVar[dict[str, str]] = {"radius_m": "size", "centre_m": "centre", "period_s": "period"}
    _geometry: ClassVar[tuple[str, ...]] = ("radius_m", "centre_m")
    _remedy: ClassVar[str] = "reduce radius_m or move centre_m"

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", real_pair(self.centre_m, "centre_m", "finite, in metres",
                                                       scalar=False, of="x, y"))
        object.__setattr__(self, "radius_m", real(self.radius_m, "radius_m",
                                                  "a positive finite number of metres (float)", POSITIVE))
        object.__setattr__(self, "period_s", real(self.period_s, "period_s",
                                                  "a positive finite number of seconds (float)", POSITIVE))
        object.__setattr__(self, "direction", integer(self.direction, "direction",
                                                      "+1 (counter-clockwise) or -1 (int)", lambda d: d in (1, -1)))
        if not isinstance(self.time_law, str) or self.time_law not in TIME_LAWS:
            raise ValueError(f"unknown time_law {self.time_law!r}; valid: {list(TIME_LAWS)}")
        object.__setattr__(self, "elbow", integer(self.elbow, *_ELBOW))

    def phase(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Path phase ``phi`` (rad) and its derivatives ``phi'`` (rad/s), ``phi''`` (rad/s^2)."""
        T = self.period_s
        t = np.mod(np.asarray(t, dtype=np.float64), T)
        s = t / T
        if self.time_law == "smooth":
            phi = 2 * np.pi * s**3 * (10 - 15 * s + 6 * s**2)
            dphi = 2 * np.pi * 30 * s**2 * (1 - s) ** 2 / T
            ddphi = 2 * np.pi * 60 * s * (1 - s) * (1 - 2 * s) / T**2
        else:
            phi = 2 * np.pi * s
            dphi = np.full_like(s, 2 * np.pi / T)
            ddphi = np.zeros_like(s)
        d = self.direction
        return d * phi, d * dphi, d * ddphi

    def _unit(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unit curve ``u(phi)`` and its derivatives ``u'``, ``u''`` in ``phi``, each ``(..., 2)``."""
        raise NotImplementedError

    def cartesian(self, t: Any, p: ArmParams | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired end-effector position (m), velocity (m/s), acceleration (m/s^2), ``(..., 2)``."""
        phi, dphi, ddphi = self.phase(t)
        R = self.radius_m
        u, du, ddu = self._unit(phi)
        x = np.stack([self.centre_m[0] + R * u[..., 0], self.centre_m[1] + R * u[..., 1]], axis=-1)
        dx = R * dphi[..., None] * du
        ddx = R * ddphi[..., None] * du + R * (dphi**2)[..., None] * ddu
        return x, dx, ddx


@dataclass(frozen=True)
class CircleTask(_CurveTask):
    """Circle reference of the paper's Sec. 4, ``x = c + R (cos phi, sin phi)``.

    Attributes:
        centre_m: circle centre (x, y) in m (paper: (0.4, 0.4)).
        radius_m: circle radius in m (paper: 0.25).
        period_s: trial period ``T`` in s (paper: 2).
        direction: +1 counter-clockwise (default), -1 clockwise.
        time_law: ``"smooth"`` (default) or ``"constant"`` (see module docstring).
        elbow: sign of ``q2`` in the inverse kinematics (default -1: ``q2 < 0``).
    """

    name: ClassVar[str] = "circle"

    def _unit(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, s = np.cos(phi), np.sin(phi)
        radial = np.stack([c, s], axis=-1)
        return radial, np.stack([-s, c], axis=-1), -radial

    def _reach_range(self, r: np.ndarray) -> tuple[float, float]:
        d = math.hypot(*self.centre_m)  # exact extremes; d - R < 0: the circle encloses the base
        return d - self.radius_m, d + self.radius_m


@dataclass(frozen=True)
class Figure8Task(_CurveTask):
    """Figure-eight (lemniscate of Gerono) ``x = c + R (sin phi, sin phi cos phi)``, starting at the centre.

    Attributes:
        centre_m: crossing point (x, y) in m (default (0.4, 0.4)).
        radius_m: half-width ``R`` in m (default 0.2; the figure is ``2 R`` wide and ``R`` high).
        period_s: trial period ``T`` in s (default 3; one figure eight per trial).
        direction: +1 (default: the ``+x`` lobe first, clockwise, then the ``-x`` lobe counter-clockwise)
            or -1 (the ``+x`` lobe counter-clockwise first).
        time_law: ``"smooth"`` (default) or ``"constant"`` (see module docstring).
        elbow: sign of ``q2`` in the inverse kinematics (default -1: ``q2 < 0``).
    """

    radius_m: float = 0.2
    period_s: float = 3.0

    name: ClassVar[str] = "figure8"

    def _unit(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, c, s2, c2 = np.sin(phi), np.cos(phi), np.sin(2 * phi), np.cos(2 * phi)
        return np.stack([s, 0.5 * s2], axis=-1), np.stack([c, c2], axis=-1), np.stack([-s, -2 * s2], axis=-1)


@dataclass(frozen=True)
class RoseTask(_CurveTask):
    """Rhodonea (rose) ``x = c + R cos(k phi) (cos phi, sin phi)``, starting at ``c + (R, 0)``.

    Attributes:
        centre_m: centre (x, y) in m (default (0.4, 0.4); every petal passes through it).
        radius_m: petal length ``R`` in m (default 0.15).
        period_s: trial period ``T`` in s (default 5; ``phi`` runs over ``2 pi`` per trial).
        direction: +1 counter-clockwise (default), -1 clockwise.
        time_law: ``"smooth"`` (default) or ``"constant"`` (see module docstring).
        elbow: sign of ``q2`` in the inverse kinematics (default -1: ``q2 < 0``).
        petals: ``k`` (int >= 2, default 3): ``k`` petals (each traced twice per trial) for odd ``k``,
            ``2 k`` petals (each traced once) for even ``k``.
    """

    radius_m: float = 0.15
    period_s: float = 5.0
    petals: int = 3

    name: ClassVar[str] = "rose"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "petals", integer(self.petals, "petals", "an integer >= 2 (int)", lambda k: k >= 2))

    def _unit(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self.petals
        c, s, ck, sk = np.cos(phi), np.sin(phi), np.cos(k * phi), np.sin(k * phi)
        radial, tangent = np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)
        du = -k * sk[..., None] * radial + ck[..., None] * tangent
        ddu = -(k * k + 1) * ck[..., None] * radial - 2 * k * sk[..., None] * tangent
        return ck[..., None] * radial, du, ddu


@dataclass(frozen=True)
class PickPlaceTask(CartesianTask):
    """Point-to-point cycle through waypoints: minimum-jerk moves and dwells (module docstring).

    Attributes:
        centre_m: reference point (x, y) in m (default (0.4, 0.4)); the waypoints are relative to it.
        waypoints_m: ``n >= 2`` waypoints ``(dx, dy)`` in m relative to ``centre_m``, visited in
            order from the first (where the trial starts, at rest) and back to it (default: the
            corners of a 0.3 m square, ``(0.15, -0.15), (0.15, 0.15), (-0.15, 0.15), (-0.15, -0.15)``).
        move_s: duration of each move in s (default 0.6).
        dwell_s: rest at each waypoint after arriving, in s (default 0.15; 0 allowed).
        scale: factor (dimensionless, default 1) on the waypoints' offsets from ``centre_m``: the
            cycle's size in one number (what a reference shift draws).
        elbow: sign of ``q2`` in the inverse kinematics (default -1: ``q2 < 0``).

    ``period_s`` is derived: ``n (move_s + dwell_s)`` in s (a read-only property).
    """

    centre_m: tuple[float, float] = (0.4, 0.4)
    waypoints_m: tuple[tuple[float, float], ...] = ((0.15, -0.15), (0.15, 0.15), (-0.15, 0.15), (-0.15, -0.15))
    move_s: float = 0.6
    dwell_s: float = 0.15
    elbow: int = -1
    scale: float = 1.0

    name: ClassVar[str] = "pick_place"
    #: a reference shift scales the cycle about ``centre_m``, translates it and scales its timing
    shift_fields: ClassVar[dict[str, str]] = {"scale": "size", "centre_m": "centre", "move_s": "period",
                                              "dwell_s": "period"}
    _geometry: ClassVar[tuple[str, ...]] = ("waypoints_m", "scale", "centre_m")
    _remedy: ClassVar[str] = "move centre_m, or bring waypoints_m closer to it (or reduce scale)"

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", real_pair(self.centre_m, "centre_m", "finite, in metres",
                                                       scalar=False, of="x, y"))
        w = self.waypoints_m
        if isinstance(w, np.ndarray):
            w = w.tolist()
        if not isinstance(w, (list, tuple)):
            raise SettingTypeError(f"waypoints_m must be a list of (dx, dy) pairs in metres, got {got(w)}")
        if len(w) < 2:
            raise ValueError(f"waypoints_m must hold at least 2 (dx, dy) pairs, got {w!r}")
        object.__setattr__(self, "waypoints_m", tuple(
            real_pair(v, f"waypoints_m[{i}]", "finite, in metres relative to centre_m", scalar=False, of="dx, dy")
            for i, v in enumerate(w)))
        object.__setattr__(self, "move_s", real(self.move_s, "move_s", "a positive finite number of seconds (float)",
                                                POSITIVE))
        object.__setattr__(self, "dwell_s", real(self.dwell_s, "dwell_s",
                                                 "a non-negative finite number of seconds (float)", NON_NEGATIVE))
        object.__setattr__(self, "elbow", integer(self.elbow, *_ELBOW))
        object.__setattr__(self, "scale", real(self.scale, "scale", "a positive finite factor (float)", POSITIVE))

    @property
    def period_s(self) -> float:
        """``n (move_s + dwell_s)`` (s)."""
        return len(self.waypoints_m) * (self.move_s + self.dwell_s)

    def _points(self) -> np.ndarray:
        return np.asarray(self.centre_m) + self.scale * np.asarray(self.waypoints_m)

    def cartesian(self, t: Any, p: ArmParams | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired end-effector position (m), velocity (m/s), acceleration (m/s^2), ``(..., 2)``."""
        w = self._points()
        n, m, slot = len(w), self.move_s, self.move_s + self.dwell_s
        t = np.mod(np.asarray(t, dtype=np.float64), self.period_s)
        i = np.minimum(np.floor(t / slot).astype(np.int64), n - 1)
        s = np.clip((t - i * slot) / m, 0.0, 1.0)[..., None]
        w0, step = w[i], w[(i + 1) % n] - w[i]
        x = w0 + step * (s**3 * (10 - 15 * s + 6 * s**2))
        dx = step * (30 * s**2 * (1 - s) ** 2 / m)
        ddx = step * (60 * s * (1 - s) * (1 - 2 * s) / m**2)
        return x, dx, ddx

    def _reach_range(self, r: np.ndarray) -> tuple[float, float]:
        a = self._points()
        d = np.roll(a, -1, axis=0) - a
        dd = np.maximum(np.sum(d * d, axis=1), 1e-300)
        closest = a + np.clip(-np.sum(a * d, axis=1) / dd, 0.0, 1.0)[:, None] * d  # nearest point to the base
        return min(float(r.min()), float(np.hypot(*closest.T).min())), max(float(r.max()), float(np.hypot(*a.T).max()))


@dataclass(frozen=True)
class JointMultisineTask(Task):
    """Joint-space periodic multisine about a posture, Schroeder phases, starting at rest (module docstring).

    Attributes:
        q0_rad: posture ``(q1, q2)`` in rad about which the joints move; ``q_d(0) = q0``, ``dq_d(0) = 0``
            (default (1.25, -1.4), about the circle's start posture ``(1.254, -1.405)``).
        amplitude_rad: peak ``|q_d - q0|`` per joint in rad (a number or a pair, default 0.2 each;
            0 holds the joint still).
        bandwidth_hz: highest frequency in Hz (default 1.5); harmonics ``k / T`` for
            ``k = 1 .. floor(bandwidth_hz T)`` (needs ``bandwidth_hz >= 1 / T``).
        period_s: trial period ``T`` in s (default 2; fundamental ``1 / T``).
        scale: factor (dimensionless, default 1) on ``amplitude_rad``: the peak is
            ``scale * amplitude_rad`` (what a reference shift draws).
        elbow: sign that ``q2`` keeps along the trial (default -1: ``q2 < 0``).
    """

    q0_rad: tuple[float, float] = (1.25, -1.4)
    amplitude_rad: tuple[float, float] = (0.2, 0.2)
    bandwidth_hz: float = 1.5
    period_s: float = 2.0
    elbow: int = -1
    scale: float = 1.0

    name: ClassVar[str] = "joint_multisine"
    shift_fields: ClassVar[dict[str, str]] = {"scale": "size", "period_s": "period"}
    _geometry: ClassVar[tuple[str, ...]] = ("amplitude_rad", "scale", "q0_rad")
    _remedy: ClassVar[str] = "reduce amplitude_rad or move q0_rad[1] away from q2 = 0 and pi"

    def __post_init__(self) -> None:
        object.__setattr__(self, "q0_rad", real_pair(self.q0_rad, "q0_rad", "finite, in rad", scalar=False,
                                                     of="q1, q2"))
        object.__setattr__(self, "amplitude_rad", real_pair(self.amplitude_rad, "amplitude_rad",
                                                            "non-negative and finite, in rad", NON_NEGATIVE))
        object.__setattr__(self, "period_s", real(self.period_s, "period_s",
                                                  "a positive finite number of seconds (float)", POSITIVE))
        T = self.period_s
        object.__setattr__(self, "bandwidth_hz", real(self.bandwidth_hz, "bandwidth_hz",
                                                      f"a finite frequency >= 1 / period_s = {1 / T:.6g} Hz (float)",
                                                      lambda f: math.isfinite(f) and f * T >= 1 - 1e-9))
        object.__setattr__(self, "elbow", integer(self.elbow, *_ELBOW))
        object.__setattr__(self, "scale", real(self.scale, "scale", "a non-negative finite factor (float)",
                                               NON_NEGATIVE))
        t = self._times()
        self._check_sin_q2(np.sin(self.joint(None, t)[0][:, 1]), t)

    @functools.cached_property
    def _coef(self) -> np.ndarray:
        """``(a, b, w)``, each ``(2, K)``: ``q_d - q0 = sum_k a_k sin(w_k t) + b_k (cos(w_k t) - 1)``."""
        K = int(math.floor(self.bandwidth_hz * self.period_s + 1e-9))
        k = np.arange(1, K + 1)
        w = 2 * np.pi * k / self.period_s
        phi = -np.pi * k * (k - 1) / K - np.pi * k[None, :] * np.arange(2)[:, None] / 2  # (2, K)
        a, b = np.cos(phi), np.sin(phi)
        a[:, 0] -= (a @ w) / w[0]  # dq_d(0) = 0
        coef = np.stack([a, b, np.broadcast_to(w, a.shape)])
        peak = np.max(np.abs(self._series(self._times(), 0, coef)), axis=0)
        coef[:2] *= (self.scale * np.asarray(self.amplitude_rad) / np.where(peak > 0, peak, 1.0))[:, None]
        return coef

    def _series(self, t: Any, order: int, coef: np.ndarray | None = None) -> np.ndarray:
        """``d^order/dt^order`` of ``q_d - q0`` per joint, ``(..., 2)``."""
        a, b, w = self._coef if coef is None else coef
        arg = np.mod(np.asarray(t, dtype=np.float64), self.period_s)[..., None, None] * w
        sin, cos = np.sin(arg), np.cos(arg)
        if order == 0:
            return np.sum(a * sin + b * (cos - 1), axis=-1)
        if order == 1:
            return np.sum(w * (a * cos - b * sin), axis=-1)
        return -np.sum(w * w * (a * sin + b * cos), axis=-1)

    def joint(self, p: ArmParams | None, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact joint reference ``q_d`` (rad), ``dq_d`` (rad/s), ``ddq_d`` (rad/s^2), ``(..., 2)`` (``p`` unused)."""
        return np.asarray(self.q0_rad) + self._series(t, 0), self._series(t, 1), self._series(t, 2)

    def cartesian(self, t: Any, p: ArmParams | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``FK(q_d)`` (m), ``J dq_d`` (m/s), ``J ddq_d + Jdot dq_d`` (m/s^2), ``(..., 2)``; needs ``p``."""
        if not isinstance(p, ArmParams):
            raise TypeError(f"{self.name}.cartesian(t, p) needs the arm parameters p (ArmParams) for the forward "
                            f"kinematics, got {got(p)}")
        q, dq, ddq = self.joint(p, t)
        J = jacobian(p, q)
        dx = (J @ dq[..., None])[..., 0]
        ddx = (J @ ddq[..., None] + jacobian_dot(p, q, dq) @ dq[..., None])[..., 0]
        return forward_kinematics(p, q), dx, ddx

    def check_reachable(self, p: ArmParams) -> None:
        """Raise ``ValueError`` naming the parameters unless ``elbow sin q2 >= SINGULARITY_MARGIN`` along the
        trial (the forward kinematics of any posture is inside the workspace)."""
        t = self._times()
        self._check_sin_q2(np.sin(self.joint(p, t)[0][:, 1]), t)


#: The registered tasks by name.
TASKS: dict[str, type[Task]] = {c.name: c for c in (CircleTask, Figure8Task, RoseTask, PickPlaceTask,
                                                     JointMultisineTask)}


def make_task(task: Any = "circle", kwargs: dict[str, Any] | None = None) -> Task:
    """A task from a :class:`Task` (then ``kwargs`` must be empty) or a registered name and its keyword arguments.

    Raises ``ValueError`` naming an unknown task (listing :data:`TASKS`), an unknown parameter (listing the
    valid ones) or a bad value (naming the parameter).
    """
    if isinstance(task, Task):
        if kwargs:
            raise ValueError(f"task_kwargs must be empty when task is a {type(task).__name__} instance, got "
                             f"{sorted(kwargs)}")
        return task
    if not isinstance(task, str):
        raise SettingTypeError(f"task must be a task name (str) or a Task, got {got(task)}")
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {list(TASKS)}")
    if kwargs is None:
        kwargs = {}
    if not isinstance(kwargs, dict):
        raise SettingTypeError(f"task_kwargs must be a dict of {task} parameters, got {got(kwargs)}")
    cls = TASKS[task]
    valid = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise ValueError(f"unknown {task} parameter(s) {unknown}; valid: {valid}")
    return cls(**kwargs)


def torque_peaks(task: Task, p: ArmParams, sim_dt_s: float = 1e-3) -> np.ndarray:
    """Peak ``|tau|`` per joint (N m), shape ``(2,)``, of the rigid-body inverse dynamics
    ``M(q) ddq + v(q, dq) + f(dq) + g(q)`` (:func:`dolc_gym.physics.inverse_dynamics`, friction as in ``p``)
    along the task's joint reference, sampled every ``sim_dt_s`` over one period."""
    dt = real(sim_dt_s, "sim_dt_s", "a positive finite number of seconds (float)", POSITIVE)
    t = np.arange(int(math.ceil(task.period_s / dt - 1e-9)) + 1) * dt
    return np.max(np.abs(inverse_dynamics(p, *task.joint(p, np.minimum(t, task.period_s)))), axis=0)

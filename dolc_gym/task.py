"""The circle-tracing task of Sec. 4: Cartesian reference, time laws, exact joint-space reference.

A circle of radius ``R`` (m) about ``c`` (m) is traced once per trial of period ``T`` (s),
starting at ``c + (R, 0)``. With path phase ``phi(t)``::

    x_d   = c + R (cos phi, sin phi)                                   (direction +1: counter-clockwise)
    dx_d  = R phi' (-sin phi, cos phi)
    ddx_d = R phi'' (-sin phi, cos phi) - R phi'^2 (cos phi, sin phi)

Time laws, with ``s = t / T``:

* ``"smooth"`` (default): ``phi = 2 pi (10 s^3 - 15 s^4 + 6 s^5)``, rest to rest, so an arm at rest
  at ``q_d(0)`` starts with zero error and velocity.
* ``"constant"``: ``phi = 2 pi s`` (the paper-literal constant speed ``2 pi R / T``); a resting arm
  starts with a velocity error.

The joint reference is exact: ``q_d`` by analytic inverse kinematics (elbow ``q2 < 0``),
``dq_d = J^-1 dx_d`` and ``ddq_d = J^-1 (ddx_d - Jdot dq_d)``. Times outside ``[0, T]`` wrap
periodically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._checks import POSITIVE, integer, real, real_pair
from .physics import ArmParams, inverse_kinematics, jacobian, jacobian_dot

__all__ = ["CircleTask", "TIME_LAWS"]

TIME_LAWS = ("smooth", "constant")


@dataclass(frozen=True)
class CircleTask:
    """Circle reference of the paper's Sec. 4.

    Attributes:
        centre_m: circle centre (x, y) in m.
        radius_m: circle radius in m (paper: 0.25).
        period_s: trial period ``T`` in s (paper: 2).
        direction: +1 counter-clockwise (default), -1 clockwise.
        time_law: ``"smooth"`` (default) or ``"constant"`` (see module docstring).
        elbow: sign of ``q2`` in the inverse kinematics (default -1: ``q2 < 0``).
    """

    centre_m: tuple[float, float] = (0.4, 0.4)
    radius_m: float = 0.25
    period_s: float = 2.0
    direction: int = 1
    time_law: str = "smooth"
    elbow: int = -1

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
        object.__setattr__(self, "elbow", integer(self.elbow, "elbow", "-1 (q2 < 0) or +1 (int)",
                                                  lambda d: d in (1, -1)))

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

    def cartesian(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired end-effector position (m), velocity (m/s), acceleration (m/s^2), ``(..., 2)``."""
        phi, dphi, ddphi = self.phase(t)
        R = self.radius_m
        c, s = np.cos(phi), np.sin(phi)
        x = np.stack([self.centre_m[0] + R * c, self.centre_m[1] + R * s], axis=-1)
        tangent = np.stack([-s, c], axis=-1)
        radial = np.stack([c, s], axis=-1)
        dx = R * dphi[..., None] * tangent
        ddx = R * ddphi[..., None] * tangent - R * (dphi**2)[..., None] * radial
        return x, dx, ddx

    def joint(self, p: ArmParams, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact joint reference ``q_d`` (rad), ``dq_d`` (rad/s), ``ddq_d`` (rad/s^2), ``(..., 2)``.

        Raises ``ValueError`` if the circle leaves the arm's workspace or passes a singularity.
        """
        x, dx, ddx = self.cartesian(t)
        q = inverse_kinematics(p, x, elbow=self.elbow)
        J = jacobian(p, q)
        if np.any(np.abs(np.linalg.det(J)) < 1e-9):
            raise ValueError("the circle passes through a kinematic singularity (q2 = 0 or pi)")
        dq = np.linalg.solve(J, dx[..., None])[..., 0]
        rhs = ddx - (jacobian_dot(p, q, dq) @ dq[..., None])[..., 0]
        ddq = np.linalg.solve(J, rhs[..., None])[..., 0]
        return q, dq, ddq

    def check_reachable(self, p: ArmParams) -> None:
        """Raise ``ValueError`` unless the whole circle lies inside the arm's workspace."""
        d = math.hypot(*self.centre_m)
        if d + self.radius_m >= p.l1 + p.l2 or d - self.radius_m <= abs(p.l1 - p.l2):
            raise ValueError(
                f"circle (centre {self.centre_m} m, radius {self.radius_m} m) leaves the workspace "
                f"{abs(p.l1 - p.l2):.3f} m < |x| < {p.l1 + p.l2:.3f} m"
            )

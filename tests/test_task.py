"""Tests of dolc_gym.task.CircleTask against hand-derived geometry and finite differences."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dolc_gym.physics import ArmParams, forward_kinematics, jacobian
from dolc_gym.task import CircleTask

LAWS = ("smooth", "constant")


def _interior_times(task: CircleTask, n: int = 41) -> np.ndarray:
    """Times strictly inside (0, T), away from the wrap point."""
    return np.linspace(0.01, task.period_s - 0.01, n)


# ---------------------------------------------------------------------------------------------
# 1. Defaults
# ---------------------------------------------------------------------------------------------


def test_defaults():
    """Defaults: centre (0.4, 0.4) m, radius 0.25 m, period 2 s, CCW, smooth law, elbow -1."""
    task = CircleTask()
    assert task.centre_m == (0.4, 0.4)
    assert task.radius_m == 0.25
    assert task.period_s == 2.0
    assert task.direction == 1
    assert task.time_law == "smooth"
    assert task.elbow == -1


def test_task_is_frozen_and_centre_normalised():
    """CircleTask is immutable and stores the centre as a tuple of floats."""
    task = CircleTask(centre_m=np.array([0.3, 0.5]))
    assert task.centre_m == (0.3, 0.5) and all(type(c) is float for c in task.centre_m)
    with pytest.raises(dataclasses.FrozenInstanceError):
        task.radius_m = 0.1  # type: ignore[misc]


# ---------------------------------------------------------------------------------------------
# 2. Geometry of the path
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("direction", [1, -1])
def test_start_point_and_path_on_circle(law, direction):
    """x(0) = c + (R, 0) and |x(t) - c| = R for all t (including outside [0, T])."""
    task = CircleTask(time_law=law, direction=direction)
    c, R = np.array([0.4, 0.4]), 0.25
    x0, _, _ = task.cartesian(0.0)
    np.testing.assert_allclose(x0, c + [R, 0.0], atol=1e-15)
    t = np.linspace(-1.0, 5.0, 301)
    x, _, _ = task.cartesian(t)
    assert x.shape == (301, 2)
    np.testing.assert_allclose(np.linalg.norm(x - c, axis=-1), R, rtol=1e-13)


def test_constant_law_quarter_period_points():
    """Constant law: at t = T/4 the point is c + (0, R) counter-clockwise and c - (0, R) clockwise."""
    c, R, T = np.array([0.4, 0.4]), 0.25, 2.0
    ccw, _, _ = CircleTask(time_law="constant").cartesian(T / 4)
    cw, _, _ = CircleTask(time_law="constant", direction=-1).cartesian(T / 4)
    np.testing.assert_allclose(ccw, c + [0.0, R], atol=1e-15)
    np.testing.assert_allclose(cw, c - [0.0, R], atol=1e-15)
    half, _, _ = CircleTask(time_law="constant").cartesian(T / 2)
    np.testing.assert_allclose(half, c - [R, 0.0], atol=1e-15)


def test_counter_clockwise_sense():
    """For direction +1 the angular momentum (x - c) x dx is positive, for -1 negative."""
    for direction in (1, -1):
        task = CircleTask(direction=direction)
        x, dx, _ = task.cartesian(_interior_times(task))
        r = x - np.array(task.centre_m)
        cross = r[:, 0] * dx[:, 1] - r[:, 1] * dx[:, 0]
        assert np.all(direction * cross > 0)


def test_periodic_wrap():
    """Times outside [0, T] wrap periodically: x(t + k T) = x(t)."""
    task = CircleTask(time_law="constant", period_s=1.5)
    t = np.linspace(0.0, 1.4, 15)
    for k in (-2, 1, 3):
        for a, b in zip(task.cartesian(t), task.cartesian(t + k * 1.5)):
            np.testing.assert_allclose(a, b, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# 3. Time laws
# ---------------------------------------------------------------------------------------------


def test_smooth_law_rest_to_rest():
    """Smooth law: velocity and acceleration are zero at t = 0 and at t = T."""
    task = CircleTask()
    T = task.period_s
    for t in (0.0, T):
        _, dx, ddx = task.cartesian(t)
        np.testing.assert_allclose(dx, 0.0, atol=1e-15)
        np.testing.assert_allclose(ddx, 0.0, atol=1e-15)
    # Just before the end the velocity is small but non-zero: it really goes to zero smoothly.
    _, dx, _ = task.cartesian(T - 1e-3)
    assert 0 < np.linalg.norm(dx) < 1e-4


def test_smooth_law_phase_values():
    """phi(T/2) = pi by the symmetry of 10 s^3 - 15 s^4 + 6 s^5; peak speed 1.875 x 2 pi R / T."""
    for direction in (1, -1):
        task = CircleTask(direction=direction, period_s=3.0)
        phi, dphi, ddphi = task.phase(1.5)
        assert float(phi) == pytest.approx(direction * math.pi, abs=1e-14)
        # Hand: phi' = 2 pi 30 s^2 (1 - s)^2 / T = 2 pi * 1.875 / T at s = 1/2, phi'' = 0 there.
        assert float(dphi) == pytest.approx(direction * 2 * math.pi * 1.875 / 3.0, rel=1e-14)
        assert float(ddphi) == pytest.approx(0.0, abs=1e-12)
        # Symmetry phi(T - t) = 2 pi - phi(t) (for direction +1).
        t = np.linspace(0.0, 1.5, 16)
        np.testing.assert_allclose(
            direction * (task.phase(3.0 - t[1:])[0] + task.phase(t[1:])[0]), 2 * math.pi, atol=1e-13
        )
    task = CircleTask(period_s=3.0)
    _, dx, _ = task.cartesian(1.5)
    assert np.linalg.norm(dx) == pytest.approx(1.875 * 2 * math.pi * 0.25 / 3.0, rel=1e-13)


def test_smooth_law_arc_length_is_circumference():
    """The integral of speed over one trial (Simpson's rule) equals 2 pi R; phi' >= 0."""
    task = CircleTask(radius_m=0.2, period_s=2.5)
    n = 2001  # odd number of points for composite Simpson
    t = np.linspace(0.0, task.period_s, n)
    _, dx, _ = task.cartesian(t)
    speed = np.linalg.norm(dx, axis=-1)
    h = t[1] - t[0]
    simpson = h / 3 * (speed[0] + speed[-1] + 4 * speed[1:-1:2].sum() + 2 * speed[2:-1:2].sum())
    assert simpson == pytest.approx(2 * math.pi * 0.2, rel=1e-9)
    assert np.all(task.phase(t)[1] >= 0)


def test_constant_law_speed():
    """Constant law: speed is 2 pi R / T everywhere and the acceleration is centripetal v^2 / R."""
    task = CircleTask(time_law="constant", radius_m=0.2, period_s=1.6)
    x, dx, ddx = task.cartesian(np.linspace(0.0, 3.0, 61))
    v = 2 * math.pi * 0.2 / 1.6
    np.testing.assert_allclose(np.linalg.norm(dx, axis=-1), v, rtol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(ddx, axis=-1), v**2 / 0.2, rtol=1e-13)
    # Acceleration points to the centre.
    inward = np.array(task.centre_m) - x
    cos = np.sum(inward * ddx, axis=-1) / (np.linalg.norm(inward, axis=-1) * np.linalg.norm(ddx, axis=-1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# 4. Cartesian derivatives by finite differences
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("direction", [1, -1])
def test_cartesian_derivatives_match_finite_differences(law, direction):
    """dx and ddx equal central differences in time of x and dx."""
    task = CircleTask(time_law=law, direction=direction)
    t = _interior_times(task)
    h = 1e-5
    x_p, dx_p, _ = task.cartesian(t + h)
    x_m, dx_m, _ = task.cartesian(t - h)
    _, dx, ddx = task.cartesian(t)
    np.testing.assert_allclose(dx, (x_p - x_m) / (2 * h), rtol=0, atol=1e-7)
    np.testing.assert_allclose(ddx, (dx_p - dx_m) / (2 * h), rtol=0, atol=1e-6)
    assert np.max(np.abs(ddx)) > 1.0  # non-trivial acceleration


# ---------------------------------------------------------------------------------------------
# 5. Joint-space reference
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("direction", [1, -1])
def test_joint_reference(law, direction):
    """q_d maps to x_d by FK, q2 < 0, J dq_d = dx_d, and dq_d, ddq_d match time differences."""
    p = ArmParams()
    task = CircleTask(time_law=law, direction=direction)
    t = np.linspace(0.0, task.period_s, 101)
    q, dq, ddq = task.joint(p, t)
    x, dx, _ = task.cartesian(t)
    assert q.shape == dq.shape == ddq.shape == (101, 2)
    np.testing.assert_allclose(forward_kinematics(p, q), x, atol=1e-12)
    assert np.all(q[:, 1] < 0)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", jacobian(p, q), dq), dx, atol=1e-12)
    # Finite differences in time (interior times, no wrap).
    ti = _interior_times(task)
    h = 1e-5
    q_p, dq_p, _ = task.joint(p, ti + h)
    q_m, dq_m, _ = task.joint(p, ti - h)
    _, dq_i, ddq_i = task.joint(p, ti)
    scale_v = max(1.0, np.max(np.abs(dq_i)))
    scale_a = max(1.0, np.max(np.abs(ddq_i)))
    np.testing.assert_allclose(dq_i, (q_p - q_m) / (2 * h), rtol=0, atol=1e-6 * scale_v)
    np.testing.assert_allclose(ddq_i, (dq_p - dq_m) / (2 * h), rtol=0, atol=1e-6 * scale_a)


def test_joint_reference_elbow_up():
    """With elbow = +1 the joint reference has q2 > 0 and still reproduces x_d."""
    p = ArmParams()
    task = CircleTask(elbow=1)
    t = np.linspace(0.0, 2.0, 21)
    q, _, _ = task.joint(p, t)
    assert np.all(q[:, 1] > 0)
    np.testing.assert_allclose(forward_kinematics(p, q), task.cartesian(t)[0], atol=1e-12)


def test_smooth_joint_reference_starts_and_ends_at_rest():
    """Smooth law: dq_d and ddq_d vanish at t = 0 and t = T; q_d(T) = q_d(0)."""
    p = ArmParams()
    task = CircleTask()
    q, dq, ddq = task.joint(p, np.array([0.0, task.period_s]))
    np.testing.assert_allclose(dq, 0.0, atol=1e-14)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-14)
    np.testing.assert_allclose(q[0], q[1], atol=1e-14)


# ---------------------------------------------------------------------------------------------
# 6. Validation
# ---------------------------------------------------------------------------------------------


def test_unknown_time_law_lists_valid_laws():
    """An unknown time_law raises ValueError whose message lists the valid laws."""
    with pytest.raises(ValueError) as info:
        CircleTask(time_law="trapezoid")
    msg = str(info.value)
    assert "trapezoid" in msg and "smooth" in msg and "constant" in msg


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(radius_m=0.0),
        dict(radius_m=-0.1),
        dict(radius_m=float("nan")),
        dict(period_s=0.0),
        dict(period_s=-2.0),
        dict(period_s=float("inf")),
        dict(direction=0),
        dict(direction=2),
        dict(elbow=0),
        dict(centre_m=(0.4, 0.4, 0.0)),
        dict(centre_m=(0.4,)),
        dict(centre_m=(float("nan"), 0.4)),
    ],
    ids=lambda kw: "-".join(f"{k}={v}" for k, v in kw.items()),
)
def test_invalid_arguments_raise(kwargs):
    """Non-positive radius/period, direction 0, bad elbow or a bad centre raise ValueError."""
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name.split("_")[0]):
        CircleTask(**kwargs)


def test_check_reachable():
    """check_reachable passes for the default circle and raises for circles leaving the workspace."""
    p = ArmParams()
    CircleTask().check_reachable(p)  # |c| + R = 0.816 < 1, |c| - R = 0.316 > 0
    with pytest.raises(ValueError, match="workspace"):
        CircleTask(centre_m=(0.9, 0.0), radius_m=0.3).check_reachable(p)  # 1.2 > l1 + l2
    with pytest.raises(ValueError, match="workspace"):
        CircleTask(centre_m=(0.1, 0.0), radius_m=0.2).check_reachable(p)  # encloses the base
    with pytest.raises(ValueError, match="workspace"):
        # Unequal links: inner hole of radius 0.2 m.
        CircleTask(centre_m=(0.35, 0.0), radius_m=0.2).check_reachable(ArmParams(l2=0.3))


def test_joint_reference_out_of_reach_raises():
    """joint() on a circle outside the workspace raises ValueError (from inverse kinematics)."""
    with pytest.raises(ValueError, match="reach"):
        CircleTask(centre_m=(0.9, 0.0), radius_m=0.3).joint(ArmParams(), np.linspace(0.0, 2.0, 50))

"""Tests of the task families of dolc_gym.task: exact derivatives, kinematics, periodicity, margins, registry."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dolc_gym.physics import ArmParams, forward_kinematics, inverse_kinematics, jacobian, jacobian_dot
from dolc_gym.task import (
    SHIFT_KINDS,
    TASKS,
    CircleTask,
    JointMultisineTask,
    PickPlaceTask,
    Task,
    make_task,
    torque_peaks,
)

P = ArmParams()
#: every registered task with its defaults and with one non-default setting
NON_DEFAULT = {
    "circle": {"time_law": "constant", "direction": -1, "radius_m": 0.2},
    "figure8": {"time_law": "constant", "direction": -1, "centre_m": [0.45, 0.35], "radius_m": 0.15},
    "rose": {"petals": 4, "radius_m": 0.12, "direction": -1, "period_s": 4.0},
    "pick_place": {"waypoints_m": [[0.1, 0.0], [-0.1, 0.1]], "move_s": 0.5, "dwell_s": 0.0, "scale": 1.2},
    "joint_multisine": {"q0_rad": [0.8, -2.0], "amplitude_rad": [0.3, 0.1], "bandwidth_hz": 3.0, "period_s": 2.5},
}
CASES = [(name, {}) for name in TASKS] + list(NON_DEFAULT.items())
IDS = [f"{name}-{'default' if not kw else 'other'}" for name, kw in CASES]
#: tasks starting at rest: every task under the smooth law, pick_place and joint_multisine
AT_REST = [(n, kw) for n, kw in CASES if kw.get("time_law", "smooth") == "smooth"]


def test_registry_covers_the_families():
    assert list(TASKS) == ["circle", "figure8", "rose", "pick_place", "joint_multisine"]
    assert set(NON_DEFAULT) == set(TASKS)
    for name, cls in TASKS.items():
        assert cls.name == name and issubclass(cls, Task)
        assert set(cls.shift_fields.values()) <= set(SHIFT_KINDS)


@pytest.mark.parametrize("name, kw", CASES, ids=IDS)
def test_defaults_reachable_with_margin(name, kw):
    make_task(name, kw).check_reachable(P)


# -- exact derivatives -------------------------------------------------------------------------------
def _fd_check(f, t, h, tol):
    """f(t) -> (y, dy, ddy): dy and ddy equal central differences of y and dy within tol x scale."""
    y_p, dy_p, _ = f(t + h)
    y_m, dy_m, _ = f(t - h)
    _, dy, ddy = f(t)
    np.testing.assert_allclose(dy, (y_p - y_m) / (2 * h), rtol=0, atol=tol * max(1.0, np.abs(dy).max()))
    np.testing.assert_allclose(ddy, (dy_p - dy_m) / (2 * h), rtol=0, atol=tol * max(1.0, np.abs(ddy).max()))
    assert np.abs(ddy).max() > 0.1  # a non-trivial reference


@pytest.mark.parametrize("name, kw", CASES, ids=IDS)
def test_derivatives_match_finite_differences(name, kw):
    """dq, ddq and dx, ddx equal central differences (h = 1e-6 s, tolerance 1e-5 of the peak; the
    rounding error is ~1e-16 |y| / h ~ 1e-10, the truncation error h^2 |y'| / 6 smaller still)."""
    task = make_task(name, kw)
    t = np.linspace(0.01, task.period_s - 0.01, 397) + 3.7e-4  # no sample within h of a pick_place join
    _fd_check(lambda s: task.joint(P, s), t, 1e-6, 1e-5)
    _fd_check(lambda s: task.cartesian(s, P), t, 1e-6, 1e-5)


@pytest.mark.parametrize("name, kw", CASES, ids=IDS)
def test_fk_of_joint_reference_is_cartesian_reference(name, kw):
    """FK(q_d) = x_d (1e-12 m), J dq_d = dx_d and J ddq_d + Jdot dq_d = ddx_d at every sample; elbow kept."""
    task = make_task(name, kw)
    t = np.linspace(0.0, task.period_s, 4001)
    q, dq, ddq = task.joint(P, t)
    x, dx, ddx = task.cartesian(t, P)
    assert q.shape == dq.shape == ddq.shape == x.shape == (4001, 2)
    np.testing.assert_allclose(forward_kinematics(P, q), x, rtol=0, atol=1e-12)
    J = jacobian(P, q)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", J, dq), dx, rtol=0, atol=1e-11)
    acc = np.einsum("nij,nj->ni", J, ddq) + np.einsum("nij,nj->ni", jacobian_dot(P, q, dq), dq)
    np.testing.assert_allclose(acc, ddx, rtol=0, atol=1e-10)
    assert np.all(task.elbow * np.sin(q[:, 1]) > 0)


@pytest.mark.parametrize("name, kw", CASES, ids=IDS)
def test_periodic_so_trials_chain(name, kw):
    """q, dq, ddq (and x, dx, ddx) just before t = T equal those at t = 0; t and t + k T agree."""
    task = make_task(name, kw)
    T = task.period_s
    eps = 1e-9
    for f in (lambda s: task.joint(P, s), lambda s: task.cartesian(s, P)):
        start, end = f(np.array([0.0])), f(np.array([T - eps]))
        for order, (a, b) in enumerate(zip(start, end)):
            scale = max(1.0, np.abs(f(np.linspace(0, T, 401))[min(order + 1, 2)]).max())
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * scale)
        t = np.linspace(0.0, T, 37)
        for a, b in zip(f(t), f(t + 3 * T)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name, kw", AT_REST, ids=[f"{n}-{'default' if not k else 'other'}" for n, k in AT_REST])
def test_rest_start(name, kw):
    """Smooth-law curves, pick_place and joint_multisine start at rest: dq_d(0) = 0 (and dx_d(0) = 0)."""
    task = make_task(name, kw)
    _, dq, _ = task.joint(P, 0.0)
    _, dx, _ = task.cartesian(0.0, P)
    np.testing.assert_allclose(dq, 0.0, atol=1e-13)
    np.testing.assert_allclose(dx, 0.0, atol=1e-13)


def test_constant_law_does_not_start_at_rest():
    _, dq, _ = make_task("figure8", {"time_law": "constant"}).joint(P, 0.0)
    assert np.abs(dq).max() > 0.1


# -- the paths' geometry by hand ---------------------------------------------------------------------
def test_circle_bit_identical_to_the_papers_formula():
    """x = c + R (cos phi, sin phi), phi = 2 pi (10 s^3 - 15 s^4 + 6 s^5), and its exact derivatives,
    written out as in the original CircleTask: the same floats; q_d the analytic IK and J^-1 of them."""
    task = CircleTask()
    c, R, T = (0.4, 0.4), 0.25, 2.0
    t = np.concatenate([np.arange(2001) * 1e-3, np.linspace(-3.0, 7.0, 101)])
    s = np.mod(t, T) / T
    phi = 2 * np.pi * s**3 * (10 - 15 * s + 6 * s**2)
    dphi = 2 * np.pi * 30 * s**2 * (1 - s) ** 2 / T
    ddphi = 2 * np.pi * 60 * s * (1 - s) * (1 - 2 * s) / T**2
    for a, b in zip(task.phase(t), (phi, dphi, ddphi)):
        assert np.array_equal(a, b)
    co, si = np.cos(phi), np.sin(phi)
    tangent, radial = np.stack([-si, co], axis=-1), np.stack([co, si], axis=-1)
    x = np.stack([c[0] + R * co, c[1] + R * si], axis=-1)
    dx = R * dphi[..., None] * tangent
    ddx = R * ddphi[..., None] * tangent - R * (dphi**2)[..., None] * radial
    for a, b in zip(task.cartesian(t), (x, dx, ddx)):
        assert np.array_equal(a, b)
    q = inverse_kinematics(P, x, elbow=-1)
    J = jacobian(P, q)
    dq = np.linalg.solve(J, dx[..., None])[..., 0]
    ddq = np.linalg.solve(J, (ddx - (jacobian_dot(P, q, dq) @ dq[..., None])[..., 0])[..., None])[..., 0]
    for a, b in zip(task.joint(P, t), (q, dq, ddq)):
        assert np.array_equal(a, b)


def test_figure8_and_rose_curves():
    """Gerono: (y/R)^2 = (x/R)^2 (1 - (x/R)^2) about the centre; rose: |x - c| = R |cos(k theta)| with theta
    the polar angle (mod pi); both start where stated."""
    t = np.linspace(0.0, 3.0, 301)
    f8 = make_task("figure8")
    x = (f8.cartesian(t)[0] - f8.centre_m) / f8.radius_m
    np.testing.assert_allclose(x[:, 1] ** 2, x[:, 0] ** 2 * (1 - x[:, 0] ** 2), atol=1e-13)
    np.testing.assert_allclose(f8.cartesian(0.0)[0], f8.centre_m, atol=1e-15)
    for k in (3, 4):
        rose = make_task("rose", {"petals": k})
        d = rose.cartesian(np.linspace(0.0, rose.period_s, 501))[0] - rose.centre_m
        theta = np.arctan2(d[:, 1], d[:, 0])
        np.testing.assert_allclose(np.hypot(*d.T), rose.radius_m * np.abs(np.cos(k * theta)), atol=1e-12)
        np.testing.assert_allclose(rose.cartesian(0.0)[0], np.add(rose.centre_m, (rose.radius_m, 0.0)), atol=1e-15)


def test_pick_place_minimum_jerk_and_dwell():
    """Mid-move: the midpoint at 1.875 x distance / move_s; a dwell holds the waypoint at rest; T = n (move + dwell)."""
    task = PickPlaceTask(centre_m=(0.4, 0.4), waypoints_m=[(0.1, 0.0), (-0.1, 0.0), (0.0, 0.1)], move_s=0.4,
                         dwell_s=0.2)
    assert task.period_s == pytest.approx(1.8)
    x, dx, ddx = task.cartesian(0.2)
    np.testing.assert_allclose(x, [0.4, 0.4], atol=1e-15)
    np.testing.assert_allclose(dx, [-1.875 * 0.2 / 0.4, 0.0], atol=1e-13)
    np.testing.assert_allclose(ddx, 0.0, atol=1e-12)
    x, dx, ddx = task.cartesian(np.linspace(0.41, 0.59, 7))
    np.testing.assert_allclose(x, np.broadcast_to([0.3, 0.4], x.shape), atol=1e-15)
    assert not dx.any() and not ddx.any()


def test_joint_multisine_amplitude_and_bandwidth():
    """Peak |q_d - q0| is amplitude_rad per joint; the spectrum has no line above bandwidth_hz."""
    task = JointMultisineTask(amplitude_rad=(0.3, 0.1), bandwidth_hz=3.0, period_s=2.0)
    n = 4000
    q = task.joint(P, np.arange(n) * task.period_s / n)[0] - task.q0_rad
    np.testing.assert_allclose(np.abs(q).max(axis=0), [0.3, 0.1], rtol=1e-4)
    spectrum = np.abs(np.fft.rfft(q, axis=0)) / n
    freqs = np.fft.rfftfreq(n, task.period_s / n)
    assert spectrum[freqs > 3.0 + 1e-9].max() < 1e-12
    assert np.all(spectrum[(freqs > 0) & (freqs <= 3.0)] > 1e-3)  # every harmonic 0.5 .. 3 Hz present


# -- refused tasks -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name, kw, field", [
    ("circle", {"radius_m": 0.6}, "radius_m"),
    ("figure8", {"radius_m": 0.6}, "radius_m"),
    ("rose", {"radius_m": 0.6}, "radius_m"),
    ("pick_place", {"waypoints_m": [[0.0, 0.0], [0.6, 0.0]]}, "waypoints_m"),
    ("pick_place", {"scale": 2.5}, "scale"),
])
def test_too_large_refused_naming_the_parameter(name, kw, field):
    task = make_task(name, kw)
    with pytest.raises(ValueError, match="workspace") as info:
        task.check_reachable(P)
    assert field in str(info.value) and name in str(info.value)


@pytest.mark.parametrize("name, kw", [
    ("circle", {"centre_m": [0.1, 0.0], "radius_m": 0.08}),  # passes 0.02 m from the base: |sin q2| = 0.04
    ("figure8", {"centre_m": [0.12, 0.0], "radius_m": 0.1}),
    ("rose", {"centre_m": [0.12, 0.0], "radius_m": 0.1, "petals": 4}),
    ("pick_place", {"centre_m": [0.1, 0.0], "waypoints_m": [[0.0, 0.0], [-0.08, 0.0]]}),
])
def test_cartesian_path_near_a_singularity_refused(name, kw):
    task = make_task(name, kw)
    with pytest.raises(ValueError, match="singularity") as info:
        task.check_reachable(P)
    assert "centre_m" in str(info.value)


def test_joint_multisine_through_a_singularity_refused():
    """q2 swept through 0 (or too close) is refused at construction, naming amplitude_rad."""
    with pytest.raises(ValueError, match="singularity") as info:
        make_task("joint_multisine", {"q0_rad": [1.0, -0.3], "amplitude_rad": [0.1, 0.6]})
    assert "amplitude_rad" in str(info.value)
    with pytest.raises(ValueError, match="q0_rad"):
        make_task("joint_multisine", {"q0_rad": [1.0, 0.5]})  # q2 > 0 on the elbow -1 branch
    make_task("joint_multisine", {"q0_rad": [1.0, 0.5], "elbow": 1}).check_reachable(P)


def test_path_behind_the_base_refused():
    """A path crossing the -x axis would make the IK's q1 jump by 2 pi: refused."""
    with pytest.raises(ValueError, match="wraps"):
        make_task("circle", {"centre_m": [-0.5, 0.0], "radius_m": 0.1}).check_reachable(P)


def test_existing_circle_checks_kept():
    """The circles the env accepts today stay accepted; those it refused stay refused ("workspace")."""
    for kw in ({}, {"radius_m": 0.2}, {"centre_m": (0.3, 0.5)}, {"radius_m": 0.2, "period_s": 1.6}):
        CircleTask(**kw).check_reachable(P)
    for l1 in (0.45, 0.6):
        for l2 in (0.45, 0.6):
            CircleTask().check_reachable(ArmParams(l1=l1, l2=l2))
    with pytest.raises(ValueError, match="leaves the workspace"):
        CircleTask(centre_m=(0.1, 0.0), radius_m=0.2).check_reachable(P)  # encloses the base


# -- the registry ------------------------------------------------------------------------------------
def test_make_task_errors_name_the_field():
    with pytest.raises(ValueError, match="unknown task 'spiral'.*circle.*joint_multisine"):
        make_task("spiral")
    with pytest.raises(ValueError, match=r"unknown rose parameter\(s\) \['radius'\].*radius_m.*petals"):
        make_task("rose", {"radius": 0.1})
    with pytest.raises(ValueError, match="period_s"):
        make_task("pick_place", {"period_s": 2.0})  # derived, not a parameter
    for name, kw, field in [("circle", {"radius_m": -0.1}, "radius_m"), ("rose", {"petals": 1}, "petals"),
                            ("figure8", {"time_law": "fast"}, "time_law"),
                            ("pick_place", {"waypoints_m": [[0.1, 0.0]]}, "waypoints_m"),
                            ("pick_place", {"waypoints_m": [[0.1, 0.0], [0.1, "a"]]}, r"waypoints_m\[1\]"),
                            ("pick_place", {"dwell_s": -1.0}, "dwell_s"),
                            ("joint_multisine", {"bandwidth_hz": 0.2}, "bandwidth_hz"),
                            ("joint_multisine", {"amplitude_rad": -0.1}, "amplitude_rad"),
                            ("joint_multisine", {"scale": -1.0}, "scale"), ("pick_place", {"scale": 0}, "scale"),
                            ("joint_multisine", {"period_s": True}, "period_s")]:
        with pytest.raises(ValueError, match=field):
            make_task(name, kw)
    task = CircleTask(radius_m=0.2)
    assert make_task(task) is task
    with pytest.raises(ValueError, match="task_kwargs"):
        make_task(task, {"radius_m": 0.1})
    with pytest.raises(TypeError, match="task"):
        make_task(3)


@pytest.mark.parametrize("name, kw", CASES, ids=IDS)
def test_to_dict_round_trip_and_label(name, kw):
    task = make_task(name, kw)
    d = json.loads(json.dumps(task.to_dict()))
    assert make_task(name, d) == task and make_task(name, d).label == task.label
    assert task.label == name if not kw else task.label.startswith(f"{name}(")
    assert task.replace() == task


def test_label_lists_the_changed_parameters():
    assert make_task("figure8", {"radius_m": 0.15}).label == "figure8(radius_m=0.15)"
    assert make_task("circle", {"period_s": 2.5, "centre_m": [0.4, 0.45]}).label == \
        "circle(centre_m=(0.4, 0.45), period_s=2.5)"
    assert make_task("rose", {"radius_m": 1 / 7}).label == "rose(radius_m=0.142857)"


def test_shifted_and_replace():
    task = CircleTask().shifted(size=1.1, centre=(0.01, -0.02), period=0.9)
    assert task.radius_m == pytest.approx(0.275) and task.period_s == pytest.approx(1.8)
    assert task.centre_m == pytest.approx((0.41, 0.38))
    pp = PickPlaceTask().shifted(size=0.5, centre=(0.01, 0.0), period=2.0)
    assert pp.scale == 0.5 and pp.period_s == pytest.approx(2 * PickPlaceTask().period_s)
    np.testing.assert_allclose(pp.cartesian(0.0)[0], np.add((0.41, 0.4), 0.5 * np.array(pp.waypoints_m[0])),
                               rtol=0, atol=1e-15)
    ms = JointMultisineTask().shifted(size=0.5)
    assert ms.scale == 0.5
    np.testing.assert_allclose(ms.joint(P, np.linspace(0, 2, 101))[0] - ms.q0_rad,
                               0.5 * (JointMultisineTask().joint(P, np.linspace(0, 2, 101))[0] - ms.q0_rad), atol=1e-15)
    for cls in TASKS.values():  # every "size" and "period" field is a number, every "centre" field a pair
        for f, kind in cls.shift_fields.items():
            v = getattr(cls(), f)
            assert isinstance(v, tuple) and len(v) == 2 if kind == "centre" else isinstance(v, float)
    with pytest.raises(ValueError, match="radius_m"):
        CircleTask().replace(radius_m=-1.0)


# -- torque peaks ------------------------------------------------------------------------------------
def test_torque_peaks_static_gravity_by_hand():
    """Amplitude 0: q = q0 at rest, tau = g(q0) = g ((m1 lg1 + m2 l1) c1 + m2 lg2 c12, m2 lg2 c12)."""
    q1, q2 = 1.1, -1.3
    task = JointMultisineTask(q0_rad=(q1, q2), amplitude_rad=0.0)
    m1, m2, l1, lg1, lg2, g = 10.0, 10.0, 0.5, 0.2, 0.2, 9.81
    c1, c12 = math.cos(q1), math.cos(q1 + q2)
    hand = [g * ((m1 * lg1 + m2 * l1) * c1 + m2 * lg2 * c12), g * m2 * lg2 * c12]
    np.testing.assert_allclose(torque_peaks(task, P), np.abs(hand), rtol=1e-12)


def test_torque_peaks_horizontal_one_joint_by_hand():
    """g = 0, joint 2 held (amplitude 0): tau1 = M11 ddq1 + b1 dq1, tau2 = M21 ddq1 + h dq1^2, h = m2 l1 lg2 s2."""
    p = ArmParams(g=0.0)
    task = JointMultisineTask(q0_rad=(0.3, -1.2), amplitude_rad=(0.4, 0.0))
    t = np.arange(2001) * 1e-3
    q, dq, ddq = task.joint(p, t)
    c2, s2 = math.cos(-1.2), math.sin(-1.2)
    m11 = 0.2 + 0.15 + 10 * 0.2**2 + 10 * (0.5**2 + 0.2**2 + 2 * 0.5 * 0.2 * c2)
    m21 = 0.15 + 10 * (0.2**2 + 0.5 * 0.2 * c2)
    tau1 = m11 * ddq[:, 0] + 1.5 * dq[:, 0]
    tau2 = m21 * ddq[:, 0] + 10 * 0.5 * 0.2 * s2 * dq[:, 0] ** 2
    np.testing.assert_allclose(torque_peaks(task, p), [np.abs(tau1).max(), np.abs(tau2).max()], rtol=1e-10)


@pytest.mark.parametrize("name", list(TASKS))
def test_default_torque_peaks(name):
    """Every added task's defaults stay well below 100 N m per joint (the paper's circle peaks at ~118 N m)."""
    peaks = torque_peaks(make_task(name), P)
    assert peaks.shape == (2,) and np.all(peaks > 1.0)
    assert name == "circle" or np.all(peaks < 80.0)

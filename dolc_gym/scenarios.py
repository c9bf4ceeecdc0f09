"""Named, composable disturbance scenarios (paper Sec. 2: parameter variation, nonlinearities,
unmodelled dynamics, external disturbances, sensor noise), randomised from the env's generator.

A scenario is a set of :class:`Disturbance` components, written ``"payload+coulomb"``. Each
component may draw *constants* (kept for every trial until the next seeded reset: the plant
"is maintained through operations", Assumption 1) and *per-trial* values (redrawn every trial).
Components always draw in registry order, so ``"coulomb+payload"`` equals ``"payload+coulomb"``.

===============  ====================================================  ==========================
name             what it does                                          draws
===============  ====================================================  ==========================
nominal          Table 1 only                                          nothing
reference_shift  the task's size, centre and period (the reference)    per trial
param_shift      masses, inertias, viscous friction x U(1-s, 1+s)      per trial
payload          point mass at link 2's tip, U(mass range) kg          once per seed
coulomb          Coulomb/Stribeck joint friction, scaled U(1-s, 1+s)   once per seed
external         repeating joint torque, sum of harmonics of 1/T       once per seed
nonrepeating     band-limited random joint torque, new every trial     per trial
sensor_noise     Gaussian noise on measured q; dq estimated from q     per trial
===============  ====================================================  ==========================

External torques ``tau_ext`` (N m) are *added* to the motor torque at the joints:
``M ddq + v + f + g = tau + tau_ext``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ._checks import NON_NEGATIVE, POSITIVE, SettingTypeError, integer, real, real_pair
from .io import to_jsonable
from .physics import ArmParams

__all__ = [
    "TrialContext",
    "Realisation",
    "Disturbance",
    "Nominal",
    "ReferenceShift",
    "ParamShift",
    "TipPayload",
    "CoulombFriction",
    "ExternalTorque",
    "NonRepeatingTorque",
    "SensorNoise",
    "Scenario",
    "SCENARIOS",
    "make_scenario",
]


@dataclass(frozen=True)
class TrialContext:
    """What a disturbance needs to know about the trial it is drawn for."""

    params: ArmParams  #: the arm before this scenario's changes
    period_s: float  #: trial period T (s)
    sim_dt_s: float  #: simulation step (s)
    n_steps: int  #: simulation steps per trial

    @property
    def times_s(self) -> np.ndarray:
        """Start time of each simulation step, shape ``(n_steps,)`` (s)."""
        return np.arange(self.n_steps) * self.sim_dt_s


@dataclass
class Realisation:
    """One trial's drawn plant and disturbances.

    Attributes:
        params: the true arm parameters for this trial.
        tau_ext: external joint torque per simulation step, ``(n_steps, 2)`` N m (zero-order hold).
        q_noise: additive noise on measured ``q`` at each sample, ``(n_steps + 1, 2)`` rad.
        velocity_cutoff_hz: if set, measured ``dq`` is estimated from measured ``q`` by a
            band-limited differentiator with this cutoff (Hz); otherwise ``dq`` is measured exactly.
        drawn: the random values drawn, by component name (for logs and ``info``).
    """

    params: ArmParams
    tau_ext: np.ndarray
    q_noise: np.ndarray
    velocity_cutoff_hz: float | None = None
    drawn: dict[str, Any] = field(default_factory=dict)


def _check_range(name: str, r: Any, lo: float = 0.0) -> tuple[float, float]:
    a = real_pair(r, name, f"a finite range with {lo} <= low <= high", scalar=False, of="low, high")
    if a[0] > a[1] or a[0] < lo:
        raise ValueError(f"{name} must be a finite range (low, high) with {lo} <= low <= high, got {r!r}")
    return a


def _check_pair(name: str, v: Any) -> tuple[float, float]:
    return real_pair(v, name, "non-negative and finite", NON_NEGATIVE)


def _check_spread(spread: float) -> None:
    real(spread, "spread", "a fraction in [0, 1) (float)", lambda x: 0.0 <= x < 1.0)


class Disturbance:
    """Base class of scenario components. Subclasses are frozen dataclasses."""

    name: ClassVar[str] = ""
    #: Whether the component produces time-varying torques or noise (needs per-step storage).
    time_varying: ClassVar[bool] = False
    if TYPE_CHECKING:  # what @dataclass adds to every subclass: lets mypy accept dataclasses.asdict/fields
        __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]

    def draw_constants(self, rng: np.random.Generator) -> dict[str, Any]:
        """Values drawn once per seed and kept across trials (default: none)."""
        return {}

    def check_rate(self, sim_dt_s: float) -> None:
        """Raise ``ValueError`` if a setting does not fit the simulation step ``sim_dt_s`` (s)."""

    def apply(self, real: Realisation, constants: dict[str, Any], rng: np.random.Generator,
              ctx: TrialContext) -> None:
        """Modify ``real`` in place for one trial, drawing per-trial values from ``rng``."""


@dataclass(frozen=True)
class ReferenceShift(Disturbance):
    """The task's parameters drawn anew every trial (the reference changes from trial to trial).

    Each field the task declares in ``shift_fields`` (:mod:`dolc_gym.task`) is drawn about the
    env's task: a ``"size"`` field times ``U(1 - size_spread, 1 + size_spread)``, a ``"centre"``
    field (x, y) plus ``U(-centre_m, centre_m)`` per axis (m), a ``"period"`` field times
    ``U(1 - period_spread, 1 + period_spread)``, the resulting period rounded to a whole number of
    ``period_step_s`` (default 10 ms, a whole number of control steps at every rate of the
    benchmark, so methods at different rates meet the same references; the trial length follows). A draw whose path leaves the workspace margins is drawn
    again (at most :data:`MAX_REDRAWS` times). Drawn first in a trial, from the env's generator, so
    every method meets the same reference sequence for the same seed.
    """

    name: ClassVar[str] = "reference_shift"
    size_spread: float = 0.2
    centre_m: float = 0.05
    period_spread: float = 0.2
    period_step_s: float = 0.01

    def __post_init__(self) -> None:
        for f in ("size_spread", "period_spread"):
            real(getattr(self, f), f, "a fraction in [0, 1) (float)", lambda x: 0.0 <= x < 1.0)
        real(self.centre_m, "centre_m", "a non-negative finite shift in m (float)", NON_NEGATIVE)
        real(self.period_step_s, "period_step_s", "a positive finite time in s (float)", POSITIVE)

    def check_control_step(self, control_dt_s: float) -> None:
        """Raise ``ValueError`` unless ``period_step_s`` is a whole number of control steps (s)."""
        k = round(self.period_step_s / control_dt_s)
        if k < 1 or abs(k * control_dt_s - self.period_step_s) > 1e-9 * self.period_step_s:
            raise ValueError(f"reference_shift period_step_s {self.period_step_s:g} s must be a whole number of control "
                             f"steps ({control_dt_s:g} s: sim_dt x frame_skip)")

    def shift(self, task: Any, rng: np.random.Generator, params: ArmParams) -> tuple[Any, dict]:
        """A task drawn about ``task`` (see the class docstring) and the values drawn."""
        for _ in range(MAX_REDRAWS):
            changes: dict[str, Any] = {}
            for f, kind in task.shift_fields.items():
                v = getattr(task, f)
                if kind == "size":
                    changes[f] = float(v) * rng.uniform(1.0 - self.size_spread, 1.0 + self.size_spread)
                elif kind == "centre":
                    d = rng.uniform(-self.centre_m, self.centre_m, 2)
                    changes[f] = (float(v[0] + d[0]), float(v[1] + d[1]))
                elif kind == "period":
                    x = float(v) * rng.uniform(1.0 - self.period_spread, 1.0 + self.period_spread)
                    changes[f] = max(1, round(x / self.period_step_s)) * self.period_step_s
            try:
                new = task.replace(**changes)
                new.check_reachable(params)
            except ValueError:
                continue
            return new, {"reference_shift": {"task": new.label, **to_jsonable(changes)}}
        raise ValueError(f"reference_shift: no reachable draw about {task.label} in {MAX_REDRAWS} tries; reduce "
                         "size_spread or centre_m")


#: Draws of :class:`ReferenceShift` tried before it gives up.
MAX_REDRAWS = 100


@dataclass(frozen=True)
class Nominal(Disturbance):
    """The Table 1 arm with nothing added."""

    name: ClassVar[str] = "nominal"


@dataclass(frozen=True)
class ParamShift(Disturbance):
    """Masses, inertias and viscous friction multiplied by ``U(1 - spread, 1 + spread)`` each trial."""

    name: ClassVar[str] = "param_shift"
    spread: float = 0.2
    fields: tuple[str, ...] = ("m1", "m2", "I1", "I2", "b1", "b2")

    def __post_init__(self) -> None:
        _check_spread(self.spread)
        valid = ("m1", "m2", "I1", "I2", "b1", "b2", "lg1", "lg2")
        if not isinstance(self.fields, (list, tuple)) or not self.fields \
                or not all(isinstance(f, str) for f in self.fields) or len(set(self.fields)) != len(self.fields):
            raise SettingTypeError(f"param_shift fields must be a non-empty list of distinct names from {list(valid)}, "
                                   f"got {self.fields!r}")
        bad = [f for f in self.fields if f not in valid]
        if bad:
            raise ValueError(f"param_shift cannot shift {bad}; valid fields: {list(valid)}")
        object.__setattr__(self, "fields", tuple(self.fields))

    def apply(self, real, constants, rng, ctx):
        scale = rng.uniform(1.0 - self.spread, 1.0 + self.spread, size=len(self.fields))
        changes = {f: getattr(real.params, f) * s for f, s in zip(self.fields, scale)}
        real.params = real.params.replace(**changes)
        real.drawn[self.name] = {f: float(s) for f, s in zip(self.fields, scale)}


@dataclass(frozen=True)
class TipPayload(Disturbance):
    """A point mass at link 2's tip, ``U(mass_kg_range)`` kg, drawn once per seed."""

    name: ClassVar[str] = "payload"
    mass_kg_range: tuple[float, float] = (1.0, 3.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass_kg_range", _check_range("mass_kg_range", self.mass_kg_range))

    def draw_constants(self, rng):
        return {"mass_kg": float(rng.uniform(*self.mass_kg_range))}

    def apply(self, real, constants, rng, ctx):
        real.params = real.params.with_tip_payload(constants["mass_kg"])
        real.drawn[self.name] = dict(constants)


@dataclass(frozen=True)
class CoulombFriction(Disturbance):
    """Coulomb/Stribeck joint friction (see :mod:`dolc_gym.physics`), drawn once per seed.

    Coulomb torque ``coulomb_nm * U(1 - spread, 1 + spread)`` per joint (N m), static torque
    ``stribeck_ratio`` times that, Stribeck velocity ``stribeck_velocity`` (rad/s).
    """

    name: ClassVar[str] = "coulomb"
    coulomb_nm: tuple[float, float] = (2.0, 1.0)
    stribeck_ratio: float = 1.5
    stribeck_velocity: float = 0.05
    spread: float = 0.2

    def __post_init__(self) -> None:
        object.__setattr__(self, "coulomb_nm", _check_pair("coulomb_nm", self.coulomb_nm))
        _check_spread(self.spread)
        real(self.stribeck_ratio, "stribeck_ratio", "a non-negative finite number (float)", NON_NEGATIVE)
        real(self.stribeck_velocity, "stribeck_velocity", "a positive finite velocity in rad/s (float)", POSITIVE)

    def draw_constants(self, rng):
        s = rng.uniform(1.0 - self.spread, 1.0 + self.spread, size=2)
        fc = [self.coulomb_nm[j] * float(s[j]) for j in range(2)]
        return {"coulomb_nm": fc, "static_nm": [self.stribeck_ratio * f for f in fc]}

    def apply(self, real, constants, rng, ctx):
        fc, fs = constants["coulomb_nm"], constants["static_nm"]
        real.params = real.params.replace(fc1=fc[0], fc2=fc[1], fs1=fs[0], fs2=fs[1], vs=self.stribeck_velocity)
        real.drawn[self.name] = dict(constants)


@dataclass(frozen=True)
class ExternalTorque(Disturbance):
    """Repeating joint torque ``sum_h a_jh sin(2 pi h t / T + phi_jh)``, h = 1..harmonics.

    Amplitudes ``a_jh = amplitude_nm[j] * U(0.5, 1) / h`` (N m) and phases ``U(0, 2 pi)`` are drawn
    once per seed, so the torque is identical in every trial (periodic with T).
    """

    name: ClassVar[str] = "external"
    time_varying: ClassVar[bool] = True
    amplitude_nm: tuple[float, float] = (4.0, 2.0)
    harmonics: int = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude_nm", _check_pair("amplitude_nm", self.amplitude_nm))
        integer(self.harmonics, "harmonics", "a positive integer", lambda n: n >= 1)

    def draw_constants(self, rng):
        h = np.arange(1, self.harmonics + 1)
        amp = np.asarray(self.amplitude_nm)[:, None] * rng.uniform(0.5, 1.0, size=(2, self.harmonics)) / h
        phase = rng.uniform(0.0, 2 * np.pi, size=(2, self.harmonics))
        return {"amplitude_nm": amp.tolist(), "phase_rad": phase.tolist()}

    def apply(self, real, constants, rng, ctx):
        amp, phase = np.asarray(constants["amplitude_nm"]), np.asarray(constants["phase_rad"])
        h = np.arange(1, self.harmonics + 1)
        arg = 2 * np.pi * h[None, :] * ctx.times_s[:, None] / ctx.period_s  # (n, H)
        for j in range(2):
            real.tau_ext[:, j] += np.sin(arg + phase[j][None, :]) @ amp[j]
        real.drawn[self.name] = dict(constants)


@dataclass(frozen=True)
class NonRepeatingTorque(Disturbance):
    """Band-limited Gaussian joint torque, new every trial.

    White noise through a 4th-order Butterworth low-pass at ``bandwidth_hz``, scaled so the
    stationary standard deviation is ``std_nm`` per joint (N m). One second of filter warm-up is
    drawn and discarded so every trial starts in the stationary regime.
    """

    name: ClassVar[str] = "nonrepeating"
    time_varying: ClassVar[bool] = True
    std_nm: tuple[float, float] = (2.0, 1.0)
    bandwidth_hz: float = 5.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "std_nm", _check_pair("std_nm", self.std_nm))
        real(self.bandwidth_hz, "bandwidth_hz", "a positive finite frequency in Hz (float)", POSITIVE)

    def check_rate(self, sim_dt_s: float) -> None:
        if self.bandwidth_hz >= 0.5 / sim_dt_s:
            raise ValueError(f"nonrepeating bandwidth_hz {self.bandwidth_hz} must be below Nyquist {0.5 / sim_dt_s} Hz")

    def apply(self, real, constants, rng, ctx):
        fs = 1.0 / ctx.sim_dt_s
        if self.bandwidth_hz >= 0.5 * fs:
            raise ValueError(f"nonrepeating bandwidth_hz {self.bandwidth_hz} must be below Nyquist {0.5 * fs} Hz")
        sos, gain = _lowpass(float(self.bandwidth_hz), fs)
        sos = sos.copy()  # sosfilt wants a writable buffer
        warm = int(round(fs))
        w = rng.standard_normal((warm + ctx.n_steps, 2))
        from scipy import signal  # (a second of import time: only where band-limited noise is drawn)

        y = signal.sosfilt(sos, w, axis=0)[warm:] / gain
        real.tau_ext += y * np.asarray(self.std_nm)[None, :]
        real.drawn[self.name] = {"rms_nm": np.sqrt(np.mean((y * np.asarray(self.std_nm)) ** 2, axis=0)).tolist()}


@lru_cache(maxsize=32)
def _lowpass(bandwidth_hz: float, fs: float) -> tuple[np.ndarray, float]:
    """The 4th-order Butterworth sections and their noise gain (RMS of a 20 s impulse response), designed once
    per rate: every trial of every arm uses the same (a 1024-arm reset spent 1.3 s redesigning them)."""
    from scipy import signal

    sos = signal.butter(4, bandwidth_hz, fs=fs, output="sos")
    impulse = np.zeros(20 * int(round(fs)))
    impulse[0] = 1.0
    gain = math.sqrt(float(np.sum(signal.sosfilt(sos, impulse) ** 2)))
    sos.setflags(write=False)  # shared by every caller
    return sos, gain


#: Largest measurement-noise standard deviation ``sensor_noise`` accepts (rad).
MAX_SENSOR_NOISE_RAD = 0.1


@dataclass(frozen=True)
class SensorNoise(Disturbance):
    """Gaussian noise of ``q_std_rad`` (rad) on measured ``q``; velocity estimated from it.

    The velocity seen by the feedback and the observer is then the output of the band-limited
    differentiator ``wv s / (s + wv)``, ``wv = 2 pi velocity_cutoff_hz``, applied to measured ``q``
    (Tustin). Tracking metrics always use the true positions.
    """

    name: ClassVar[str] = "sensor_noise"
    time_varying: ClassVar[bool] = True
    q_std_rad: float = 1e-4
    velocity_cutoff_hz: float = 200.0

    def __post_init__(self) -> None:
        # at most a tenth of the benchmark's 1 rad joint-error stop (a 12-bit encoder's noise is ~4e-4 rad)
        real(self.q_std_rad, "q_std_rad", f"a non-negative angle of at most {MAX_SENSOR_NOISE_RAD:g} rad (float)",
             lambda x: 0.0 <= x <= MAX_SENSOR_NOISE_RAD)
        real(self.velocity_cutoff_hz, "velocity_cutoff_hz", "a positive finite frequency in Hz (float)", POSITIVE)

    def check_rate(self, sim_dt_s: float) -> None:
        if self.velocity_cutoff_hz >= 0.5 / sim_dt_s:
            raise ValueError(f"sensor_noise velocity_cutoff_hz {self.velocity_cutoff_hz} Hz (velocity estimator) "
                             f"must be below the Nyquist frequency {0.5 / sim_dt_s:g} Hz of sim_dt {sim_dt_s:g} s")

    def apply(self, real, constants, rng, ctx):
        real.q_noise += self.q_std_rad * rng.standard_normal(real.q_noise.shape)
        real.velocity_cutoff_hz = self.velocity_cutoff_hz


#: Registry of scenario components, in the order they draw and apply.
SCENARIOS: dict[str, type[Disturbance]] = {
    cls.name: cls
    for cls in (Nominal, ReferenceShift, ParamShift, TipPayload, CoulombFriction, ExternalTorque, NonRepeatingTorque,
                SensorNoise)
}


@dataclass(frozen=True)
class Scenario:
    """A composition of disturbance components (see the module docstring)."""

    components: tuple[Disturbance, ...] = ()

    @property
    def name(self) -> str:
        """Canonical name, e.g. ``"payload+coulomb"`` (``"nominal"`` when empty)."""
        names = [c.name for c in self.components if c.name != "nominal"]
        return "+".join(names) if names else "nominal"

    @property
    def time_varying(self) -> bool:
        """Whether any component adds time-varying torque or measurement noise."""
        return any(c.time_varying for c in self.components)

    @property
    def shifts_task(self) -> bool:
        """Whether a component draws a new reference every trial (``reference_shift``)."""
        return any(isinstance(c, ReferenceShift) for c in self.components)

    def shift_task(self, task: Any, rng: np.random.Generator,
                   params: ArmParams | None = None) -> tuple[Any, dict[str, Any]]:
        """This trial's task drawn about ``task`` and the values drawn (``task`` itself without a
        ``reference_shift``)."""
        for c in self.components:
            if isinstance(c, ReferenceShift):
                return c.shift(task, rng, params if params is not None else ArmParams())
        return task, {}

    def check_rate(self, sim_dt_s: float) -> None:
        """Raise ``ValueError`` if a component's setting does not fit the simulation step (s)."""
        for c in self.components:
            c.check_rate(sim_dt_s)

    def draw_constants(self, rng: np.random.Generator) -> list[dict[str, Any]]:
        """Draw every component's once-per-seed constants, in order."""
        return [c.draw_constants(rng) for c in self.components]

    def realise(self, constants: list[dict[str, Any]], rng: np.random.Generator, ctx: TrialContext) -> Realisation:
        """Draw one trial: start from the nominal realisation and apply every component."""
        real = Realisation(
            params=ctx.params,
            tau_ext=np.zeros((ctx.n_steps, 2)),
            q_noise=np.zeros((ctx.n_steps + 1, 2)),
        )
        for comp, const in zip(self.components, constants):
            comp.apply(real, const, rng, ctx)
        if not np.all(np.isfinite(real.tau_ext)) or not np.all(np.isfinite(real.q_noise)):
            raise FloatingPointError(f"scenario {self.name!r} produced non-finite disturbances")
        return real

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """``{component name: its settings}``, JSON-serialisable."""
        return {c.name: to_jsonable(dataclasses.asdict(c), nonfinite="keep") for c in self.components}


def _component(item: str | Disturbance, params: dict[str, dict[str, Any]]) -> Disturbance:
    if isinstance(item, Disturbance):
        return item
    if not isinstance(item, str):
        raise TypeError(f"scenario components must be names or Disturbance objects, got {item!r}")
    name = item.strip()
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; valid names: {sorted(SCENARIOS)} (combine with '+')")
    kwargs = params.get(name, {})
    try:
        return SCENARIOS[name](**kwargs)
    except SettingTypeError:
        raise  # a bad value (names its field), not a bad keyword
    except TypeError as exc:
        valid = [f.name for f in dataclasses.fields(SCENARIOS[name])]
        raise TypeError(f"bad settings {kwargs!r} for scenario {name!r}; valid settings: {valid}") from exc


def make_scenario(
    spec: str | Disturbance | Scenario | Iterable[str | Disturbance] = "nominal",
    params: dict[str, dict[str, Any]] | None = None,
) -> Scenario:
    """Build a :class:`Scenario` from ``"a+b"``, a component, a list of them, or a Scenario.

    Args:
        spec: the scenario specification.
        params: optional settings per component name, e.g. ``{"payload": {"mass_kg_range": (2, 2)}}``.

    Raises:
        ValueError: an unknown name (the message lists the valid ones) or a duplicate component.
    """
    if params is not None and not isinstance(params, dict):
        raise ValueError(f"scenario_params must be a dict {{component name: settings dict}} or None, "
                         f"got {type(params).__name__}")
    params = dict(params or {})
    bad_settings = [k for k, v in params.items() if not isinstance(v, dict)]
    if bad_settings:
        raise ValueError(f"scenario_params[{bad_settings[0]!r}] must be a dict of settings, "
                         f"got {type(params[bad_settings[0]]).__name__}")
    if isinstance(spec, Scenario):
        items: list[Any] = list(spec.components)
    elif isinstance(spec, str):
        items = [s for s in spec.split("+")]
    elif isinstance(spec, Disturbance):
        items = [spec]
    elif isinstance(spec, Iterable) and not isinstance(spec, (bytes, dict)):
        items = list(spec)
    else:
        raise ValueError(f"scenario must be a name such as 'payload+coulomb' (valid components: {sorted(SCENARIOS)}), "
                         f"a Disturbance, a list of them or a Scenario, got {spec!r} ({type(spec).__name__})")
    unknown_params = set(params) - set(SCENARIOS)
    if unknown_params:
        raise ValueError(f"scenario_params names unknown scenarios {sorted(unknown_params)}; valid: {sorted(SCENARIOS)}")
    comps = [_component(i, params) for i in items]
    names = [c.name for c in comps]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"scenario lists the component {', '.join(repr(d) for d in sorted(dup))} more than once "
                         f"(in {spec!r}); each component may appear once")
    missing = set(params) - set(names)
    if missing:
        raise ValueError(f"scenario_params given for {sorted(missing)}, which the scenario {spec!r} does not use")
    order = list(SCENARIOS)
    comps.sort(key=lambda c: order.index(c.name))
    return Scenario(tuple(c for c in comps if c.name != "nominal"))

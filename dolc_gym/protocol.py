"""What a method may use of the plant: the ``hardware`` and ``sim`` protocols and the execution ledger.

The rules are stated in ``docs/protocol.md``; this module is where the code enforces them.

* ``hardware``: a method learns only from trials it executed, sees only measured signals
  (:func:`measured_info`), and cannot copy, pickle, restore or re-seed the plant or read its random
  generator or drawn realisation (each attempt raises :class:`ProtocolError`). Every trial run on
  the plant is an *execution* and is counted in the plant's :class:`ExecutionLedger`, whatever asked
  for it (a learning trial, a replay, a probing experiment).
* ``sim``: privileged copies of the plant (same realisation, same noise) are allowed; each trial
  run on a copy is still an execution and is counted on the original's ledger (``privileged``).

The evaluator (the benchmark's greedy shadow trials, never an input to a method) copies the plant
inside :func:`evaluation`: such copies are outside the protocol and their trials are *not*
executions (they get a detached ledger).

>>> sorted(PROTOCOLS), sorted(REWARD_SOURCES)
(['hardware', 'sim'], ['measured', 'true'])
"""

from __future__ import annotations

import contextlib
import copy
from contextvars import ContextVar
from typing import Any, Iterator

__all__ = ["PROTOCOLS", "DEFAULT_PROTOCOL", "REWARD_SOURCES", "ProtocolError", "ExecutionLedger",
           "TRUE_INFO_KEYS", "MEASURED_TRIAL_KEYS", "measured_info", "evaluation", "evaluation_copy",
           "in_evaluation", "refuse", "info_view", "copy_plant"]

#: The protocols (module docstring); ``hardware`` is the default of every command-line tool.
PROTOCOLS = ("hardware", "sim")
DEFAULT_PROTOCOL = "hardware"
#: Where the env's reward comes from: ``measured`` (forward kinematics of the measured joint angles,
#: the default) or ``true`` (the true tip position, privileged under sensor noise).
REWARD_SOURCES = ("measured", "true")
#: Info entries a real arm cannot measure: true joint state and tip, true lumped and external
#: disturbance, the scenario's drawn values, and the true-position trial metrics.
TRUE_INFO_KEYS = frozenset({"q", "dq", "x", "tau_d", "tau_ext", "drawn", "trial_metrics"})
#: Trial-metric entries a real arm knows at a trial's end: the stop tripped, clips engaged, samples.
MEASURED_TRIAL_KEYS = ("diverged", "ff_saturated_steps", "torque_saturated_steps", "n_samples")

_EVALUATING: ContextVar[bool] = ContextVar("dolc_gym_evaluating", default=False)


class ProtocolError(RuntimeError):
    """A method asked for something its protocol does not allow (e.g. a copy of the plant under ``hardware``)."""


def refuse(what: str) -> None:
    """Raise :class:`ProtocolError` for ``what`` under the hardware protocol (outside :func:`evaluation`)."""
    if not _EVALUATING.get():
        raise ProtocolError(f"the hardware protocol does not allow {what}: a method learns only from trials it "
                            "executed on the plant (docs/protocol.md); under protocol='sim' (--protocol sim) "
                            "privileged access is allowed and every replay is counted as an execution")


def in_evaluation() -> bool:
    """Whether the caller runs inside :func:`evaluation` (the evaluator's shadow copies)."""
    return _EVALUATING.get()


@contextlib.contextmanager
def evaluation() -> Iterator[None]:
    """The evaluator's context: plant copies made inside are shadows, outside the protocol and not counted."""
    token = _EVALUATING.set(True)
    try:
        yield
    finally:
        _EVALUATING.reset(token)


def evaluation_copy(obj: Any) -> Any:
    """``copy.deepcopy(obj)`` as the evaluator: plants inside become uncounted shadows (module docstring)."""
    with evaluation():
        return copy.deepcopy(obj)


class ExecutionLedger:
    """The executions of one plant: every trial stepped on it or on a privileged copy of it.

    Attributes:
        executions: trials executed (first step taken), privileged copies included.
        privileged: of which on copies of the plant (``sim`` protocol only).
        shadow: this is an evaluator's detached ledger (its trials are not executions).
    """

    def __init__(self, shadow: bool = False) -> None:
        self.executions = 0
        self.privileged = 0
        self.shadow = bool(shadow)

    def record(self, on_copy: bool) -> None:
        """Count one execution (on a privileged copy if ``on_copy``)."""
        self.executions += 1
        self.privileged += int(on_copy)

    def __deepcopy__(self, memo: dict) -> "ExecutionLedger":
        # a plant copied by a method still counts on the original's ledger; the evaluator's is detached
        return ExecutionLedger(shadow=True) if _EVALUATING.get() else self

    def __repr__(self) -> str:
        return f"ExecutionLedger(executions={self.executions}, privileged={self.privileged}, shadow={self.shadow})"


def measured_info(info: dict[str, Any]) -> dict[str, Any]:
    """The part of an env ``info`` a method may see under ``hardware``: every measured or commanded
    entry, without :data:`TRUE_INFO_KEYS`; at a trial's end ``trial_metrics`` holds only
    :data:`MEASURED_TRIAL_KEYS`.

    >>> v = measured_info({"q": 1, "q_meas": 2, "trial_metrics": {"cartesian_rms_m": 1e-3, "diverged": False}})
    >>> sorted(v), v["trial_metrics"]
    (['q_meas', 'trial_metrics'], {'diverged': False})
    """
    out = {k: v for k, v in info.items() if k not in TRUE_INFO_KEYS}
    m = info.get("trial_metrics")
    if m is not None:
        out["trial_metrics"] = {k: m[k] for k in MEASURED_TRIAL_KEYS if k in m}
    return out


def info_view(protocol: str):
    """What a method may see of an info dict under ``protocol``: :func:`measured_info` or everything (``sim``)."""
    return measured_info if protocol == "hardware" else (lambda info: info)


def copy_plant(plant: Any, memo: dict, hardware: bool) -> Any:
    """``__deepcopy__`` of a plant: refused under hardware (outside :func:`evaluation`), else field by field."""
    if hardware:
        refuse("copying the plant (copy.deepcopy)")
    cls = type(plant)
    new = object.__new__(cls)
    memo[id(plant)] = new
    for key, value in plant.__dict__.items():
        new.__dict__[key] = copy.deepcopy(value, memo)
    return new

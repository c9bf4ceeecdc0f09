"""Model-free gradient ILC (issue 22, item 2): the steepest-descent update from an extra experiment per
iteration, the time-reversed error fed through the plant (the experimental adjoint).

Steepest-descent (gradient) ILC [1] updates ``u_{k+1} = u_k + beta G^T e_k``, the negative gradient of
``||e||^2 / 2`` for the lifted plant ``e = (repeating part) - G u``. It needs ``G^T e_k``, and for the
causal time-invariant lifted plant (lower-triangular Toeplitz ``G``) ``G^T = J G J``, with ``J`` the
time reversal. So ``G^T e_k`` is measurable without a model [2, 3]: feed the reversed error ``J e_k``
through the plant in an extra experiment and reverse the response.

One iteration is two executed trials, each counted on the ledger like any other (``docs/protocol.md``):

* **nominal trial** ``k``: apply the memory ``u_k``, measure ``e_k`` (samples ``1..n``);
* **adjoint trial**: apply ``u_k + s J e_k`` (``s`` N m per rad, per joint), measure ``e'``. Then
  ``e_k - e' = G (s J e_k)`` (plus the noise of both trials and any non-repeating disturbance), so
  ``g = J (e_k - e') / s`` estimates ``G^T e_k``, and ``u_{k+1} = u_k + beta g``.

The step ``beta = kappa / rho`` with ``rho`` the largest gain measured so far,
``max ||G v||^2 / ||v||^2`` over the adjoint experiments ``v = s J e``: a Rayleigh quotient of
``G^T G``, a lower bound of ``||G||^2`` that the low-frequency errors of the first trials bring close
to it. Per frequency the error is multiplied by ``1 - kappa |H(w)|^2 / rho``: ``kappa = 1`` (default)
removes the component at the best-transmitted frequency in one iteration and contracts every other
one monotonically (for ``rho >= ||G||^2 / 2 * kappa``). The probe size adapts in the same way: after
the first adjoint trial ``s = probe / sqrt(rho)``, so the probe moves the error by about ``probe``
times its size (default 0.5); the first probe uses ``s = first_probe`` (N m per rad, default 30).

No model is used: no nominal inertia, no gains, no plant parameters; only the measured errors of the
trials it executed. Joints are treated as separate channels (the DOB decouples them to first order;
the coupling enters the estimate as a small error of ``G^T e``).

A trial that diverges keeps the memory and repeats its phase. The memory is ``(n, 2)``, or
``(B, n, 2)`` with a vector env (one ``rho`` and probe per arm and joint).

References:
    [1] D. H. Owens, J. J. Hatonen, S. Daley, "Robust monotone gradient-based discrete-time
        iterative learning control", Int. J. Robust Nonlinear Control 19(6), 2009: steepest-descent
        ILC and its monotone convergence.
    [2, 3] the adjoint of a causal LTI plant measured by feeding the time-reversed signal through
        it: the ILC of K. Furuta and M. Yamakita (1987) and the gradient experiments of iterative
        feedback tuning (H. Hjalmarsson et al., IEEE Control Systems 18(4), 1998).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .agent import FusedPlan, follow_reference, register
from .ilc import _TrialILC

__all__ = ["GradientILC"]

PHASES = ("nominal", "adjoint")


def _positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


@register
class GradientILC(_TrialILC):
    """Model-free steepest-descent ILC with an adjoint experiment per iteration (module docstring).

    Args:
        kappa: step as a fraction of ``1 / rho`` (the measured largest gain squared), in ``(0, 2)``.
        probe: size of the adjoint probe's effect on the error, relative to the error (after the first).
        first_probe: probe gain ``s`` of the first adjoint trial (N m per rad), before any gain is known.

    Attributes:
        phase: ``"nominal"`` or ``"adjoint"``, the role of the next trial.
        rho: per joint (per arm) the largest measured ``||G v||^2 / ||v||^2`` ((rad / N m)^2), 0 before.
    """

    key = "ilc_gradient"
    label = "model-free gradient ILC (adjoint experiment per iteration, counted)"

    def __init__(self, kappa: float = 1.0, probe: float = 0.5, first_probe: float = 30.0) -> None:
        super().__init__()
        self.kappa = _positive("kappa", kappa)
        if self.kappa >= 2.0:
            raise ValueError(f"kappa must be below 2 (monotone descent), got {kappa!r}")
        self.probe = _positive("probe", probe)
        self.first_probe = _positive("first_probe", first_probe)
        self.phase = "nominal"
        self.rho: np.ndarray | None = None  # (..., 2)
        self._e_nominal: np.ndarray | None = None  # e_k of the last nominal trial, (..., n, 2)
        self._scale: np.ndarray | None = None  # s of the current adjoint trial, (..., 1, 2)
        self._applied: np.ndarray | None = None

    # -- trial protocol -------------------------------------------------------------------------
    def _check_timing(self, timing, mismatch):
        """A new reference (``reference_shift``): the memory is resampled and the iteration starts anew,
        since an adjoint trial measures ``G^T e`` only on the reference of its nominal trial (under a
        reference redrawn every trial no pair completes, and the memory stays as it is)."""
        follow_reference(self, timing, mismatch)
        self.phase, self._e_nominal = "nominal", None

    def _prepare_trial(self) -> None:
        assert self.memory is not None
        batch = self.memory.shape[:-2]
        if self.rho is None or self.rho.shape != (*batch, 2):
            self.rho = np.zeros((*batch, 2))
        if self.phase == "adjoint" and (self._e_nominal is None or self._e_nominal.shape != self.memory.shape):
            self.phase = "nominal"  # the trial length changed (a new reference): start the iteration anew
        if self.phase == "nominal":
            self._applied = self.memory
            return
        assert self._e_nominal is not None
        known = self.rho > 0
        scale = np.where(known, self.probe / np.sqrt(np.where(known, self.rho, 1.0)), self.first_probe)
        self._scale = scale[..., None, :]
        self._applied = self.memory + self._scale * self._e_nominal[..., ::-1, :]

    def _trial_input(self) -> np.ndarray | None:
        """The memory, or the memory plus the probe in an adjoint trial (N m)."""
        return self._applied

    def fused_plan(self) -> FusedPlan | None:
        if self.memory is None or self.memory.ndim != 3 or self._applied is None:
            return None
        self._applied = np.ascontiguousarray(self._applied, dtype=np.float64)
        if self.phase == "nominal":
            self.memory = self._applied
        return FusedPlan(self._applied, log=True)

    def _update(self, u, e, de):
        if self.phase == "nominal":
            self._e_nominal = e.copy()
            self.phase = "adjoint"
            return u
        assert self._e_nominal is not None and self._scale is not None and self.rho is not None
        v = self._scale * self._e_nominal[..., ::-1, :]  # the probe applied, (..., n, 2)
        response = self._e_nominal - e  # = G v, measured
        vv = np.sum(v * v, axis=-2)
        gain = np.divide(np.sum(response * response, axis=-2), vv, out=np.zeros_like(vv), where=vv > 0)
        self.rho = np.maximum(self.rho, gain)
        gradient = response[..., ::-1, :] / self._scale  # G^T e_k = J G J e_k
        beta = np.divide(self.kappa, self.rho, out=np.zeros_like(self.rho), where=self.rho > 0)
        self.phase = "nominal"
        self._e_nominal = None
        return u + beta[..., None, :] * gradient

    # -- state ----------------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        return {"kappa": self.kappa, "probe": self.probe, "first_probe": self.first_probe}

    def state_dict(self) -> dict[str, Any]:
        state = {**super().state_dict(), "phase": self.phase}
        if self.rho is not None:
            state["rho"] = self.rho.copy()
        if self._e_nominal is not None:
            state["e_nominal"] = self._e_nominal.copy()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        phase = state.get("phase", "nominal")
        if phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {phase!r}")
        rho = state.get("rho")
        e_nom = state.get("e_nominal")
        if phase == "adjoint" and (e_nom is None or self.memory is None or np.shape(e_nom) != self.memory.shape):
            raise ValueError("an adjoint phase needs e_nominal of the memory's shape")
        if rho is not None and (self.memory is None or np.shape(rho) != (*self.memory.shape[:-2], 2)
                                or not np.all(np.asarray(rho) >= 0)):
            raise ValueError("rho must be non-negative, one per joint (and arm) of the memory")
        self.phase = phase
        self.rho = None if rho is None else np.array(rho, dtype=np.float64)
        self._e_nominal = None if e_nom is None else np.array(e_nom, dtype=np.float64)

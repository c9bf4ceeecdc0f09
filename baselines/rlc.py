"""The paper's repetitive learning controller (eq. 16-17, gain eq. 50).

Eq. (16), at the agent's control rate, with ``i`` the step index into the trial (``t = i dt``)::

    tau_l(t) = tau_l(t - T) + Kl r(t),      r = e + de   (eq. 15, from the observation)

``mode="repetitive"`` (default) is eq. (16) literally: the current trial's ``r`` enters as it is
measured, so in trial 1 (empty memory) the term is ``Kl r`` alone, and the memory slot ``i`` is
overwritten with the value just applied. ``mode="ilc"`` is the previous-trial (ILC) reading: trial
``k`` applies the memory as left by trial ``k-1`` and adds ``Kl r_k`` to it only at the trial's
end (trial 1 applies zero, as the paper's text describes its first operation).

Robustness options, off by default so the default is the paper:

* ``memory_filter_hz``: zero-phase low-pass of the memory between trials
  (:func:`baselines.filters.zero_phase_lowpass`; periodic in ``reset_mode="continuous"``).
* ``forgetting``: the memory is multiplied by ``1 - forgetting`` between trials.

Known behaviour (see ``python -m baselines.reproduce --long``): without a memory filter the
learning converges over tens of trials and then slowly diverges over hundreds, as high-frequency
error components grow; with the constant-speed law the start mismatch (arm at rest, reference
moving) makes the memory near ``t = 0`` grow every trial.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dolc_gym._checks import NON_NEGATIVE, real_pair
from dolc_gym.control import filtered_error
from dolc_gym.sim import OBS_SLICES

from .agent import (
    Agent,
    FusedPlan,
    TrialTiming,
    Variant,
    follow_reference,
    memory_state,
    register,
    restore_memory,
    trial_memory,
)
from .filters import zero_phase_lowpass

__all__ = ["RepetitiveLearningController", "MODES", "learning_law"]

MODES = ("repetitive", "ilc")


def learning_law(memory: np.ndarray, r: np.ndarray, kl: np.ndarray) -> np.ndarray:
    """The learning law of eq. (16), ``tau_l(t) = tau_l(t - T) + Kl r(t)`` (N m), as one pure update.

    ``memory`` is ``tau_l(t - T)`` (N m) and ``r`` the filtered error of eq. (15) at the same
    times, broadcast against each other and the gain ``kl`` (N m per unit of ``r``). Both
    readings use it: applied literally, sample by sample as ``r`` is measured (``mode="repetitive"``),
    or to a whole trial's memory with the previous trial's ``r`` (``mode="ilc"``).
    """
    return memory + kl * r


#: Memory-filter cutoff (Hz) of the filtered learning controller (method ``rlc_filtered``).
FILTERED_MEMORY_HZ = 20.0


@register
class RepetitiveLearningController(Agent):
    """Repetitive learning feed-forward ``tau_l`` of eq. (16); memory persists across trials.

    Args:
        kl: learning gain ``Kl`` per joint (N m per unit of ``r``); default eq. (50): (20, 20). With a
            vector env also ``(B, 2)``: one pair per arm (``B`` must equal the env's ``num_envs``).
        mode: ``"repetitive"`` (eq. 16 literally, default) or ``"ilc"`` (previous-trial update).
        memory_filter_hz: cutoff (Hz) of the zero-phase memory filter, ``None`` for none (default).
        forgetting: forgetting factor in ``[0, 1)``, default 0.
    """

    key = "rlc"
    label = "repetitive learning controller, eq. 16 applied literally (paper)"
    learns = True
    variants = {
        "rlc_ilc": Variant("repetitive learning controller, eq. 16 read as a previous-trial update (mode='ilc')",
                           {"mode": "ilc"}),
        "rlc_filtered": Variant(f"repetitive learning + {FILTERED_MEMORY_HZ:g} Hz zero-phase memory filter",
                                {"memory_filter_hz": FILTERED_MEMORY_HZ}),
    }

    def __init__(self, kl: Any = (20.0, 20.0), mode: str = "repetitive", memory_filter_hz: float | None = None,
                 forgetting: float = 0.0) -> None:
        super().__init__()
        # kl: a scalar or pair (real_pair); a (B, 2) array or list of pairs is one pair per arm (real_pair per row)
        accepts = "non-negative and finite, in N m per unit of r"
        if (isinstance(kl, np.ndarray) and kl.ndim == 2) or (isinstance(kl, (list, tuple)) and len(kl) > 0 and all(
                isinstance(row, (list, tuple)) or (isinstance(row, np.ndarray) and row.ndim == 1) for row in kl)):
            if len(kl) == 0:
                raise ValueError(f"kl must be {accepts}: a scalar, a pair or a (B, 2) array of pairs with B >= 1, "
                                 f"got shape {kl.shape}")
            kl = np.array([real_pair(row, f"kl[{b}]", accepts, NON_NEGATIVE, scalar=False, of=f"one per joint of arm {b}")
                           for b, row in enumerate(kl)])
        else:
            kl = np.array(real_pair(kl, "kl", accepts, NON_NEGATIVE))
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; valid: {list(MODES)}")
        if memory_filter_hz is not None and not (np.isfinite(memory_filter_hz) and memory_filter_hz > 0):
            raise ValueError(f"memory_filter_hz must be positive or None, got {memory_filter_hz!r}")
        if not (np.isfinite(forgetting) and 0.0 <= forgetting < 1.0):
            raise ValueError(f"forgetting must be in [0, 1), got {forgetting!r}")
        self.kl = kl
        self.mode = mode
        self.memory_filter_hz = None if memory_filter_hz is None else float(memory_filter_hz)
        self.forgetting = float(forgetting)
        self.memory: np.ndarray | None = None  # tau_l over the last trial, (n, 2) N m
        self._r: np.ndarray | None = None  # r of the current trial (ilc mode)

    @property
    def name_long(self) -> str:
        """A descriptive name including the options."""
        s = f"rlc[{self.mode}"
        if self.memory_filter_hz is not None:
            s += f", filter {self.memory_filter_hz:g} Hz"
        if self.forgetting:
            s += f", forgetting {self.forgetting:g}"
        return s + "]"

    def begin_trial(self, info: dict[str, Any]) -> None:
        """Allocate the (empty) memory on the first trial; check the timing on later ones.

        With a vector env (``info["num_envs"] = B``) the memory is ``(B, n, 2)``, one per arm.
        """
        super().begin_trial(info)
        assert self.timing is not None  # set by Agent.begin_trial
        self.memory = trial_memory(self.memory, info, self.timing.steps_per_trial)
        if self.kl.ndim == 2 and self.memory.shape[:-2] != self.kl.shape[:1]:
            arms = f"{self.memory.shape[0]} arms" if self.memory.ndim == 3 else "a single arm"
            raise ValueError(f"kl has one pair for each of {self.kl.shape[0]} arms, the env has {arms}")
        shape = self.memory.shape
        self._r = np.zeros(shape)
        self._memory_at_start = self.memory.copy()

    def _check_timing(self, timing: TrialTiming, mismatch: str) -> None:
        """A new reference resamples the memory over the phase; other settings than the memory's are
        refused (a checkpoint's: :class:`~baselines.agent.CheckpointError`): :func:`~baselines.agent.follow_reference`."""
        follow_reference(self, timing, mismatch)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """``tau_l(t) = tau_l(t - T) + Kl r(t)`` (eq. 16) or the stored memory (ilc mode), N m."""
        i = self.step_index
        if self.memory is None or self._r is None or i >= self.memory.shape[-2]:
            raise RuntimeError("act() called outside a trial or past its end; call begin_trial() first")
        r = filtered_error(obs[..., OBS_SLICES["e"]], obs[..., OBS_SLICES["de"]])  # eq. (15)
        self._r[..., i, :] = r
        self.step_index = i + 1
        if self.mode == "repetitive":
            tau = learning_law(self.memory[..., i, :], r, self.kl)
            self.memory[..., i, :] = tau
            return tau.copy()
        return self.memory[..., i, :].copy()

    def fused_plan(self) -> FusedPlan | None:
        """Vector envs: the memory as the compiled loop's table, updated there by eq. (16) (literal
        reading) or read only, with the ``r`` log for the trial-end update (``mode="ilc"``)."""
        if self.memory is None or self.memory.ndim != 3:
            return None
        self.memory = np.ascontiguousarray(self.memory, dtype=np.float64)
        if self.mode == "repetitive":
            return FusedPlan(self.memory, gain=self.kl)
        return FusedPlan(self.memory, log=True)

    def fused_replay(self, log: np.ndarray | None) -> None:
        assert self.memory is not None and self._r is not None  # a fused trial follows begin_trial
        n = self.memory.shape[-2]
        if log is not None:
            self._r[...] = filtered_error(log[:, :n, 0:2], log[:, :n, 2:4])  # eq. (15), as act() stores it
        self.step_index = n

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Close the trial: ILC update, then forgetting and memory filter (if enabled).

        An arm whose trial diverged gets back the memory it had at the trial's start: a partial
        trial would leave the time-indexed memory inconsistent.
        """
        super().end_trial(obs, info)
        assert self.memory is not None and self._r is not None and self.timing is not None  # set by begin_trial
        metrics = info.get("trial_metrics") or {}
        diverged: np.ndarray | bool = np.asarray(metrics.get("diverged", info.get("diverged", False)), dtype=bool)
        batch = self.memory.shape[:-2]
        diverged = np.broadcast_to(diverged, batch) if batch else bool(np.all(diverged))
        if self.step_index != self.memory.shape[-2] and not np.all(diverged):
            raise RuntimeError(f"trial ended after {self.step_index} of {self.memory.shape[-2]} steps; "
                               "the memory would be indexed inconsistently")
        new = self.memory
        if self.mode == "ilc":
            new = learning_law(new, self._r, self.kl if self.kl.ndim == 1 else self.kl[:, None, :])
        if self.forgetting:
            new = (1.0 - self.forgetting) * new
        if self.memory_filter_hz is not None:
            new = zero_phase_lowpass(new, self.memory_filter_hz, self.timing.control_dt_s,
                                     periodic=self.timing.reset_mode == "continuous", axis=-2)
        if np.any(diverged):
            keep = np.asarray(diverged)[..., None, None] if batch else True
            new = np.where(keep, self._memory_at_start, new)
        self.memory_restored = np.array(diverged, dtype=bool) if batch else bool(diverged)
        self.memory = new

    def config(self) -> dict[str, Any]:
        return {"kl": self.kl.tolist(), "mode": self.mode, "memory_filter_hz": self.memory_filter_hz,
                "forgetting": self.forgetting}

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), **memory_state(self.memory, self.timing)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore the memory: shape ``(n, 2)`` (or ``(B, n, 2)``) with ``n = period_s / control_dt_s``."""
        super().load_state_dict(state)
        self.memory, self.timing = restore_memory(state)

"""Non-learning feed-forward baselines."""

from __future__ import annotations

from typing import Any

import numpy as np

from dolc_gym.control import DOBConfig
from dolc_gym.sim import OBS_SLICES

from .agent import Agent, FusedPlan, Variant, refuse_new_reference, register

__all__ = ["ZeroFeedforward", "NominalFeedforward"]


@register
class ZeroFeedforward(Agent):
    """``tau_ff = 0``: feedback + DOB only, the paper's first trial (or feedback only with ``dob=False``)."""

    key = "fb_dob"
    label = "feedback + DOB, zero feed-forward"
    variants = {"fb_only": Variant("feedback only (no DOB), eq. 14", env={"dob": False})}

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Return zeros (N m), shape ``obs.shape[:-1] + (2,)``."""
        self.step_index += 1
        return np.zeros(np.shape(obs)[:-1] + (2,))

    def fused_plan(self) -> FusedPlan | None:
        """Vector envs: a zero table (no per-step work)."""
        batch = getattr(self, "_batch", None)
        if self.timing is None or batch is None:
            return None
        return FusedPlan(np.zeros((batch, self.timing.steps_per_trial, 2)))

    def begin_trial(self, info: dict[str, Any]) -> None:
        super().begin_trial(info)
        self._batch = info.get("num_envs")

    def fused_replay(self, log: np.ndarray | None) -> None:
        assert self.timing is not None  # a fused trial follows begin_trial
        self.step_index = self.timing.steps_per_trial


@register
class NominalFeedforward(Agent):
    """Nominal-model feed-forward ``tau_ff = Mn ddq_d + Bn dq_d`` (eq. 12 without ``tau_d~``).

    The desired accelerations are given at construction (:meth:`from_env` samples them from the
    env's exact reference at the agent's steps); ``dq_d`` is read from the observation.

    Args:
        ddq_d: desired joint accelerations at each agent step, ``(n, 2)`` rad/s^2.
        nominal_inertia, nominal_damping: ``Mn`` (kg m^2), ``Bn`` (N m s/rad); defaults eq. (48).
    """

    key = "nominal_ff"
    label = "the nominal model's inverse dynamics of the reference as feed-forward (no learning)"
    needs_env = True

    def __init__(self, ddq_d: Any, nominal_inertia=(1.0, 0.4), nominal_damping=(1.0, 1.0)) -> None:
        super().__init__()
        cfg = DOBConfig(nominal_inertia=nominal_inertia, nominal_damping=nominal_damping)
        self.mn = np.asarray(cfg.nominal_inertia)
        self.bn = np.asarray(cfg.nominal_damping)
        self.ddq_d = np.asarray(ddq_d, dtype=np.float64)
        if self.ddq_d.ndim != 2 or self.ddq_d.shape[1] != 2:
            raise ValueError(f"ddq_d must have shape (n, 2), got {self.ddq_d.shape}")

    @classmethod
    def from_env(cls, env, **kwargs) -> "NominalFeedforward":
        """Build from an env's exact reference, sampled at its agent steps; ``Mn``, ``Bn`` from its DOB."""
        u = env.unwrapped
        kwargs.setdefault("nominal_inertia", u.dob_config.nominal_inertia)
        kwargs.setdefault("nominal_damping", u.dob_config.nominal_damping)
        agent = cls(u.reference["ddq_d"][:-1:u.frame_skip], **kwargs)
        agent.task_label = u.task.label  # the reference it is built for
        return agent

    def begin_trial(self, info):
        refuse_new_reference(self, info)
        super().begin_trial(info)
        if self.timing.steps_per_trial != len(self.ddq_d):
            raise ValueError(f"ddq_d has {len(self.ddq_d)} steps, the env's trial has {self.timing.steps_per_trial}")

    def act(self, obs, info):
        """``Mn ddq_d + Bn dq_d`` at the current step (N m)."""
        i = self.step_index
        self.step_index += 1
        return self.mn * self.ddq_d[i] + self.bn * obs[..., OBS_SLICES["dq_d"]]

    def config(self):
        return {"ddq_d": self.ddq_d.tolist(), "nominal_inertia": self.mn.tolist(), "nominal_damping": self.bn.tolist()}

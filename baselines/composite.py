"""Composite agents: several batched learners side by side on one vector env, one group of arms each.

:class:`ArmGroups` lets the convergence atlas (``dolc-atlas``) run learners of different laws, gains
and memory filters in one native vector env; :class:`PerArmPDILC` gives every arm of a batch its
own PD-type ILC gains.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .agent import Agent, FusedPlan
from .ilc import PDTypeILC

__all__ = ["ArmGroups", "PerArmPDILC"]


class PerArmPDILC(PDTypeILC):
    """:class:`~baselines.ilc.PDTypeILC` with one ``(Lp, Ld)`` pair per arm of a batch (``(B, 2)`` each)."""

    def __init__(self, lp: np.ndarray, ld: np.ndarray, lead: int, q_cutoff_hz: float | None) -> None:
        super().__init__(lead=lead, q_cutoff_hz=q_cutoff_hz)
        self.lp = np.asarray(lp, dtype=np.float64)[:, None, :]  # (B, 1, 2): broadcasts over the trial's steps
        self.ld = np.asarray(ld, dtype=np.float64)[:, None, :]


class ArmGroups(Agent):
    """Several batched learners side by side on one vector env: learner ``g`` acts on the arms ``sl_g``.

    Also records the joint error ``e`` of every step to find, at each trial's end, the dominant
    frequency of each arm's error (:attr:`dominant_hz`, one ``(B,)`` array per trial). Arms whose
    trial has ended (non-finite state: frozen by the env) get a zero action, which the env ignores.
    """

    name = "arm_groups"

    def __init__(self, agents: list[tuple[Any, slice]], num_arms: int) -> None:
        super().__init__()
        self.groups = agents
        self.num_arms = int(num_arms)
        self.dominant_hz: list[np.ndarray] = []
        self._e: np.ndarray | None = None

    def begin_trial(self, info: dict[str, Any]) -> None:
        super().begin_trial(info)
        for agent, sl in self.groups:
            agent.begin_trial(dict(info, num_envs=sl.stop - sl.start))
        n = self.timing.steps_per_trial
        if self._e is None or self._e.shape[1] != n:
            self._e = np.zeros((self.num_arms, n, 2))
        self._out = np.zeros((self.num_arms, 2))
        self._frozen = np.zeros(self.num_arms, dtype=bool)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        i = self.step_index
        self._e[:, i] = obs[:, 0:2]
        self.step_index = i + 1
        out = self._out
        for agent, sl in self.groups:
            out[sl] = agent.act(obs[sl], info)
        d = info.get("diverged")
        if d is not None and d.any():
            self._frozen |= d
        if self._frozen.any():
            out[self._frozen] = 0.0
        return out

    def fused_plan(self) -> FusedPlan | None:
        """The groups' plans side by side: one table of every arm (the learning controllers' rows
        updated by eq. 16 in the compiled loop, with their gains; the others' read, gain 0, which
        leaves them bit for bit as they are), and the error log (for the dominant frequency and the
        ILC laws). ``None`` if a group has no fused path."""
        plans = [agent.fused_plan() for agent, _ in self.groups]
        if any(p is None for p in plans) or self.timing is None:
            return None
        table = np.empty((self.num_arms, self.timing.steps_per_trial, 2))
        gain = np.zeros((self.num_arms, 2))
        literal = False
        for plan, (_, sl) in zip(plans, self.groups):
            assert plan is not None
            table[sl] = plan.table
            if plan.gain is not None:
                gain[sl] = np.broadcast_to(plan.gain, (sl.stop - sl.start, 2))
                literal = True
        self._plans = plans
        self._table = table
        return FusedPlan(table, gain=gain if literal else None, log=True)

    def fused_replay(self, log: np.ndarray | None) -> None:
        assert log is not None and self._e is not None and self.timing is not None
        n = self.timing.steps_per_trial
        for plan, (agent, sl) in zip(self._plans, self.groups):
            if plan.gain is not None:
                plan.table[...] = self._table[sl]  # the memory learned in the compiled loop
            agent.fused_replay(log[sl] if plan.log else None)
        self._e[...] = log[:, :n, 0:2]  # samples 0..n-1, as act() records them
        self.step_index = n

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        super().end_trial(obs, info)
        m = info.get("trial_metrics") or {}
        restored = np.zeros(self.num_arms, dtype=bool)
        for agent, sl in self.groups:
            sub = {k: (v[sl] if np.ndim(v) >= 1 else v) for k, v in m.items()}
            sub_info = dict(info, trial_metrics=sub)
            if np.ndim(info.get("diverged")) >= 1:
                sub_info["diverged"] = info["diverged"][sl]
            agent.end_trial(obs[sl], sub_info)
            restored[sl] = np.broadcast_to(np.asarray(agent.memory_restored, dtype=bool), (sl.stop - sl.start,))
        self.memory_restored = restored
        power = np.sum(np.abs(np.fft.rfft(self._e, axis=1)) ** 2, axis=2)  # (B, n/2 + 1)
        self.dominant_hz.append((1 + np.argmax(power[:, 1:], axis=1)) / self.timing.period_s)

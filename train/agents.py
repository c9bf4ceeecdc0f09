"""Trained SB3 residual policies (and the hybrid over the learning controller) as baselines agents.

:class:`ResidualPolicyAgent` implements the :class:`baselines.agent.Agent` protocol, so
:func:`baselines.runner.run_trials` and the benchmark run it beside every other controller on the
bare env (no wrapper)::

    agent = ResidualPolicyAgent.load("runs/nominal__sac__feedback__0__...")
    log = run_trials(env, agent, 10, seed=10_000)

It computes exactly what :class:`train.wrappers.ResidualWrapper` applies during training:
``tau_ff = tau_base + residual_scale_nm * clip(pi(obs), -1, 1)`` with ``pi`` the deterministic
policy (SAC: ``tanh`` of the mean; TD3: the actor; PPO: the Gaussian mean, clipped).
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch.nn as nn

from baselines.agent import Agent, CheckpointError
from baselines.rlc import RepetitiveLearningController

from .config import algo_class
from .wrappers import BASES, DEFAULT_RESIDUAL_SCALE_NM, policy_observation, residual_torque, scale_pair

__all__ = ["FrozenLearner", "ResidualPolicyAgent", "zero_init_last_layer", "last_policy_layer"]

MODEL_FILE = "model.zip"
BASE_FILE = "base_rlc.npz"
AGENT_FILE = "agent.json"


def last_policy_layer(model) -> nn.Linear:
    """The linear layer producing the policy's action mean: SAC/TD3 ``actor.mu``, PPO ``action_net``."""
    policy = model.policy
    module = policy.action_net if hasattr(policy, "action_net") else policy.actor.mu
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    if not linears:
        raise ValueError(f"no linear output layer found in {type(policy).__name__}")
    return linears[-1]


def zero_init_last_layer(model) -> None:
    """Zero the weights and bias of the action-mean layer, so the deterministic action is 0.

    Then ``tanh(0) = 0`` (SAC, TD3) and the Gaussian mean is 0 (PPO): the residual is exactly zero
    and the policy is exactly the base controller. TD3's target actor is synchronised. Exploration
    (SAC's sampled actions, TD3's action noise, PPO's Gaussian, and the uniform actions of the
    ``learning_starts`` warm-up) still perturbs the trials *during* training.
    """
    layer = last_policy_layer(model)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    if getattr(model, "actor_target", None) is not None:
        model.actor_target.load_state_dict(model.actor.state_dict())


class FrozenLearner(Agent):
    """A learning agent restored to a fixed state at the start of every trial.

    Within a trial the agent acts as it would (the repetitive controller still applies
    ``memory + Kl r``), but nothing it learns carries over: every evaluation trial measures the
    same trained controller.

    Args:
        agent: the agent to freeze, in the state to keep.
    """

    def __init__(self, agent: Agent) -> None:
        super().__init__()
        self.agent = agent
        self.name = f"frozen_{agent.name}"
        self._state = copy.deepcopy(agent.state_dict())

    def begin_trial(self, info: dict[str, Any]) -> None:
        """Restore the frozen state, then start the trial."""
        super().begin_trial(info)
        self.agent.load_state_dict(copy.deepcopy(self._state))
        self.agent.begin_trial(info)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """The wrapped agent's feed-forward (N m, ``(2,)``)."""
        self.step_index += 1
        return self.agent.act(obs, info)

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Let the wrapped agent close its trial (its update is discarded at the next start)."""
        super().end_trial(obs, info)
        self.agent.end_trial(obs, info)


class ResidualPolicyAgent(Agent):
    """A frozen SB3 residual policy over a base controller, as a :class:`baselines.agent.Agent`.

    Args:
        model: a trained SB3 model (SAC, TD3 or PPO) whose observation is
            :func:`train.wrappers.policy_observation` of the env observation.
        base: ``"feedback"`` or ``"rlc"``.
        residual_scale_nm: N m per unit action, ``(2,)``; must match training.
        include_reference, normalize_obs: the observation settings of training.
        base_agent: the base repetitive learning controller (``base="rlc"``).
        freeze_base: restore the base controller's state at every trial start (see
            :class:`FrozenLearner`); ``False`` lets it keep learning across trials.

    Attributes:
        clipped_steps: agent steps whose policy output was outside [-1, 1] (never for SB3's
            ``predict``, which squashes or clips; counted for safety).
    """

    name = "rl_residual"

    def __init__(self, model, base: str = "feedback", residual_scale_nm: Any = DEFAULT_RESIDUAL_SCALE_NM,
                 include_reference: bool = True, normalize_obs: bool = True,
                 base_agent: RepetitiveLearningController | None = None, freeze_base: bool = True) -> None:
        super().__init__()
        if base not in BASES:
            raise ValueError(f"unknown base {base!r}; valid: {list(BASES)}")
        if (base == "rlc") != (base_agent is not None):
            raise ValueError("base='rlc' needs a base_agent, base='feedback' takes none")
        self.model = model
        self.base = base
        self.residual_scale_nm = scale_pair(residual_scale_nm, "residual_scale_nm")
        self.include_reference = bool(include_reference)
        self.normalize_obs = bool(normalize_obs)
        self.freeze_base = bool(freeze_base)
        self.base_agent: Agent | None = None
        if base_agent is not None:
            self.base_agent = FrozenLearner(base_agent) if freeze_base else base_agent
        self.name = f"{type(model).__name__.lower()}_residual_{base}"
        self.clipped_steps = 0

    def begin_trial(self, info: dict[str, Any]) -> None:
        """Start a trial (and the base controller's)."""
        super().begin_trial(info)
        if self.base_agent is not None:
            self.base_agent.begin_trial(info)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """``tau_base + residual_scale_nm * clip(pi(obs))`` (N m, ``(2,)``), ``pi`` deterministic."""
        self.step_index += 1
        a, _ = self.model.predict(policy_observation(obs, self.include_reference, self.normalize_obs),
                                  deterministic=True)
        tau_res, _, clipped = residual_torque(a, self.residual_scale_nm)
        self.clipped_steps += int(clipped.any())
        tau_base = self.base_agent.act(obs, info) if self.base_agent is not None else np.zeros(2)
        return tau_base + tau_res

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Close the trial (the base controller updates its memory unless frozen)."""
        super().end_trial(obs, info)
        if self.base_agent is not None:
            self.base_agent.end_trial(obs, info)

    def config(self) -> dict[str, Any]:
        """The adapter settings written to ``agent.json`` (the model and base live in their own files)."""
        return {"algo": type(self.model).__name__.lower(), "base": self.base,
                "residual_scale_nm": self.residual_scale_nm.tolist(), "include_reference": self.include_reference,
                "normalize_obs": self.normalize_obs}

    # -- files: a run directory ----------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write ``model.zip``, ``agent.json`` and (hybrid) ``base_rlc.npz`` into directory ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.model.save(path / MODEL_FILE)
        if self.base_agent is not None:
            inner = self.base_agent.agent if isinstance(self.base_agent, FrozenLearner) else self.base_agent
            if isinstance(self.base_agent, FrozenLearner):  # save the frozen state, not the last trial's
                inner = copy.deepcopy(inner)
                inner.load_state_dict(copy.deepcopy(self.base_agent._state))
            inner.save(path / BASE_FILE)
        (path / AGENT_FILE).write_text(json.dumps(self.config(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, freeze_base: bool = True) -> "ResidualPolicyAgent":
        """Rebuild from a run directory written by :func:`train.residual.train` or :meth:`save`.

        Raises:
            CheckpointError: missing or inconsistent files.
        """
        path = Path(path)
        try:
            cfg = json.loads((path / AGENT_FILE).read_text())
        except FileNotFoundError:
            raise CheckpointError(f"{path}: no {AGENT_FILE}; not a residual-policy run directory") from None
        except json.JSONDecodeError as exc:
            raise CheckpointError(f"{path / AGENT_FILE}: corrupt ({exc})") from exc
        try:
            model = algo_class(cfg["algo"]).load(path / MODEL_FILE, device="cpu")
        except FileNotFoundError:
            raise CheckpointError(f"{path}: no {MODEL_FILE}") from None
        base_agent = None
        if cfg["base"] == "rlc":
            if not (path / BASE_FILE).exists():
                raise CheckpointError(f"{path}: base='rlc' but no {BASE_FILE}")
            base_agent = RepetitiveLearningController.load(path / BASE_FILE)
        expected = (14 if cfg["include_reference"] else 10,)
        if model.observation_space.shape != expected:
            raise CheckpointError(f"{path}: policy observation {model.observation_space.shape} does not match "
                                  f"include_reference={cfg['include_reference']} ({expected})")
        return cls(model, cfg["base"], cfg["residual_scale_nm"], cfg["include_reference"], cfg["normalize_obs"],
                   base_agent=base_agent, freeze_base=freeze_base)

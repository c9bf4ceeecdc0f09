"""Start a residual policy at its base controller, in the project's trainer and in rl-baselines3-zoo.

:class:`ResidualStart` is an SB3 callback (the hyperparameter files list it under the zoo key
``callback``, so ``python -m rl_zoo3.train`` applies it too). Before the first action of the
first ``learn()`` it

1. **zero-initialises the action-mean layer** (SAC/TQC/CrossQ/TD3 ``actor.mu``, PPO
   ``action_net``; TD3's target actor synchronised), so the deterministic policy is the base
   controller exactly (``tanh(0) = 0``, Gaussian mean 0);
2. **sets a small initial exploration** ``initial_std`` (in normalised action units, i.e. times
   ``residual_scale_nm`` in N m): SAC/TQC/CrossQ without gSDE get a zero-weight ``log_std`` layer
   with bias ``log(initial_std)`` (SB3's default initialisation gives std ~ 1 before ``tanh``:
   nearly uniform residuals of the full scale); with gSDE and for PPO the ``log_std`` parameter is
   set to ``log(initial_std)``;
3. **replaces SB3's uniform warm-up** (``learning_starts``: ``OffPolicyAlgorithm._sample_action``
   draws ``action_space.sample()``, i.e. uniform residual torques over the whole scale) by the
   policy itself: during ``learning_starts`` the action is the policy's own sample (SAC-type: zero
   mean plus its small Gaussian; TD3: zero plus the configured action noise), as after the
   warm-up. Nothing is learnt during the warm-up (SB3 starts ``train()`` only after it), so the
   warm-up trials are the base controller plus small Gaussian noise: with no noise, bit for bit
   the base's trials (tested).

It also hands the deterministic policy to the residual envs (:meth:`train.wrappers.ResidualWrapper.attach_policy`)
for their noise-free replays (``base_learning: greedy`` or ``alone``) and its ``freeze`` for the snapshot gate.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from stable_baselines3.common.callbacks import BaseCallback

__all__ = ["ResidualStart", "FrozenPolicy", "last_policy_layer", "zero_init_last_layer", "set_initial_std", "start_residual"]

_STARTED = "_residual_started"


def last_policy_layer(model) -> nn.Linear:
    """The linear layer producing the policy's action mean: SAC/TD3/TQC/CrossQ ``actor.mu``, PPO ``action_net``."""
    policy = model.policy
    module = policy.action_net if hasattr(policy, "action_net") else policy.actor.mu
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    if not linears:
        raise ValueError(f"no linear output layer found in {type(policy).__name__}")
    return linears[-1]


def zero_init_last_layer(model) -> None:
    """Zero the weights and bias of the action-mean layer, so the deterministic action is 0.

    Then ``tanh(0) = 0`` (SAC, TD3, TQC, CrossQ) and the Gaussian mean is 0 (PPO): the residual is
    exactly zero and the policy is exactly the base controller. TD3's target actor is synchronised.
    """
    layer = last_policy_layer(model)
    with torch.no_grad():
        nn.init.zeros_(layer.weight)
        nn.init.zeros_(layer.bias)
    if getattr(model, "actor_target", None) is not None:
        model.actor_target.load_state_dict(model.actor.state_dict())


def set_initial_std(model, initial_std: float) -> None:
    """Exploration std ``initial_std`` (normalised units) at the start (see the module docstring)."""
    if not (isinstance(initial_std, (int, float)) and not isinstance(initial_std, bool)
            and math.isfinite(initial_std) and initial_std > 0):
        raise ValueError(f"initial_std must be a positive number, got {initial_std!r}")
    log_std = math.log(float(initial_std))
    policy = model.policy
    with torch.no_grad():
        if hasattr(policy, "action_net"):  # PPO / A2C: a state-independent log_std parameter
            policy.log_std.fill_(log_std)
            return
        actor = getattr(policy, "actor", None)
        if actor is None or not hasattr(actor, "log_std"):
            raise ValueError(f"{type(policy).__name__} has no exploration std to set (TD3: use action noise)")
        if isinstance(actor.log_std, nn.Linear):  # SAC-type without gSDE: log_std = W h + b
            nn.init.zeros_(actor.log_std.weight)
            actor.log_std.bias.fill_(log_std)
        else:  # gSDE: the log_std parameter of the noise matrix
            actor.log_std.fill_(log_std)
            actor.reset_noise()


def _policy_warmup(model):
    """``_sample_action`` that acts with the policy during ``learning_starts`` (never uniform)."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    def sample_action(learning_starts: int, action_noise: Any = None, n_envs: int = 1):
        return OffPolicyAlgorithm._sample_action(model, 0, action_noise, n_envs)

    return sample_action


def start_residual(model, zero_init: bool = True, initial_std: float | None = None) -> None:
    """Steps 1-2 of :class:`ResidualStart` on ``model``, once (later calls do nothing)."""
    if getattr(model.policy, _STARTED, False):
        return
    if zero_init:
        zero_init_last_layer(model)
    if initial_std is not None:
        set_initial_std(model, initial_std)
    setattr(model.policy, _STARTED, True)


class ResidualStart(BaseCallback):
    """Start the residual at its base (module docstring); list it under ``callback`` in the YAML.

    Args:
        zero_init: zero the action-mean layer (the policy starts as the base controller).
        initial_std: initial exploration std in normalised action units (``None``: SB3's own
            initialisation); not for TD3, which explores with ``noise_type``/``noise_std``.
        warmup: ``"policy"`` (act with the policy during ``learning_starts``) or ``"uniform"``
            (SB3's uniform random actions, for comparison).
    """

    def __init__(self, zero_init: bool = True, initial_std: float | None = 0.05, warmup: str = "policy",
                 verbose: int = 0) -> None:
        super().__init__(verbose)
        if warmup not in ("policy", "uniform"):
            raise ValueError(f"warmup must be 'policy' or 'uniform', got {warmup!r}")
        if initial_std is not None and not (isinstance(initial_std, (int, float)) and initial_std > 0):
            raise ValueError(f"initial_std must be a positive number or null, got {initial_std!r}")
        self.zero_init = bool(zero_init)
        self.initial_std = None if initial_std is None else float(initial_std)
        self.warmup = warmup

    def _init_callback(self) -> None:
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

        std = self.initial_std if _has_std(self.model) else None
        start_residual(self.model, self.zero_init, std)
        if self.warmup == "policy" and isinstance(self.model, OffPolicyAlgorithm):
            self.model._sample_action = _policy_warmup(self.model)  # removed again at the training end
        for env in getattr(self.training_env, "envs", ()):
            wrapper = _residual_wrapper(env)
            if wrapper is not None:
                wrapper.attach_policy(self._predict, self._freeze)

    def _predict(self, obs: np.ndarray) -> np.ndarray:
        return self.model.predict(obs, deterministic=True)[0]

    def _freeze(self) -> "FrozenPolicy":
        return FrozenPolicy(self.model.policy)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.model.__dict__.pop("_sample_action", None)  # the class's method again (and nothing to save)


class FrozenPolicy:
    """A frozen copy of an SB3 policy (the residual gate's snapshot): ``__call__(policy_obs)`` is its
    deterministic action; deep copies share it (it never changes)."""

    def __init__(self, policy: Any) -> None:
        self.policy = copy.deepcopy(policy)
        self.policy.set_training_mode(False)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.predict(obs, deterministic=True)[0]

    def __deepcopy__(self, memo: dict) -> "FrozenPolicy":
        return self


def _has_std(model) -> bool:
    policy = model.policy
    return hasattr(policy, "action_net") or hasattr(getattr(policy, "actor", None), "log_std")


def _residual_wrapper(env: Any):
    from .wrappers import ResidualWrapper

    e = env
    while e is not None and not isinstance(e, ResidualWrapper):
        e = getattr(e, "env", None)
    return e

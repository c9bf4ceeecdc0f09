"""Trained SB3 residual policies over any base controller (the hybrids too) as baselines agents.

:class:`ResidualPolicyAgent` implements the :class:`baselines.agent.Agent` protocol, so
:func:`baselines.runner.run_trials` and the benchmark run it beside every other controller on the
bare env (no wrapper)::

    agent = ResidualPolicyAgent.load("runs/nominal__sac__fb_dob__0__...")
    log = run_trials(env, agent, 10, seed=10_000)

It computes exactly what :class:`train.wrappers.ResidualWrapper` applies during training:
``tau_ff = tau_base + residual_scale_nm * clip(pi(obs), -1, 1)`` with ``pi`` the deterministic
policy (SAC: ``tanh`` of the mean; TD3: the actor; PPO: the Gaussian mean, clipped).

Run-directory files (nothing in them is un-pickled when loading):

* ``policy.pt``: the policy's ``state_dict`` (tensors only), written by ``torch.save`` and read by
  ``torch.load(..., weights_only=True)``;
* ``agent.json``: everything needed to rebuild the policy around those weights: the algorithm, the
  policy class (from an allow-list, :func:`train.algos.policy_classes`), its constructor keywords (``net_arch``,
  ``activation_fn`` by name from an allow-list, ...), the observation and action spaces (shapes,
  bounds, dtype), the SHA-256 of ``policy.pt``, the residual settings and the control timing;
* ``base.npz``: the base controller (its class and settings, and its learnt memory), a pickle-free
  :meth:`baselines.agent.Agent.save` checkpoint, read back by :meth:`Agent.load` of the class
  ``agent.json`` names (allow-list :data:`train.bases.BASE_AGENTS`).

:meth:`ResidualPolicyAgent.load` cross-checks these files with each other and with the run's
``config.yaml`` and raises :class:`baselines.agent.CheckpointError` naming the field that disagrees.
Run directories of earlier versions hold the policy only in SB3's ``model.zip``, whose loader
un-pickles (runs code from the file); they are refused (:class:`UnsafeCheckpointError`) unless
``trust_pickle=True`` is passed, and ``ResidualPolicyAgent.load(d, trust_pickle=True).save(d)``
converts one.
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import json
import math
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.nn as nn
import yaml

from baselines.agent import Agent, CheckpointError
from baselines.rlc import RepetitiveLearningController
from dolc_gym._checks import POSITIVE, real
from dolc_gym.io import write_atomic

from .algos import ALGOS, is_class_path, policy_class, policy_classes
from .bases import BaseSpecError, base_label, base_spec, load_base, normalize_spec, save_base
from .config import algo_class
from .rundir import (
    AGENT_FILE,
    BASE_FILE,
    CONFIG_FILE,
    LEGACY_BASE_FILE,
    MANIFEST_FILE,
    MODEL_FILE,
    POLICY_FILE,
    ManifestError,
    verify_manifest,
    write_manifest,
)
from .warmup import last_policy_layer, zero_init_last_layer
from .wrappers import DEFAULT_RESIDUAL_SCALE_NM, observation_layout, policy_observation, residual_torque, scale_pair

__all__ = ["FrozenLearner", "ResidualPolicyAgent", "UnsafeCheckpointError", "zero_init_last_layer",
           "last_policy_layer"]

#: ``base`` strings of earlier versions' ``agent.json`` and the spec each stands for.
LEGACY_BASES = {"feedback": {"agent": "ZeroFeedforward", "kwargs": {}},
                "rlc": {"agent": "RepetitiveLearningController", "kwargs": None}}
#: ``format_version`` of ``agent.json`` with a ``policy`` description (earlier files have none);
#: version 3 describes the base as ``{"agent", "kwargs", "file"}`` (version 2: ``"feedback"``/``"rlc"``);
#: version 4 comes with a ``manifest.json`` binding the directory's files (:mod:`train.rundir`).
AGENT_FORMAT_VERSION = 4
READABLE_FORMAT_VERSIONS = (2, 3, 4)
#: Policy keywords whose value is a class, written by name; the names that may be read back.
CLASS_KWARGS = {
    "activation_fn": ("ReLU", "Tanh", "ELU", "LeakyReLU", "GELU", "SiLU"),
    "optimizer_class": ("Adam", "AdamW", "SGD", "RMSprop"),
    "features_extractor_class": ("FlattenExtractor",),
}
#: Constructor arguments of the policy that are not in ``agent.json``'s ``policy.kwargs``.
_SPACE_ARGS = ("self", "observation_space", "action_space", "lr_schedule")


class UnsafeCheckpointError(CheckpointError):
    """The run directory holds the policy only in a format whose loader un-pickles (SB3's ``model.zip``)."""


def _own_algo(model: Any) -> str:
    """The :data:`train.algos.ALGOS` name of an SB3 model's class, else its class path (a user's algorithm)."""
    cls = type(model)
    for name, algo in ALGOS.items():
        if cls.__name__ == algo.cls.rpartition(":")[2] and algo_class(name) is cls:
            return name
    return f"{cls.__module__}:{cls.__qualname__}"


def _run_algo(cfg: dict[str, Any], where: Any) -> str:
    """``agent.json``'s ``algo``: a table name or a user's class path (recorded, never imported)."""
    algo = _field(cfg, "algo", str, where)
    if algo not in ALGOS and not is_class_path(algo):
        raise CheckpointError(f"{where}: algo {algo!r} is neither one of {list(ALGOS)} nor a class path")
    return algo


def _class_kwarg(key: str, name: str) -> type:
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if key == "features_extractor_class":
        return {"FlattenExtractor": FlattenExtractor}[name]
    return getattr(nn if key == "activation_fn" else torch.optim, name)


def _zero_lr(_progress_remaining: float) -> float:
    """Learning-rate schedule of a rebuilt policy (its optimiser is never stepped)."""
    return 0.0


def _plain(value: Any, where: str) -> Any:
    """``value`` as JSON data (lists for tuples), or ``ValueError`` if it is anything else."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{where}: non-finite {value!r}")
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {k: _plain(v, f"{where}.{k}") for k, v in value.items()}
    raise ValueError(f"{where}: {value!r} cannot be written without pickle")


def _float_list(a: Any) -> list[Any]:
    return [x if math.isfinite(x) else ("inf" if x > 0 else "-inf") for x in np.asarray(a, np.float64).ravel().tolist()]


def _box_spec(space: Any, where: str) -> dict[str, Any]:
    from gymnasium import spaces

    if type(space) is not spaces.Box:
        raise ValueError(f"{where}: only Box spaces can be described, got {space!r}")
    return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
            "low": _float_list(space.low), "high": _float_list(space.high)}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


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
        model: a trained SB3 model (SAC, TD3, PPO, TQC or CrossQ), or its policy (``model.policy``,
            e.g. rebuilt by :meth:`load`), whose observation is :func:`train.wrappers.policy_observation`
            of the env observation.
        base: the base controller, an agent of :data:`train.bases.BASE_AGENTS` (``None``:
            :class:`baselines.simple.ZeroFeedforward`, feedback + DOB only).
        residual_scale_nm: N m per unit action, ``(2,)``; must match training.
        include_reference, normalize_obs: the observation settings of training.
        freeze_base: restore the base controller's state at every trial start (see
            :class:`FrozenLearner`); ``False`` lets a learning base keep learning across trials.
        algo: one of :data:`train.config.ALGOS`; needed only if ``model`` is a policy of a class
            outside :func:`train.algos.policy_classes` (otherwise inferred).
        env_timing: the training env's ``{"frame_skip", "sim_dt_s", "control_dt_s",
            "steps_per_trial"}``; if given, a trial at another control step is refused.
        residual_gate: gain of the residual, in [0, 1] (the training wrapper's residual gate at the
            end of training: 0 when the residual did not beat its base; 1 without a gate).

    Attributes:
        policy: the SB3 policy that acts (``model.policy``).
        model: the SB3 model if one was given (``None`` for a policy rebuilt from its weights).
        base_agent: the base (wrapped in a :class:`FrozenLearner` when frozen).
        base: the base's short name (``feedback``, ``rlc``, ``pd_ilc``, ...).
        clipped_steps: agent steps whose policy output was outside [-1, 1] (never for SB3's
            ``predict``, which squashes or clips; counted for safety).
    """

    name = "rl_residual"

    def __init__(self, model, base: Agent | None = None, residual_scale_nm: Any = DEFAULT_RESIDUAL_SCALE_NM,
                 include_reference: bool = True, normalize_obs: bool = True, freeze_base: bool = True, *,
                 algo: str | None = None, env_timing: dict[str, Any] | None = None,
                 residual_gate: float = 1.0) -> None:
        from stable_baselines3.common.base_class import BaseAlgorithm
        from stable_baselines3.common.policies import BasePolicy

        from baselines.simple import ZeroFeedforward

        super().__init__()
        if base is None:
            base = ZeroFeedforward()
        if not isinstance(base, Agent):
            raise ValueError(f"base must be a baselines Agent (train.bases.make_base builds one from a spec), "
                             f"got {base!r}")
        try:
            base_spec(base)
        except BaseSpecError as exc:
            raise ValueError(str(exc)) from None
        if isinstance(model, BaseAlgorithm):
            self.model, self.policy, own = model, model.policy, _own_algo(model)
        elif isinstance(model, BasePolicy):
            self.model, self.policy = None, model
            own = next((a for a, spec in ALGOS.items() if type(model).__name__ == spec.policy_name), algo)
            if algo is not None and algo not in ALGOS and type(model).__name__ in policy_classes():
                own = algo  # a user's algorithm (class path) with a built-in policy class
        else:
            raise TypeError(f"model must be an SB3 model or policy, got {type(model).__name__}")
        if own is None:
            raise ValueError(f"cannot tell the algorithm of a {type(model).__name__}; pass algo=")
        if algo is not None and algo != own:
            raise ValueError(f"algo {algo!r} does not match the {type(model).__name__} given")
        if isinstance(residual_gate, bool) or not (isinstance(residual_gate, (int, float))
                                                   and 0.0 <= residual_gate <= 1.0):
            raise ValueError(f"residual_gate must be a number in [0, 1], got {residual_gate!r}")
        self.residual_gate = float(residual_gate)
        self.algo = own
        self.base = base_label(base)
        self.residual_scale_nm = scale_pair(residual_scale_nm, "residual_scale_nm")
        self.include_reference = bool(include_reference)
        self.normalize_obs = bool(normalize_obs)
        self.freeze_base = bool(freeze_base)
        self.env_timing = None if env_timing is None else _checked_timing(env_timing, "env_timing")
        self.base_agent: Agent = FrozenLearner(base) if freeze_base else base
        self.name = f"{self.algo}_residual_{self.base}"
        self.clipped_steps = 0

    @property
    def base_controller(self) -> Agent:
        """The base agent itself (inside the :class:`FrozenLearner` when frozen)."""
        return self.base_agent.agent if isinstance(self.base_agent, FrozenLearner) else self.base_agent

    def begin_trial(self, info: dict[str, Any]) -> None:
        """Start a trial (and the base controller's).

        Raises:
            CheckpointError: the env's control step is not the one the policy was trained at.
        """
        super().begin_trial(info)
        t = self.env_timing
        if t is not None and not math.isclose(self.timing.control_dt_s, t["control_dt_s"], rel_tol=1e-9):
            raise CheckpointError(f"{self.name} was trained at a control step of {t['control_dt_s']:g} s "
                                  f"(frame_skip {t['frame_skip']}), the env steps {self.timing.control_dt_s:g} s; "
                                  f"make the env with frame_skip={t['frame_skip']}")
        self.base_agent.begin_trial(info)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """``tau_base + residual_scale_nm * clip(pi(obs))`` (N m, ``(2,)``), ``pi`` deterministic."""
        self.step_index += 1
        a, _ = self.policy.predict(policy_observation(obs, self.include_reference, self.normalize_obs),
                                   deterministic=True)
        tau_res, _, clipped = residual_torque(a, self.residual_scale_nm)
        self.clipped_steps += int(clipped.any())
        if self.residual_gate != 1.0:
            tau_res = self.residual_gate * tau_res
        return self.base_agent.act(obs, info) + tau_res

    def end_trial(self, obs: np.ndarray, info: dict[str, Any]) -> None:
        """Close the trial (a learning base updates its memory unless frozen)."""
        super().end_trial(obs, info)
        self.base_agent.end_trial(obs, info)
        self.memory_restored = self.base_agent.memory_restored

    def config(self) -> dict[str, Any]:
        """The adapter settings written to ``agent.json`` (the weights and base live in their own files)."""
        return {"algo": self.algo, "base": {**base_spec(self.base_controller), "file": BASE_FILE},
                "residual_scale_nm": self.residual_scale_nm.tolist(), "include_reference": self.include_reference,
                "normalize_obs": self.normalize_obs, "residual_gate": self.residual_gate}

    def describe_policy(self) -> dict[str, Any]:
        """The ``policy`` entry of ``agent.json``: class, constructor keywords, spaces (no weights).

        Raises:
            ValueError: the policy's class or a keyword cannot be written without pickle (not in
                :func:`train.algos.policy_classes` / :data:`CLASS_KWARGS`).
        """
        cls_name = type(self.policy).__name__
        allowed = [ALGOS[self.algo].policy_name] if self.algo in ALGOS else sorted(policy_classes())
        if cls_name not in allowed or policy_class(cls_name) is not type(self.policy):
            raise ValueError(f"{self.algo} policy class {cls_name} is not one of {allowed}")
        kwargs: dict[str, Any] = {}
        for key, value in self.policy._get_constructor_parameters().items():
            if key in _SPACE_ARGS or value is None:  # None: the constructor's default (SB3 writes it so)
                continue
            if key in CLASS_KWARGS:
                if not (isinstance(value, type) and value.__name__ in CLASS_KWARGS[key]
                        and _class_kwarg(key, value.__name__) is value):
                    raise ValueError(f"policy keyword {key}={value!r} is not one of {list(CLASS_KWARGS[key])}")
                value = value.__name__
            kwargs[key] = _plain(value, f"policy keyword {key}")
        return {"class": cls_name, "kwargs": kwargs,
                "observation_space": _box_spec(self.policy.observation_space, "observation_space"),
                "action_space": _box_spec(self.policy.action_space, "action_space")}

    # -- files: a run directory ----------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write ``policy.pt``, ``agent.json`` and ``base.npz`` (the base's Agent checkpoint) into directory ``path``.

        No pickle: ``policy.pt`` holds tensors only, ``agent.json`` the description the policy is
        rebuilt from. An SB3 ``model.zip`` already in ``path`` is left alone (and never read by
        :meth:`load` once ``agent.json`` describes the policy).
        """
        path = Path(path)
        description = self.describe_policy()  # fails before anything is written
        path.mkdir(parents=True, exist_ok=True)
        weights = {k: v.detach().to("cpu").clone() for k, v in self.policy.state_dict().items()}
        write_atomic(path / POLICY_FILE, lambda p: torch.save(weights, p))
        description["sha256"] = _sha256(path / POLICY_FILE)
        inner = self.base_controller
        if isinstance(self.base_agent, FrozenLearner):  # save the frozen state, not the last trial's
            inner = copy.deepcopy(inner)
            inner.load_state_dict(copy.deepcopy(self.base_agent._state))
        save_base(inner, path / BASE_FILE)
        doc = {"format_version": AGENT_FORMAT_VERSION, **self.config(),
               "obs_scale": observation_layout(self.include_reference, self.normalize_obs)[1].tolist(),
               "env_timing": self.env_timing, "policy": description}
        write_atomic(path / AGENT_FILE, json.dumps(doc, indent=2) + "\n")
        write_manifest(path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, freeze_base: bool = True, trust_pickle: bool = False,
             env: Any = None) -> "ResidualPolicyAgent":
        """Rebuild from a run directory written by :func:`train.residual.train` or :meth:`save`.

        The policy is rebuilt from ``agent.json`` and its weights read from ``policy.pt`` with
        ``torch.load(weights_only=True)``: nothing is un-pickled. ``agent.json`` is checked against
        ``policy.pt`` (hash, tensor names and shapes), the base's checkpoint ``base.npz`` (read with
        :meth:`baselines.agent.Agent.load` of the class ``agent.json`` names, from the allow-list
        :data:`train.bases.BASE_AGENTS`) and the run's ``config.yaml`` (algo, base, residual and
        observation settings, frame_skip and control step). Earlier versions' ``base: "feedback"`` /
        ``"rlc"`` (with ``base_rlc.npz``) are read too.

        Args:
            path: the run directory.
            freeze_base: restore a learning base at every trial start.
            trust_pickle: allow a directory of an earlier version that holds the policy only in
                SB3's ``model.zip``, which SB3 un-pickles: **this runs code from the file**; pass it
                only for files you trust. Ignored when the directory has a ``policy.pt`` description.
            env: the env the agent will act in; needed only by env-bound bases (the oracle, the
                nominal feed-forward: ``needs_env``).

        Raises:
            UnsafeCheckpointError: only a ``model.zip`` and ``trust_pickle`` is false.
            CheckpointError: missing, corrupt or inconsistent files (the message names the file and field).
        """
        path = Path(path)
        try:  # every file bound to the others before any is read (format 4 on: required)
            bound = verify_manifest(path, required=False)
        except ManifestError as exc:
            raise CheckpointError(str(exc)) from None
        cfg = _read_agent_json(path)
        if bound is None and isinstance(cfg.get("format_version"), int) and cfg["format_version"] >= 4:
            raise CheckpointError(f"{path}: no {MANIFEST_FILE}, which {AGENT_FILE} format 4 comes with; the files "
                                  "are not bound together")
        run_cfg = _read_run_config(path)
        if "policy" not in cfg:
            if not trust_pickle:
                raise UnsafeCheckpointError(
                    f"{path}: written by an earlier version, it holds the policy only in {MODEL_FILE}, which "
                    f"Stable-Baselines3 loads by un-pickling, i.e. by running code from the file; refusing to load "
                    f"it. If you trust where it comes from, pass trust_pickle=True (python -m train.evaluate "
                    f"--trust-pickle), or convert it once to the pickle-free format with "
                    f"ResidualPolicyAgent.load(run_dir, trust_pickle=True).save(run_dir); otherwise retrain")
            algo = _field(cfg, "algo", str, path / AGENT_FILE, choices=tuple(ALGOS))
            try:
                model = algo_class(algo).load(path / MODEL_FILE, device="cpu")
            except FileNotFoundError:
                raise CheckpointError(f"{path}: no {POLICY_FILE} description in {AGENT_FILE} and no {MODEL_FILE}") from None
            policy, timing = model, _timing_from_run_config(run_cfg)
        else:
            if cfg.get("format_version") not in READABLE_FORMAT_VERSIONS:
                raise CheckpointError(f"{path / AGENT_FILE}: format_version {cfg.get('format_version')!r}, "
                                      f"expected one of {list(READABLE_FORMAT_VERSIONS)}")
            policy = _rebuild_policy(path, cfg)
            timing = cfg.get("env_timing")
            if timing is not None:
                timing = _checked_timing(timing, f"{path / AGENT_FILE} env_timing")
        where = path / AGENT_FILE
        algo = _run_algo(cfg, where)
        base_entry, base_file = _base_entry(cfg, where)
        include_reference = _field(cfg, "include_reference", bool, where)
        normalize_obs = _field(cfg, "normalize_obs", bool, where)
        try:
            scale = scale_pair(cfg.get("residual_scale_nm"), "residual_scale_nm")
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{where}: residual_scale_nm: {exc}") from None
        expected = (14 if include_reference else 10,)
        if policy.observation_space.shape != expected:  # policy: an SB3 policy, or a legacy SB3 model
            raise CheckpointError(f"{path}: policy observation {policy.observation_space.shape} does not match "
                                  f"include_reference={include_reference} ({expected})")
        if "obs_scale" in cfg or "policy" in cfg:
            want = observation_layout(include_reference, normalize_obs)[1].tolist()
            if cfg.get("obs_scale") != want:
                raise CheckpointError(f"{where}: normalize_obs={normalize_obs} (include_reference={include_reference}) "
                                      f"means obs_scale {want}, but the file's obs_scale is {cfg.get('obs_scale')!r}")
        _check_run_config(path, run_cfg, algo=algo, base=base_entry, include_reference=include_reference,
                          normalize_obs=normalize_obs, residual_scale_nm=scale, timing=timing)
        base_agent = _load_base(path, base_entry, base_file, env)
        mem = getattr(base_agent, "memory", None)
        rows = mem.shape[-2] if isinstance(mem, np.ndarray) and mem.ndim >= 2 else None
        if timing is not None and rows is not None and rows != timing["steps_per_trial"]:
            raise CheckpointError(f"{path}: {base_file} holds a memory of {rows} steps, {AGENT_FILE} "
                                  f"env_timing.steps_per_trial is {timing['steps_per_trial']}")
        gate = _real_field(cfg.get("residual_gate", 1.0), "residual_gate", where, "a number in [0, 1]",
                           lambda x: 0.0 <= x <= 1.0)
        return cls(policy, base_agent, scale, include_reference, normalize_obs, freeze_base=freeze_base, algo=algo,
                   env_timing=timing, residual_gate=gate)


# -- loading helpers ------------------------------------------------------------------------------
def _base_entry(cfg: dict[str, Any], where: Any) -> tuple[dict[str, Any], str]:
    """``(base spec, checkpoint file name)`` of ``agent.json`` (a legacy ``"feedback"``/``"rlc"`` string too).

    A legacy ``"rlc"`` has ``kwargs`` ``None``: its settings are the checkpoint's own."""
    value = cfg.get("base")
    if isinstance(value, str):
        if value not in LEGACY_BASES:
            raise CheckpointError(f"{where}: field 'base' is {value!r}; valid: a base spec "
                                  f"{{agent, kwargs, file}} or {list(LEGACY_BASES)}")
        return copy.deepcopy(LEGACY_BASES[value]), (LEGACY_BASE_FILE if value == "rlc" else "")
    if not isinstance(value, dict):
        raise CheckpointError(f"{where}: field 'base' must be a base spec {{agent, kwargs, file}}, got {value!r}")
    file = value.get("file")
    if file != BASE_FILE:
        raise CheckpointError(f"{where}: base.file must be {BASE_FILE!r}, got {file!r}")
    try:
        spec = normalize_spec({k: v for k, v in value.items() if k != "file"})
    except BaseSpecError as exc:
        raise CheckpointError(f"{where}: base: {exc}") from None
    return spec, file


def _load_base(path: Path, spec: dict[str, Any], file: str, env: Any) -> Agent:
    """The base agent of a run directory, through the Agent protocol (checked against its spec)."""
    from baselines.agent import _same

    if not file:  # legacy base "feedback": nothing was saved
        from baselines.simple import ZeroFeedforward

        return ZeroFeedforward()
    if spec["kwargs"] is None:  # legacy base "rlc"
        if not (path / file).exists():
            raise CheckpointError(f"{path}: base='rlc' but no {file}")
        return RepetitiveLearningController.load(path / file)
    agent = load_base(path / file, spec, env)
    mine = base_spec(agent)["kwargs"]
    for key, value in spec["kwargs"].items():
        if not _same(json.loads(json.dumps(mine.get(key))), json.loads(json.dumps(value))):
            raise CheckpointError(f"{path}: {file} holds a {spec['agent']} with {key}={mine.get(key)!r}, "
                                  f"{AGENT_FILE} base.kwargs.{key}={value!r}")
    return agent


def _field(cfg: dict[str, Any], key: str, typ: type, where: Any, choices: tuple[str, ...] | None = None) -> Any:
    """``cfg[key]``, checked to be a ``typ`` (and one of ``choices``), else ``CheckpointError`` naming it."""
    value = cfg.get(key)
    if not isinstance(value, typ) or (typ is not bool and isinstance(value, bool)):
        raise CheckpointError(f"{where}: field {key!r} must be a {typ.__name__}, got {value!r}")
    if choices is not None and value not in choices:
        raise CheckpointError(f"{where}: field {key!r} is {value!r}; valid: {list(choices)}")
    return value


def _real_field(value: Any, key: str, where: Any, accepts: str, ok: Callable[[float], bool]) -> float:
    """A real-number field of a checkpoint file through the project's validator (:func:`dolc_gym._checks.real`),
    else ``CheckpointError`` naming the file and the field."""
    try:
        return real(value, key, accepts, ok)
    except ValueError as exc:
        raise CheckpointError(f"{where}: field {exc}") from None


def _checked_timing(timing: Any, where: Any) -> dict[str, Any]:
    """``{"frame_skip", "sim_dt_s", "control_dt_s", "steps_per_trial"}``, consistent, else ``CheckpointError``."""
    if not isinstance(timing, dict):
        raise CheckpointError(f"{where}: must be a mapping, got {timing!r}")
    out = {"frame_skip": _field(timing, "frame_skip", int, where), "steps_per_trial": _field(timing, "steps_per_trial", int, where)}
    for key in ("sim_dt_s", "control_dt_s"):
        out[key] = _real_field(timing.get(key), key, where, "a positive finite number of seconds", POSITIVE)
    if out["frame_skip"] < 1 or out["steps_per_trial"] < 1:
        raise CheckpointError(f"{where}: frame_skip and steps_per_trial must be >= 1, got {out}")
    if not math.isclose(out["frame_skip"] * out["sim_dt_s"], out["control_dt_s"], rel_tol=1e-9):
        raise CheckpointError(f"{where}: frame_skip={out['frame_skip']} x sim_dt_s={out['sim_dt_s']:g} is not "
                              f"control_dt_s={out['control_dt_s']:g}")
    return out


def _read_agent_json(path: Path) -> dict[str, Any]:
    try:
        cfg = json.loads((path / AGENT_FILE).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no {AGENT_FILE}; not a residual-policy run directory") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path / AGENT_FILE}: corrupt ({exc})") from exc
    except RecursionError:
        raise CheckpointError(f"{path / AGENT_FILE}: nested too deeply to be an agent description") from None
    if not isinstance(cfg, dict):
        raise CheckpointError(f"{path / AGENT_FILE}: must hold a JSON object")
    return cfg


def _read_run_config(path: Path) -> dict[str, Any] | None:
    """The run's ``config.yaml`` (``None`` if the directory has none, e.g. written by :meth:`save` alone)."""
    try:
        run_cfg = yaml.safe_load((path / CONFIG_FILE).read_text())
    except FileNotFoundError:
        return None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path / CONFIG_FILE}: corrupt ({exc})") from exc
    if not isinstance(run_cfg, dict):
        raise CheckpointError(f"{path / CONFIG_FILE}: must hold a mapping")
    return run_cfg


def _timing_from_run_config(run_cfg: dict[str, Any] | None) -> dict[str, Any] | None:
    """The control timing of an earlier run directory, from its ``config.yaml``, if it has it all."""
    if not run_cfg:
        return None
    fs = (run_cfg.get("env_kwargs") or {}).get("frame_skip")
    dt, n = run_cfg.get("control_dt_s"), run_cfg.get("steps_per_trial")
    if not (isinstance(fs, int) and isinstance(dt, float) and isinstance(n, int)) or fs < 1:
        return None
    return _checked_timing({"frame_skip": fs, "sim_dt_s": dt / fs, "control_dt_s": dt, "steps_per_trial": n},
                           CONFIG_FILE)


def _wrapper_default(key: str) -> Any:
    from .wrappers import ResidualWrapper

    return inspect.signature(ResidualWrapper.__init__).parameters[key].default


def _check_run_config(path: Path, run_cfg: dict[str, Any] | None, *, algo: str, base: dict[str, Any], include_reference: bool,
                      normalize_obs: bool, residual_scale_nm: np.ndarray, timing: dict[str, Any] | None) -> None:
    """Raise ``CheckpointError`` where ``agent.json`` and ``config.yaml`` disagree (both named)."""
    if run_cfg is None:
        return

    def differ(field: str, mine: Any, other_field: str, other: Any) -> CheckpointError:
        return CheckpointError(f"{path}: {AGENT_FILE} {field}={mine!r} disagrees with {CONFIG_FILE} "
                               f"{other_field}={other!r}; the files are not from the same run (or were edited)")

    if "algo" in run_cfg and run_cfg["algo"] != algo:
        raise differ("algo", algo, "algo", run_cfg["algo"])
    if "base" in run_cfg:
        other = run_cfg["base"]
        other_spec = LEGACY_BASES.get(other) if isinstance(other, str) else other
        try:
            other_name = normalize_spec(other_spec)["agent"] if isinstance(other_spec, (dict, type(None))) else other
        except BaseSpecError:
            other_name = other
        if other_name != base["agent"]:
            raise differ("base.agent", base["agent"], "base", other)
    hp = run_cfg.get("hyperparams") or {}
    wrapper = (hp.get("wrapper") if isinstance(hp, dict) else None) or {}
    if not isinstance(wrapper, dict):
        raise CheckpointError(f"{path / CONFIG_FILE}: hyperparams.wrapper must be a mapping")
    for key, mine in (("include_reference", include_reference), ("normalize_obs", normalize_obs)):
        other = wrapper.get(key, _wrapper_default(key))
        if other is not mine:
            raise differ(key, mine, f"hyperparams.wrapper.{key}", other)
    other = wrapper.get("residual_scale_nm", _wrapper_default("residual_scale_nm"))
    try:
        same = np.array_equal(scale_pair(other, "residual_scale_nm"), residual_scale_nm)
    except (TypeError, ValueError):
        same = False
    if not same:
        raise differ("residual_scale_nm", residual_scale_nm.tolist(), "hyperparams.wrapper.residual_scale_nm", other)
    if timing is None:
        return
    env_kwargs = run_cfg.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise CheckpointError(f"{path / CONFIG_FILE}: env_kwargs must be a mapping")
    if "frame_skip" in env_kwargs and env_kwargs["frame_skip"] != timing["frame_skip"]:
        raise differ("env_timing.frame_skip", timing["frame_skip"], "env_kwargs.frame_skip", env_kwargs["frame_skip"])
    if "sim_dt" in env_kwargs and not (isinstance(env_kwargs["sim_dt"], (int, float))
                                       and math.isclose(env_kwargs["sim_dt"], timing["sim_dt_s"], rel_tol=1e-9)):
        raise differ("env_timing.sim_dt_s", timing["sim_dt_s"], "env_kwargs.sim_dt", env_kwargs["sim_dt"])
    dt = run_cfg.get("control_dt_s")
    if dt is not None and not (isinstance(dt, (int, float)) and math.isclose(dt, timing["control_dt_s"], rel_tol=1e-9)):
        raise differ("env_timing.control_dt_s", timing["control_dt_s"], "control_dt_s", dt)
    n = run_cfg.get("steps_per_trial")
    if n is not None and n != timing["steps_per_trial"]:
        raise differ("env_timing.steps_per_trial", timing["steps_per_trial"], "steps_per_trial", n)


def _box(spec: Any, where: str):
    """A ``gymnasium.spaces.Box`` from :func:`_box_spec` output, validated."""
    from gymnasium import spaces

    if not isinstance(spec, dict) or spec.get("type") != "Box":
        raise CheckpointError(f"{where}: must be a Box description, got {spec!r}")
    shape, dtype = spec.get("shape"), spec.get("dtype")
    if not (isinstance(shape, list) and shape and all(isinstance(n, int) and not isinstance(n, bool) and n >= 1
                                                      for n in shape)):
        raise CheckpointError(f"{where}.shape: must be a list of positive ints, got {shape!r}")
    if dtype not in ("float32", "float64"):
        raise CheckpointError(f"{where}.dtype: must be float32 or float64, got {dtype!r}")
    bounds = []
    for key in ("low", "high"):
        v = spec.get(key)
        ok = isinstance(v, list) and len(v) == math.prod(shape) and all(
            x in ("inf", "-inf") or (isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)) for x in v)
        if not ok:
            raise CheckpointError(f"{where}.{key}: must be {math.prod(shape)} numbers ('inf'/'-inf' allowed), got {v!r}")
        bounds.append(np.array([float(x) for x in v], dtype=np.float64).reshape(shape))
    if not np.all(bounds[0] <= bounds[1]):
        raise CheckpointError(f"{where}: low > high")
    return spaces.Box(bounds[0].astype(dtype), bounds[1].astype(dtype), dtype=np.dtype(dtype))


#: Largest ``policy.pt`` read (bytes of tensor data): far above any residual policy here (~1 MB).
MAX_POLICY_BYTES = 256 * 2**20


def _check_archive(file: Path) -> None:
    """``policy.pt`` as ``torch.save`` writes it: a zip of stored (uncompressed) records within
    :data:`MAX_POLICY_BYTES`; read from the zip's directory, before anything is decompressed."""
    import zipfile

    try:
        with zipfile.ZipFile(file) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(f"{file}: not a torch weights archive ({exc})") from None
    packed = [i.filename for i in infos if i.compress_type != zipfile.ZIP_STORED]
    total = sum(i.file_size for i in infos)
    if packed:
        raise CheckpointError(f"{file}: compressed records {packed[:3]}: torch.save never compresses (refused "
                              "unread: a small file could declare gigabytes)")
    if total > MAX_POLICY_BYTES:
        raise CheckpointError(f"{file}: declares {total} bytes, more than the {MAX_POLICY_BYTES} bytes allowed")


def _hidden_weights(arch: Any, where: str) -> int:
    """A lower bound of the weights an SB3 ``net_arch`` implies (the products of consecutive hidden widths)."""
    lists = [arch] if isinstance(arch, list) else list(arch.values()) if isinstance(arch, dict) else []
    if arch is not None and not lists:
        raise CheckpointError(f"{where}: must be a list of widths or a mapping of lists, got {arch!r}")
    total = 0
    for widths in lists:
        if not (isinstance(widths, list) and all(isinstance(w, int) and not isinstance(w, bool) and w >= 1
                                                 for w in widths)):
            raise CheckpointError(f"{where}: widths must be positive integers, got {widths!r}")
        total += sum(a * b for a, b in zip(widths, widths[1:])) + sum(widths)
    return total


def _rebuild_policy(path: Path, cfg: dict[str, Any]):
    """The SB3 policy described by ``agent.json``'s ``policy`` entry, with the weights of ``policy.pt``."""
    where = f"{path / AGENT_FILE} policy"
    algo = _run_algo(cfg, path / AGENT_FILE)
    desc = cfg["policy"]
    if not isinstance(desc, dict):
        raise CheckpointError(f"{where}: must be a mapping, got {desc!r}")
    name = desc.get("class")
    allowed = [ALGOS[algo].policy_name] if algo in ALGOS else sorted(policy_classes())
    if name not in allowed:
        raise CheckpointError(f"{where}.class: {name!r} is not an allowed {algo} policy class (allowed: {allowed})")
    pcls = policy_class(name)
    kwargs = desc.get("kwargs")
    if not isinstance(kwargs, dict):
        raise CheckpointError(f"{where}.kwargs: must be a mapping, got {kwargs!r}")
    valid = set(inspect.signature(pcls.__init__).parameters) - set(_SPACE_ARGS)
    unknown = sorted(set(kwargs) - valid)
    if unknown:
        raise CheckpointError(f"{where}.kwargs: unknown {name} keyword(s) {unknown}; valid: {sorted(valid)}")
    kwargs = dict(kwargs)
    for key, names in CLASS_KWARGS.items():
        if key in kwargs:
            if kwargs[key] not in names:
                raise CheckpointError(f"{where}.kwargs.{key}: {kwargs[key]!r} is not allowed (allowed: {list(names)})")
            kwargs[key] = _class_kwarg(key, kwargs[key])
    obs_space = _box(desc.get("observation_space"), f"{where}.observation_space")
    act_space = _box(desc.get("action_space"), f"{where}.action_space")
    if act_space.shape != (2,) or not (np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)):
        raise CheckpointError(f"{where}.action_space: a residual policy acts in Box(-1, 1, (2,)), got {act_space}")

    file = path / POLICY_FILE
    if not file.is_file():
        raise CheckpointError(f"{path}: no {POLICY_FILE} (the weights {AGENT_FILE} describes)")
    sha = desc.get("sha256")
    if sha != _sha256(file):
        raise CheckpointError(f"{file}: SHA-256 does not match {AGENT_FILE} policy.sha256 {sha!r} "
                              "(the file was replaced, truncated, or is from another run)")
    _check_archive(file)
    try:
        state = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as exc:  # weights_only refuses anything but tensors and plain containers
        raise CheckpointError(f"{file}: not a weights-only torch file ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''})") from exc
    if not (isinstance(state, dict) and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items())):
        raise CheckpointError(f"{file}: not a state dict (a mapping of parameter names to tensors), "
                              f"got {type(state).__name__}")
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{file}: non-finite weights in {bad[:3]} (a diverged or corrupt policy)")
    held = sum(int(v.numel()) for v in state.values())
    need = _hidden_weights(kwargs.get("net_arch"), f"{where}.kwargs.net_arch")
    if need > held:  # checked before the network is built: a described size is not an allocation
        raise CheckpointError(f"{where}.kwargs.net_arch: describes at least {need} weights, {POLICY_FILE} holds "
                              f"{held} numbers")
    try:
        with torch.random.fork_rng(devices=[]):  # building initialises weights: leave the caller's RNG alone
            policy = pcls(obs_space, act_space, _zero_lr, **kwargs)
    except Exception as exc:
        raise CheckpointError(f"{where}: the description does not build a {name} ({type(exc).__name__}: {exc})") from exc
    expected = policy.state_dict()
    missing, extra = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing or extra:
        raise CheckpointError(f"{file}: tensors do not match the {name} of {AGENT_FILE} (missing {missing}, "
                              f"unexpected {extra})")
    bad = [f"{k}: {tuple(state[k].shape)} {state[k].dtype}, expected {tuple(v.shape)} {v.dtype}"
           for k, v in expected.items() if state[k].shape != v.shape or state[k].dtype != v.dtype]
    if bad:
        raise CheckpointError(f"{file}: tensor shapes/dtypes do not match the {name} of {AGENT_FILE}: {bad}")
    policy.load_state_dict(state, strict=True)
    policy.set_training_mode(False)
    return policy.to("cpu")

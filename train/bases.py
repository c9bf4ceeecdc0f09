"""Base controllers a residual policy sits on: any :class:`baselines.Agent`, named in a config.

A base is written in a config (and in a run directory's ``agent.json``) as::

    base: {agent: RepetitiveLearningController, kwargs: {memory_filter_hz: 20.0}}

``agent`` names a registered controller (:data:`baselines.CONTROLLERS`, the allow-list: nothing
else is ever imported or built from a config) by class name or by its key (``rlc``), ``kwargs`` its
constructor settings, checked against the constructor's signature. ``base: null`` (or no entry) is
:class:`baselines.simple.ZeroFeedforward`: feedback + DOB only, the pure residual. Bases that read
the env (``needs_env``: the oracle, the nominal model's feed-forward) are built from the env they
act in; bases that do not learn (``learns``) need no checkpoint file. All of that is read from the
class's own declaration (:class:`baselines.agent.Agent`).

Checkpoints go through the Agent protocol: :func:`save_base` writes the base with
:meth:`baselines.agent.Agent.save` (``.npz`` + JSON metadata, no pickle) and :func:`load_base`
reads it back with :meth:`baselines.agent.Agent.load` of the class the spec names (env-bound
bases: rebuilt from the env, then their state restored from the same validated file).
"""

from __future__ import annotations

import copy
import inspect
import os
from pathlib import Path
from typing import Any

from baselines import CONTROLLERS, CheckpointError, controller
from baselines.agent import Agent

__all__ = ["BASE_AGENTS", "BaseSpecError", "normalize_spec", "make_base", "base_spec", "base_label", "save_base",
           "load_base", "spec_label", "FEEDBACK"]

#: Agent classes a residual may sit on, by class name (the spec's ``agent``): the registered controllers.
BASE_AGENTS: dict[str, type[Agent]] = {c.__name__: c for c in CONTROLLERS.values()}
#: The spec of feedback + DOB only.
FEEDBACK = {"agent": "ZeroFeedforward", "kwargs": {}}
#: Constructor arguments that are not settings (the env of env-bound bases; resource limits).
_NOT_SETTINGS = {"self", "env", "ddq_d", "max_lifted_bytes"}


class BaseSpecError(ValueError):
    """A ``base`` entry names an agent outside the allow-list or a keyword it does not take."""


def _settings(cls: type[Agent]) -> set[str]:
    return {n for n, p in inspect.signature(cls.__init__).parameters.items()
            if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)} - _NOT_SETTINGS


def normalize_spec(spec: Any) -> dict[str, Any]:
    """``{"agent": name, "kwargs": {...}}`` from a spec, a class name, or ``None`` (feedback only).

    Raises:
        BaseSpecError: not a mapping/string/None, unknown keys, an agent outside :data:`BASE_AGENTS`,
            or a keyword the agent's constructor does not take.
    """
    if spec is None:
        return copy.deepcopy(FEEDBACK)
    if isinstance(spec, str):
        spec = {"agent": spec}
    if not isinstance(spec, dict):
        raise BaseSpecError(f"base must be a mapping {{agent: NAME, kwargs: {{...}}}}, got {spec!r}")
    extra = sorted(set(spec) - {"agent", "kwargs"})
    if extra:
        raise BaseSpecError(f"unknown base key(s) {extra}; a base is {{agent: NAME, kwargs: {{...}}}}")
    try:
        name = controller(spec.get("agent")).__name__  # a key names its class
    except (KeyError, TypeError):
        raise BaseSpecError(f"unknown base agent {spec.get('agent')!r}; valid: {sorted(BASE_AGENTS)} "
                            f"or their keys {sorted(CONTROLLERS)}") from None
    kwargs = spec.get("kwargs") or {}
    if not isinstance(kwargs, dict):
        raise BaseSpecError(f"base.kwargs must be a mapping, got {kwargs!r}")
    valid = _settings(BASE_AGENTS[name])
    bad = sorted(set(kwargs) - valid)
    if bad:
        raise BaseSpecError(f"unknown {name} keyword(s) {bad}; valid: {sorted(valid)}")
    return {"agent": name, "kwargs": copy.deepcopy(kwargs)}


def make_base(spec: Any, env: Any = None) -> Agent:
    """A fresh base agent from a spec (see :func:`normalize_spec`); env-bound bases need ``env``.

    Raises:
        BaseSpecError: a bad spec, or an env-bound base without an env.
        ValueError: settings the agent's constructor refuses.
    """
    spec = normalize_spec(spec)
    cls = BASE_AGENTS[spec["agent"]]
    if cls.needs_env and env is None:
        raise BaseSpecError(f"base {spec['agent']} reads the env it acts in; build it with the env")
    return cls.build(env, **spec["kwargs"])


def base_spec(agent: Agent) -> dict[str, Any]:
    """The spec that rebuilds ``agent`` (class name and :meth:`Agent.config`), checked against the allow-list."""
    name = type(agent).__name__
    if BASE_AGENTS.get(name) is not type(agent):
        raise BaseSpecError(f"a residual base must be one of {sorted(BASE_AGENTS)}, got {name}")
    config = agent.config()
    if name == "NominalFeedforward":  # its reference comes from the env, not from the spec
        config = {k: v for k, v in config.items() if k != "ddq_d"}
    return {"agent": name, "kwargs": config}


def base_label(agent_or_spec: Any) -> str:
    """The key of a base (``fb_dob``, ``rlc``, ``ilc_pd_q``, ...): :attr:`baselines.agent.Agent.key`."""
    if isinstance(agent_or_spec, dict):
        return controller(agent_or_spec["agent"]).key
    return type(agent_or_spec).key


def spec_label(spec: Any) -> str:
    """Short name of a base spec (``None`` is ``feedback``)."""
    return base_label(normalize_spec(spec))


def save_base(agent: Agent, path: str | os.PathLike) -> Path:
    """Checkpoint a base through the Agent protocol (:meth:`Agent.save`; ``.npz``, no pickle)."""
    base_spec(agent)  # allow-listed
    return agent.save(path)


def load_base(path: str | os.PathLike, spec: Any, env: Any = None) -> Agent:
    """Read a base checkpoint back with :meth:`Agent.load` of the class ``spec`` names.

    Env-bound bases (``needs_env``) are rebuilt from ``env`` and the spec's settings, then their
    state is restored from the same (validated) file; the file's class and settings must match.

    Raises:
        CheckpointError: a missing, corrupt or mismatching file; an env-bound base without ``env``.
    """
    from baselines.agent import MAX_CHECKPOINT_BYTES, _read_checkpoint

    path = Path(path)
    try:
        spec = normalize_spec(spec)
    except BaseSpecError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    cls = BASE_AGENTS[spec["agent"]]
    if not path.is_file():
        if not cls.learns:  # nothing learnt: the spec is all there is
            if cls.needs_env and env is None:
                raise CheckpointError(f"{path}: the base {spec['agent']} reads the env it acts in; load it with env=")
            return make_base(spec, env)
        raise CheckpointError(f"{path}: missing; the run's base {spec['agent']} (a learner) is checkpointed there")
    if not cls.needs_env:
        agent = cls.load(path)
    else:
        if env is None:
            raise CheckpointError(f"{path}: the base {spec['agent']} reads the env it acts in; load it with env=")
        meta, files = _read_checkpoint(path, MAX_CHECKPOINT_BYTES)
        if meta.get("class") != spec["agent"]:
            raise CheckpointError(f"{path}: holds a {meta.get('class')!r}, not a {spec['agent']}")
        agent = make_base(spec, env)
        try:
            agent.load_state_dict({**(meta.get("scalars") or {}), **files})
        except (TypeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{path}: does not fit {spec['agent']}: {exc}") from exc
    if type(agent).__name__ != spec["agent"]:
        raise CheckpointError(f"{path}: holds a {type(agent).__name__}, the spec names {spec['agent']}")
    return agent

"""The benchmark's methods: every controller and algorithm of the project, and yours, on the same trials.

A method runs one *unit*: a scenario and a list of seeds, ``n_trials`` consecutive trials per
seed, seed ``s`` playing the trial sequence of a single env reset with ``seed=s`` (Gymnasium's
convention), whether the seeds run batched in the native vector env or one by one. It returns,
per seed, the list of per-trial metric dicts (:func:`dolc_gym.metrics.trial_metrics`).

Nothing here is declared by hand. :data:`METHODS` is generated from

* the registered controllers (:data:`baselines.CONTROLLERS`): each class's ``key`` and its
  ``variants``, ``vector`` kind (all seeds in one batch of the native vector env), or ``single``
  (one env per seed) for classes that are built from the env (``needs_env``); a ``privileged``
  class runs under the ``sim`` protocol whatever the run's;
* the algorithms (:data:`train.algos.ALGOS`) and the entries of their hyperparameter files:
  ``<algo>_residual`` (the main entry) and ``<algo>_<variant>`` (every other entry), ``sb3`` kind
  (needs the ``rl`` extra); a variant whose ``env_kwargs`` name a protocol runs under it;
* ``pretrained`` (``--pretrained RUN_DIR``);
* installed packages' entry points in the group ``dolc_gym.methods`` (name -> ``module:attr``).

And ``--methods my_pkg.my_module:factory`` runs any importable :class:`baselines.Agent` subclass or
a callable returning one (called with the env if it takes an argument), one env per seed
(:func:`user_method`). Its table name is its class's ``key``; its source files are part of its
units' identity (:func:`source_hash`). See ``docs/your_method.md``.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import re
import sys
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym

import dolc_gym
from baselines import CONTROLLERS, Agent, controller, run_trials, run_trials_vector
from dolc_gym.results.report import rate_label
from train.algos import ALGOS, is_class_path

__all__ = ["Method", "MethodRun", "METHODS", "DEFAULT_METHODS", "RL_FRAME_SKIP", "ENTRY_POINT_GROUP", "PLUGIN_ERRORS",
           "method", "user_method", "source_hash", "resolve_method", "run_unit"]

#: The benchmark's simulation step (s) and steps per trial (the env defaults: T = 2 s at 1 ms).
SIM_DT_S = 1e-3
STEPS_PER_TRIAL = 2000
#: Control rate of the SB3 residuals: 10 simulation steps per agent step (100 Hz at sim_dt = 1 ms),
#: the ``env.frame_skip`` of every file in train/hyperparams/; the benchmark passes it explicitly.
RL_FRAME_SKIP = 10
#: Entry-point group through which an installed package adds methods (name -> ``module:attr``).
ENTRY_POINT_GROUP = "dolc_gym.methods"


@dataclass(frozen=True)
class Method:
    """One benchmark method.

    Attributes:
        name: short name used on the command line and in the tables.
        label: a readable description.
        kind: ``"vector"``, ``"single"`` or ``"sb3"`` (see the module docstring).
        make_agent: builds a fresh agent; for ``single`` kinds it gets the env.
        env_kwargs: extra environment settings (e.g. ``dob=False`` for feedback only).
        rl: needs Stable-Baselines3.
        noisy: acts with exploration noise; its greedy curve comes from shadow trials.
        frame_skip: the method's own default control rate (simulation steps per agent step), or
            ``None`` for the benchmark's ``--frame-skip``.
        protocol: ``"sim"`` for a method that reads the true plant (the oracle) or is declared to
            run under ``sim``: it does whatever the run's protocol, and its rows say so; ``None``:
            the run's protocol.
        algo, variant: an online SB3 method's algorithm and hyperparameter-file entry.
        source: ``module:attr`` of a user's method (entry point or ``--methods``), else ``None``.
    """

    name: str
    label: str
    kind: str
    make_agent: Callable[..., Any] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    rl: bool = False
    noisy: bool = False
    frame_skip: int | None = None
    protocol: str | None = None
    algo: str | None = None
    variant: str | None = None
    source: str | None = None


def _controller_methods() -> list[Method]:
    out = []
    for cls in CONTROLLERS.values():
        for key, label, kwargs, env in [(cls.key, cls.label, {}, {}),
                                        *((k, v.label, v.kwargs, v.env) for k, v in cls.variants.items())]:
            make = (lambda env, c=cls, kw=kwargs: c.build(env, **kw)) if cls.needs_env else \
                (lambda c=cls, kw=kwargs: c.build(**kw))
            out.append(Method(key, label, "single" if cls.needs_env else "vector", make, dict(env),
                              protocol="sim" if cls.privileged else None))
    return out


def _file_entries(algo: str) -> dict[str, dict[str, Any]]:
    """``{entry: its mapping}`` of an algorithm's hyperparameter file (empty without PyYAML)."""
    try:
        import yaml

        from train.config import HYPERPARAMS_DIR
    except ImportError:
        return {}
    data = yaml.safe_load((HYPERPARAMS_DIR / f"{ALGOS[algo].file}.yml").read_text())
    return data if isinstance(data, dict) else {}


def _rl_methods() -> list[Method]:
    from train.config import ENV_ID, WRAPPER_CALLABLE

    out = []
    for algo in ALGOS:
        entries = _file_entries(algo)
        for entry in [None, *(k for k in entries if k != ENV_ID)]:
            spec = entries.get(entry if entry is not None else ENV_ID) or {}
            if not isinstance(spec, dict) or spec.get("native_arms"):
                continue  # many arms trained at once: a training set-up, not a method on one seed's trials
            wrapper = next((w.get(WRAPPER_CALLABLE) for w in spec.get("env_wrapper") or [] if isinstance(w, dict)),
                           None) or {}
            base = wrapper.get("base") or {} if entry is not None else {}
            over = "over feedback + DOB"
            cls = controller(base["agent"]) if base.get("agent") in _CLASS_NAMES else None
            if cls is not None and cls.key != "fb_dob":
                kw = ", ".join(f"{k}={v}" for k, v in (base.get("kwargs") or {}).items())
                over = f"on {cls.key}" + (f" ({kw})" if kw else "")
            protocol = (spec.get("env_kwargs") or {}).get("protocol")
            where = f"{algo}.yml" + (f": {entry}" if entry else "") + (f"; {protocol} protocol" if protocol else "")
            out.append(Method(f"{algo}_{entry or 'residual'}", f"{ALGOS[algo].label} residual {over}, online ({where})",
                              "sb3", rl=True, noisy=True, frame_skip=RL_FRAME_SKIP, protocol=protocol, algo=algo,
                              variant=entry))
    return out


_CLASS_NAMES = {c.__name__ for c in CONTROLLERS.values()} | set(CONTROLLERS)
#: Plugins that failed to load: ``{entry-point name: error}`` (shown by ``--list``; they never stop a run).
PLUGIN_ERRORS: dict[str, str] = {}


def _plugin_methods(taken: set[str]) -> list[Method]:
    from importlib.metadata import entry_points

    out = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in taken:
            PLUGIN_ERRORS[ep.name] = f"{ep.value}: the name {ep.name!r} is a built-in method's"
            continue
        try:
            out.append(user_method(ep.value, name=ep.name))
        except Exception as exc:  # a broken plugin is reported, never fatal
            PLUGIN_ERRORS[ep.name] = f"{ep.value}: {type(exc).__name__}: {exc}"
    return out


@lru_cache(maxsize=None)
def user_method(path: str, name: str | None = None) -> Method:
    """The :class:`Method` of ``module:attr``: an :class:`~baselines.Agent` subclass or a callable returning one.

    ``module`` is imported from the installed packages or the current directory. The method's name is
    ``name`` (an entry point's), else the class's ``key``, else the attribute's name. A class that is ``needs_env`` is built with ``cls.from_env(env)``; a callable with one
    parameter gets the env. It runs one env per seed, under the run's protocol (``sim`` if the class
    is ``privileged``).

    Raises:
        ValueError: not ``module:attr``, not importable, not an Agent or a callable, or a name that
            is a built-in method's.
    """
    if not is_class_path(path):
        raise ValueError(f"method {path!r}: a method of your own is given as module:attr (my_pkg.my_module:factory)")
    module, _, attr = path.partition(":")
    if "" not in sys.path and str(Path.cwd()) not in sys.path:
        sys.path.insert(0, str(Path.cwd()))  # as ``python -m`` would: modules beside you import (workers inherit it)
    try:
        obj = getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        raise ValueError(f"method {path!r}: cannot import {module} ({exc})") from None
    except AttributeError:
        raise ValueError(f"method {path!r}: {module} has no {attr!r}") from None
    cls = obj if isinstance(obj, type) else None
    if cls is not None and not issubclass(cls, Agent):
        raise ValueError(f"method {path!r}: {cls.__name__} is not a baselines.Agent subclass")
    if cls is None and not callable(obj):
        raise ValueError(f"method {path!r}: neither an Agent subclass nor a callable returning one")
    key = name or (cls.key if cls is not None and cls.key != Agent.key else attr.lower())
    if name is None and key in _BUILTIN:
        raise ValueError(f"method {path!r}: its name {key!r} is a built-in method's; give the class another key")
    if not re.match(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", key):
        raise ValueError(f"method {path!r}: its name {key!r} must be letters, digits, '_', '.', '-'")
    if cls is not None:
        make = cls.build
    else:
        takes_env = any(p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                        for p in inspect.signature(obj).parameters.values())
        make = (lambda env: obj(env)) if takes_env else (lambda env: obj())
    label = (cls.label if cls is not None else "") or (inspect.getdoc(obj) or "").split("\n")[0] or path
    return Method(key, f"{label} ({path})", "single", _checked(make, path),
                  protocol="sim" if cls is not None and cls.privileged else None, source=path)


def _checked(make: Callable[[Any], Any], path: str) -> Callable[[Any], Agent]:
    def build(env: Any) -> Agent:
        agent = make(env)
        if not isinstance(agent, Agent):
            raise TypeError(f"method {path}: built a {type(agent).__name__}, not a baselines.Agent")
        return agent

    return build


def source_hash(m: Method) -> str | None:
    """A hash of a user method's source files (its package's ``.py`` files, or its module's), else ``None``."""
    return None if m.source is None else _source_hash(m.source)


@lru_cache(maxsize=None)  # once per process: every unit of a run asks
def _source_hash(source: str) -> str:
    module = sys.modules.get(source.partition(":")[0]) or importlib.import_module(source.partition(":")[0])
    top = sys.modules.get(module.__name__.partition(".")[0], module)
    files = [Path(f) for f in [getattr(top, "__file__", None)] if f]
    if files and files[0].name == "__init__.py":
        files = sorted(files[0].parent.rglob("*.py"))
    h = hashlib.sha256(source.encode())
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


_BUILTIN: dict[str, Method] = {m.name: m for m in (
    *_controller_methods(), *_rl_methods(),
    Method("pretrained", "frozen pretrained SB3 residual (--pretrained RUN_DIR), deterministic", "sb3", rl=True,
           frame_skip=RL_FRAME_SKIP),
)}
#: Every named method: built-in, then installed plugins'.
METHODS: dict[str, Method] = {**_BUILTIN, **{m.name: m for m in _plugin_methods(set(_BUILTIN))}}

#: The default comparison: every non-RL method, the paper's law at the RL rate, one online SB3 residual.
DEFAULT_METHODS = ("fb_only", "fb_dob", "rlc", "rlc@100Hz", "rlc_filtered", "ilc_d", "ilc_pd_q", "ilc_norm_opt",
                   "ilc_gradient", "ilc_constrained", "ilc_datadriven", "oracle", "ppo_residual")


def method(name: str) -> Method:
    """The :class:`Method` of a name of :data:`METHODS` or of a ``module:attr`` path (:func:`user_method`).

    Raises:
        ValueError: neither.
    """
    if name in METHODS:
        return METHODS[name]
    if ":" in name:
        return user_method(name)
    raise ValueError(f"unknown method {name!r}; valid: {', '.join(METHODS)}, or module:attr of your own")


_RATE = re.compile(r"^(\d+(?:\.\d+)?)\s*(k?)hz$", re.IGNORECASE)


@dataclass(frozen=True)
class MethodRun:
    """A method at a control rate: what one row of the tables is.

    Attributes:
        name: the method's name (a :data:`METHODS` key, or a user method's key).
        frame_skip: simulation steps per agent step.
        label: the row label ``name@rate``, e.g. ``rlc@1kHz``, ``ppo_residual@100Hz``.
        source: a user method's ``module:attr`` as given (``None`` for named methods).
    """

    name: str
    frame_skip: int
    label: str
    source: str | None = None

    @property
    def method(self) -> Method:
        """The :class:`Method` (a name of :data:`METHODS`, or a user's ``module:attr``)."""
        return method(self.source or self.name)


def resolve_method(spec: str, frame_skip: int = 1, sim_dt: float = SIM_DT_S, n_steps: int = STEPS_PER_TRIAL) -> MethodRun:
    """``"rlc"`` or ``"rlc@100Hz"`` -> :class:`MethodRun`.

    Without a rate a method runs at its own default (the SB3 residuals at 100 Hz) or at the
    benchmark's ``frame_skip``. Raises ``ValueError`` for an unknown name or a rate that is not a
    whole divisor of the simulation rate dividing the trial.
    """
    name, at, rate = str(spec).strip().partition("@")
    if at and not rate.strip():
        raise ValueError(f"method {spec!r}: nothing after '@'; give a rate such as 100Hz or 1kHz")
    m_ = method(name)
    fs = m_.frame_skip or frame_skip
    if rate:
        m = _RATE.match(rate.strip())
        if not m:
            raise ValueError(f"method {spec!r}: rate must look like 100Hz or 1kHz")
        hz = float(m.group(1)) * (1000.0 if m.group(2) else 1.0)
        fs = round(1.0 / (hz * sim_dt)) if hz > 0 else 0
        if fs < 1 or abs(fs * hz * sim_dt - 1.0) > 1e-9 or n_steps % fs:
            raise ValueError(f"method {spec!r}: {hz:g} Hz is not the simulation rate {1 / sim_dt:g} Hz divided by "
                             f"a whole number of steps that divides the {n_steps} steps of a trial")
    return MethodRun(m_.name, int(fs), f"{m_.name}@{rate_label(1.0 / (fs * sim_dt))}", m_.source)


def run_unit(run: MethodRun, scenario: str, seeds: list[int], n_trials: int, env_kwargs: dict[str, Any],
             options: dict[str, Any] | None = None) -> dict[int, list[dict[str, Any]]]:
    """Run ``run`` (a method at a rate) on ``scenario`` for every seed: ``{seed: [trial metrics, ...]}``.

    ``env_kwargs`` holds the benchmark-wide env settings (time law, reset mode, limits);
    ``options`` method-specific settings (e.g. ``pretrained`` run directory). Trial metric dicts
    of noisy methods carry ``greedy_*`` entries (shadow trials); those of the others do not (their
    greedy value is the online one).
    """
    m = run.method
    kw = {**env_kwargs, **m.env_kwargs, "scenario": scenario, "frame_skip": run.frame_skip}
    if m.protocol is not None:
        kw["protocol"] = m.protocol
    options = dict(options or {})
    if m.kind == "vector":
        venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=len(seeds), vectorization_mode="vector_entry_point",
                            autoreset_mode="disabled", **kw)
        if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
            logs = run_trials_vector(venv, m.make_agent(), n_trials, seed=seeds[0])
        else:  # arbitrary seeds: one batch per seed keeps the convention exact
            logs = []
            for s in seeds:
                one = gym.make_vec(dolc_gym.ENV_ID, num_envs=1, vectorization_mode="vector_entry_point",
                                   autoreset_mode="disabled", **kw)
                logs += run_trials_vector(one, m.make_agent(), n_trials, seed=s)
        return {s: log.metrics for s, log in zip(seeds, logs)}
    if m.kind == "single":
        out = {}
        for s in seeds:
            env = dolc_gym.make_env(**kw)  # the TimeLimit fitted to the task's trial
            out[s] = run_trials(env, m.make_agent(env), n_trials, seed=s).metrics
            env.close()
        return out
    if m.kind == "sb3":
        from .rl import run_sb3_unit

        return run_sb3_unit(m, kw, seeds, n_trials, options)
    raise ValueError(f"unknown method kind {m.kind!r}")

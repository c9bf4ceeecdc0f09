"""Hyperparameters: one YAML file per algorithm in rl-baselines3-zoo's format, read by the zoo and by us.

File layout (``train/hyperparams/{sac,td3,ppo,tqc,crossq}.yml``)::

    dolc_gym/TwoLinkDOB-v0:               # the env id: what `python -m rl_zoo3.train --env ...` reads
      n_timesteps: 4000                   # zoo keys ...
      policy: MlpPolicy
      normalize: false                    # fixed observation scales (train.wrappers.OBS_SCALE)
      n_envs: 1
      env_kwargs: {frame_skip: 10, scenario: nominal}
      env_wrapper:
        - train.wrappers.zoo_residual_wrapper:        # ResidualWrapper settings, incl. the base
            residual_scale_nm: [50.0, 15.0]
            base: {agent: ZeroFeedforward, kwargs: {}}
      callback:
        - train.warmup.ResidualStart: {initial_std: 0.05}   # zero-init, small std, policy warm-up
      learning_rate: 1.0e-3               # ... and every other key is a keyword of the SB3 algorithm
      policy_kwargs: {net_arch: [256, 256]}
    hybrid:                               # a variant: merged over the env-id entry (`--variant hybrid`)
      env_wrapper:
        - train.wrappers.zoo_residual_wrapper:
            base: {agent: RepetitiveLearningController, kwargs: {memory_filter_hz: 20.0}}

The zoo reads only the env-id entry. This module reads it too and turns it into the *resolved*
form the training script works with (and writes to ``config.yaml``)::

    {"env": env_kwargs without scenario, "scenario": ..., "wrapper": wrapper settings,
     "base": {"agent": ..., "kwargs": ...}, "start": ResidualStart settings, "n_envs": 1,
     "n_timesteps": ..., "noise_type"/"noise_std", "native_arms": arms of the native vector env
     (0: SB3's make_vec_env; project variants only), and the SB3 keywords}

Resolution order: the env-id entry, then the ``--variant`` entry (deep merge; a ``base`` replaces
the base as a whole), then each ``--override key=value`` on the resolved form (dotted keys reach into
nested dicts: ``policy_kwargs.net_arch=[16,16]``, ``env.frame_skip=20``, ``wrapper.reward_scale=0.1``,
``base={agent: PDTypeILC, kwargs: {lead: 1}}``). Values are parsed as YAML, with ``1e-3``-style
floats accepted; a value for an existing float key may be written as an int. Every key is checked:
unknown keys raise :class:`ConfigError` naming them (with the closest valid key); SB3 keywords are
read from the algorithm's signature, env/wrapper/start/base keys from theirs.

SB3 values written as strings are converted by :func:`sb3_kwargs`: ``activation_fn`` (``relu``,
``tanh``, ...), ``lin_<x>`` linear schedules for ``learning_rate`` / ``clip_range``, list
``train_freq`` -> tuple, and ``noise_type`` (``normal`` / ``ornstein-uhlenbeck``) with
``noise_std`` -> ``action_noise`` (as the zoo does).
"""

from __future__ import annotations

import copy
import difflib
import inspect
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

import dolc_gym
from dolc_gym.io import to_jsonable

from . import algos as _algos
from .algos import ALGOS, AlgorithmError

__all__ = [
    "ALGOS",
    "ConfigError",
    "ENV_ID",
    "HYPERPARAMS_DIR",
    "LinearSchedule",
    "START_CALLBACK",
    "WRAPPER_CALLABLE",
    "algo_class",
    "apply_override",
    "from_zoo",
    "load_hyperparams",
    "parse_override",
    "parse_value",
    "read_entries",
    "sb3_kwargs",
    "validate_config",
]

#: The env id the files are keyed by (``python -m rl_zoo3.train --env dolc_gym/TwoLinkDOB-v0``).
ENV_ID = dolc_gym.ENV_ID
#: The zoo's ``env_wrapper`` entry (and the only wrapper the files may name).
WRAPPER_CALLABLE = "train.wrappers.zoo_residual_wrapper"
#: The zoo's ``callback`` entry (and the only callback the files may name).
START_CALLBACK = "train.warmup.ResidualStart"
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: Keys of the resolved form that are not SB3 keywords, with their expected types.
RUN_KEYS: dict[str, type | tuple[type, ...]] = {
    "env": dict, "scenario": str, "wrapper": dict, "base": (dict, type(None)), "start": dict, "n_envs": int,
    "n_timesteps": int, "noise_type": (str, type(None)), "noise_std": (float, int, list), "native_arms": int,
}
#: Zoo keys of an entry that map onto the resolved form (everything else is an SB3 keyword).
ZOO_KEYS = ("n_timesteps", "policy", "normalize", "n_envs", "env_kwargs", "env_wrapper", "callback", "noise_type",
            "noise_std")
#: SB3 keywords set by the training script, never by a config.
_RESERVED = {"self", "env", "seed", "verbose", "device", "tensorboard_log", "_init_setup_model"}
#: Env settings fixed by the script (`scenario` comes from --scenario; metrics need `record`).
_ENV_RESERVED = {"self", "scenario", "record", "render_mode"}
_ACTIVATIONS = ("relu", "tanh", "elu", "leaky_relu", "gelu", "silu")
_FLOAT_RE = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)$")


class ConfigError(ValueError):
    """A hyperparameter file or override is malformed or names an unknown key."""


class LinearSchedule:
    """``initial * progress_remaining`` (SB3 calls it with progress going 1 -> 0); picklable."""

    def __init__(self, initial: float) -> None:
        self.initial = float(initial)

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.initial

    def __repr__(self) -> str:
        return f"lin_{self.initial:g}"


def algo_class(algo: str):
    """The SB3 class of ``algo`` (:func:`train.algos.algo_class`; an unknown one is a :class:`ConfigError`)."""
    try:
        return _algos.algo_class(algo)
    except AlgorithmError as exc:
        raise ConfigError(str(exc)) from None


def _params(fn) -> set[str]:
    return {n for n, p in inspect.signature(fn).parameters.items()
            if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}


def _env_keys() -> set[str] | None:
    """Keyword arguments of ``TwoLinkDOBEnv`` (read from its builder if it takes ``**kwargs``)."""
    from dolc_gym.envs import TwoLinkDOBEnv

    params = inspect.signature(TwoLinkDOBEnv.__init__).parameters
    if not any(p.kind == p.VAR_KEYWORD for p in params.values()):
        return _params(TwoLinkDOBEnv.__init__) - _ENV_RESERVED
    try:
        from dolc_gym.sim import SimSettings

        return _params(SimSettings.build) - _ENV_RESERVED - {"cls"}
    except (ImportError, AttributeError):
        return None  # unknown: the env validates its settings when the run builds it


def _unknown(kind: str, bad: list[str], valid: set[str], hint: str = "") -> ConfigError:
    close = [m for b in bad for m in difflib.get_close_matches(b, sorted(valid), n=1)]
    did = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
    return ConfigError(f"unknown {kind} {bad}{did}{hint}; valid: {', '.join(sorted(valid))}")


def _valid_keys(algo: str, cfg: dict[str, Any]) -> dict[str, set[str] | None]:
    """Valid keys per section (``None``: free-form)."""
    from .warmup import ResidualStart
    from .wrappers import ResidualWrapper

    cls = algo_class(algo)
    top = (_params(cls.__init__) - _RESERVED) | set(RUN_KEYS)
    policy = cfg.get("policy", "MlpPolicy")
    pcls = cls.policy_aliases.get(policy) if isinstance(policy, str) else None
    if pcls is None:
        raise ConfigError(f"policy must be one of {sorted(cls.policy_aliases)}, got {policy!r}")
    return {
        "": top,
        "env": _env_keys(),
        "wrapper": _params(ResidualWrapper.__init__) - {"self", "env", "base"},
        "start": _params(ResidualStart.__init__) - {"self", "verbose"},
        "policy_kwargs": _params(pcls.__init__) - {"self", "observation_space", "action_space", "lr_schedule"},
    }


def validate_config(algo: str, cfg: dict[str, Any]) -> None:
    """Raise :class:`ConfigError` on unknown keys, wrongly typed run-level keys or a bad base."""
    from .bases import BaseSpecError, normalize_spec

    valid = _valid_keys(algo, cfg)
    unknown = sorted(set(cfg) - valid[""])
    if unknown:
        raise _unknown(f"{algo} hyperparameter(s)", unknown, valid[""])
    for key, typ in RUN_KEYS.items():
        if key in cfg and (not isinstance(cfg[key], typ) or (typ is int and isinstance(cfg[key], bool))):
            raise ConfigError(f"{key} must be of type {typ}, got {cfg[key]!r}")
    for section in ("env", "wrapper", "start", "policy_kwargs"):
        sub = cfg.get(section)
        if sub is None:
            continue
        if not isinstance(sub, dict):
            raise ConfigError(f"{section} must be a mapping, got {sub!r}")
        bad = sorted(set(sub) - valid[section]) if valid[section] is not None else []
        if section == "env" and "scenario" in sub:
            bad = sorted(set(bad) | {"scenario"})
        if bad:
            hint = " (the scenario is set with --scenario)" if "scenario" in bad else ""
            raise _unknown(f"{section} key(s)", bad, valid[section] or set(), hint)
    try:
        normalize_spec(cfg.get("base"))
    except BaseSpecError as exc:
        raise ConfigError(str(exc)) from None
    if "n_envs" in cfg and cfg["n_envs"] < 1:
        raise ConfigError(f"n_envs must be >= 1, got {cfg['n_envs']}")


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``over``; nested dicts merge key by key (copies, inputs untouched).

    Not ``OmegaConf.merge`` (tried for issue 23): it raises on a list over a mapping or a mapping over a list (a
    variant's ``net_arch: {pi: [...], qf: [...]}`` over ``[256, 256]``), and the adapter is as long as this function.
    """
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _named_entries(value: Any, key: str, where: str) -> list[tuple[str, dict[str, Any]]]:
    """The zoo's ``env_wrapper`` / ``callback`` value as ``[(dotted name, kwargs)]``."""
    if value is None:
        return []
    items = value if isinstance(value, list) else [value]
    out = []
    for item in items:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            (name, kwargs), = item.items()
            if kwargs is not None and not isinstance(kwargs, dict):
                raise ConfigError(f"{where}: {key} entry {name!r} must map to keyword arguments, got {kwargs!r}")
            out.append((name, dict(kwargs or {})))
        else:
            raise ConfigError(f"{where}: {key} entries must be a name or {{name: {{kwargs}}}}, got {item!r}")
    return out


def from_zoo(entry: dict[str, Any], where: str = "entry") -> dict[str, Any]:
    """The resolved form (module docstring) of one zoo-format entry (a full one or a variant)."""
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: must be a mapping, got {entry!r}")
    out: dict[str, Any] = {k: copy.deepcopy(v) for k, v in entry.items() if k not in ZOO_KEYS}
    for key in ("n_timesteps", "policy", "n_envs", "noise_type", "noise_std"):
        if key in entry:
            out[key] = copy.deepcopy(entry[key])
    if entry.get("normalize", False) not in (False, None):
        raise ConfigError(f"{where}: normalize must be false: the residual's observations are divided by fixed, "
                          "documented scales (train.wrappers.OBS_SCALE), which the checkpoints rely on")
    if "env_kwargs" in entry:
        env = entry["env_kwargs"]
        if not isinstance(env, dict):
            raise ConfigError(f"{where}: env_kwargs must be a mapping, got {env!r}")
        env = dict(env)
        if "scenario" in env:
            out["scenario"] = env.pop("scenario")
        out["env"] = env
    for name, kwargs in _named_entries(entry.get("env_wrapper"), "env_wrapper", where):
        if name != WRAPPER_CALLABLE:
            raise ConfigError(f"{where}: env_wrapper {name!r} is not supported; the residual task is {WRAPPER_CALLABLE}")
        if "base" in kwargs:
            out["base"] = kwargs.pop("base")
        out["wrapper"] = kwargs
    for name, kwargs in _named_entries(entry.get("callback"), "callback", where):
        if name != START_CALLBACK:
            raise ConfigError(f"{where}: callback {name!r} is not supported; the files name {START_CALLBACK}")
        out["start"] = kwargs
    return out


def _merge_variant(cfg: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = deep_merge({k: v for k, v in cfg.items() if k != "base"}, {k: v for k, v in over.items() if k != "base"})
    out["base"] = copy.deepcopy(over["base"] if "base" in over else cfg.get("base"))
    if out["base"] is None:
        del out["base"]
    return out


def parse_value(text: str) -> Any:
    """Parse an override value: YAML (``16``, ``true``, ``[64, 64]``, ``null``) plus ``1e-3`` floats."""
    t = text.strip()
    if _FLOAT_RE.match(t):
        return float(t)
    try:
        v = yaml.safe_load(t)
    except yaml.YAMLError as exc:
        raise ConfigError(f"cannot parse value {text!r}: {str(exc).splitlines()[0]}") from None
    return _floats(v)


def _floats(v: Any) -> Any:
    """``1e-3``-style strings as floats, at any depth of lists and mappings (YAML 1.1 leaves them strings)."""
    if isinstance(v, str) and _FLOAT_RE.match(v):
        return float(v)
    if isinstance(v, list):
        return [_floats(x) for x in v]
    if isinstance(v, dict):
        return {k: _floats(x) for k, x in v.items()}
    return v


def parse_override(item: str) -> tuple[list[str], Any]:
    """``"a.b=value"`` -> ``(["a", "b"], parsed value)``."""
    if "=" not in item:
        raise ConfigError(f"override {item!r} must look like key=value")
    key, text = item.split("=", 1)
    path = key.strip().split(".")
    if not all(path):
        raise ConfigError(f"override {item!r} has an empty key")
    try:
        return path, parse_value(text)
    except ConfigError as exc:
        raise ConfigError(f"override {item!r}: {exc}") from None


def _coerce_like(old: Any, new: Any, key: str) -> Any:
    """Keep an override's type consistent with the value it replaces."""
    if old is None or new is None:
        return new
    if isinstance(old, bool) != isinstance(new, bool):
        raise ConfigError(f"{key} expects a {type(old).__name__}, got {new!r}")
    if isinstance(old, float) and isinstance(new, int):
        return float(new)
    if isinstance(old, int) and isinstance(new, float):
        raise ConfigError(f"{key} expects an int, got {new!r}")
    return new


def apply_override(cfg: dict[str, Any], path: list[str], value: Any) -> None:
    """Set ``cfg[path[0]][path[1]]... = value`` in place, creating nested dicts as needed.

    Not ``OmegaConf.update``: it silently replaces a non-mapping on the path by a mapping and reads ``a[0]`` as a
    list index; here both are errors (an unknown key, with the closest valid one).
    """
    node = cfg
    for i, k in enumerate(path[:-1]):
        nxt = node.get(k)
        if nxt is None:
            nxt = node[k] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"{'.'.join(path[:i + 1])} is not a mapping; cannot set {'.'.join(path)}")
        node = nxt
    key = path[-1]
    node[key] = _coerce_like(node.get(key), value, ".".join(path))


def read_entries(algo: str, path: str | Path | None = None) -> tuple[Path, dict[str, Any]]:
    """``(file, its top-level mapping)`` of ``algo``'s hyperparameter file (default ``train/hyperparams/<algo>.yml``)."""
    algo_class(algo)
    if path is None:
        stem = _algos.resolve(algo).file
        if not stem:
            raise ConfigError(f"--algo {algo} subclasses no built-in algorithm: give its hyperparameters with "
                              "--hyperparams FILE (rl-baselines3-zoo's format)")
        path = HYPERPARAMS_DIR / f"{stem}.yml"
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no hyperparameter file {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict) or not isinstance(data.get(ENV_ID), dict):
        raise ConfigError(f"{path} must be a mapping with an entry {ENV_ID!r} (rl-baselines3-zoo's format)")
    return path, data


def load_hyperparams(algo: str, scenario: str | None = None, overrides: list[str] | tuple[str, ...] = (),
                     path: str | Path | None = None, variant: str | None = None,
                     env: dict[str, Any] | None = None) -> dict[str, Any]:
    """Resolved hyperparameters of ``algo``: the env-id entry, the variant, the overrides (module docstring).

    Args:
        algo: one of :data:`ALGOS`.
        scenario: the scenario spec; replaces the file's ``env_kwargs.scenario`` (default ``nominal``).
        overrides: ``"key=value"`` strings on the resolved form, applied in order.
        path: the YAML file; default ``train/hyperparams/<algo>.yml``.
        variant: a top-level entry of the file merged over the env-id entry (e.g. ``"hybrid"``).
        env: env settings set after the overrides, as values (the benchmark's time law, limits, protocol).

    Raises:
        ConfigError: missing file or entry, a zoo key this project does not support, a malformed
            override, an unknown key.
    """
    path, data = read_entries(algo, path)
    cfg = from_zoo(data[ENV_ID], f"{path}: {ENV_ID}")
    validate_config(algo, cfg)
    if variant is not None:
        if variant == ENV_ID or variant not in data:
            options = sorted(k for k in data if k != ENV_ID)
            raise ConfigError(f"{path}: no variant {variant!r}; valid: {options}")
        cfg = _merge_variant(cfg, from_zoo(data[variant] or {}, f"{path}: {variant}"))
    for item in overrides:
        apply_override(cfg, *parse_override(item))
    for key, value in (env or {}).items():
        apply_override(cfg, ["env", str(key)], to_jsonable(value, nonfinite="keep"))
    if scenario is not None:
        cfg["scenario"] = scenario
    cfg.setdefault("scenario", "nominal")
    validate_config(algo, cfg)
    return cfg


def _schedule(value: Any, key: str) -> Any:
    if isinstance(value, str):
        if value.startswith("lin_"):
            try:
                return LinearSchedule(float(value[4:]))
            except ValueError:
                pass
        raise ConfigError(f"{key} must be a number or 'lin_<number>', got {value!r}")
    return value


def sb3_kwargs(algo: str, cfg: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments for the SB3 algorithm class from a resolved config (run-level keys removed)."""
    import torch.nn as nn
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    kw = {k: copy.deepcopy(v) for k, v in cfg.items() if k not in RUN_KEYS}
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in kw and kw[key] is not None:
            kw[key] = _schedule(kw[key], key)
    if isinstance(kw.get("train_freq"), list):
        kw["train_freq"] = tuple(kw["train_freq"])
    pk = kw.get("policy_kwargs")
    if pk and isinstance(pk.get("activation_fn"), str):
        name = pk["activation_fn"]
        if name not in _ACTIVATIONS:
            raise ConfigError(f"activation_fn must be one of {list(_ACTIVATIONS)}, got {name!r}")
        pk["activation_fn"] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU,
                               "gelu": nn.GELU, "silu": nn.SiLU}[name]
    noise = cfg.get("noise_type")
    if noise is not None:
        sigma = np.broadcast_to(np.asarray(cfg.get("noise_std", 0.1), dtype=np.float64), (2,)).copy()
        if noise == "normal":
            kw["action_noise"] = NormalActionNoise(np.zeros(2), sigma)
        elif noise == "ornstein-uhlenbeck":
            kw["action_noise"] = OrnsteinUhlenbeckActionNoise(np.zeros(2), sigma)
        else:
            raise ConfigError(f"noise_type must be 'normal', 'ornstein-uhlenbeck' or null, got {noise!r}")
    return kw

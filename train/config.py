"""Hyperparameters: one YAML file per algorithm, ``default`` + per-scenario overrides + ``--override``.

File layout (``train/hyperparams/{sac,td3,ppo}.yml``, in the rl-baselines3-zoo manner)::

    default:                      # applies to every scenario
      env: {frame_skip: 10}       # TwoLinkDOBEnv settings (not `scenario`: that is --scenario)
      wrapper: {...}              # ResidualWrapper settings (residual_scale_nm, reward_scale, ...)
      rlc: {}                     # RepetitiveLearningController settings (base="rlc" only)
      n_envs: 1                   # envs of SB3's make_vec_env, sharing one trial sequence
      zero_init: true             # last policy layer zero: training starts at the base controller
      policy: MlpPolicy           # ... and every other key is a keyword of the SB3 algorithm
      learning_rate: 1.0e-3
      policy_kwargs: {net_arch: [64, 64], activation_fn: relu}
      base_rlc:                   # merged over its entry when --base rlc (the hybrid)
        wrapper: {residual_scale_nm: [10.0, 5.0]}
    payload+coulomb:              # a scenario spec, exactly as passed to --scenario
      learning_rate: 5.0e-4       # overrides `default` key by key (nested dicts merge)

Resolution order: ``default``, its ``base_rlc`` (with ``--base rlc``), the scenario's entry, its
``base_rlc``, then each ``--override key=value`` (dotted keys reach into nested dicts:
``policy_kwargs.net_arch=[16,16]``, ``env.frame_skip=20``).
Values are parsed as YAML, with ``1e-3``-style floats accepted; a value for an existing float key
may be written as an int. Every key is checked: unknown keys raise ``ConfigError`` listing the
valid ones (SB3 keywords are read from the algorithm's signature, env/wrapper/rlc keys from theirs).

SB3 values written as strings are converted by :func:`sb3_kwargs`: ``activation_fn`` (``relu``,
``tanh``, ...), ``lin_<x>`` linear schedules for ``learning_rate`` / ``clip_range``, list
``train_freq`` -> tuple, and ``noise_type`` (``normal`` / ``ornstein-uhlenbeck``) with
``noise_std`` -> ``action_noise``.
"""

from __future__ import annotations

import copy
import inspect
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = [
    "ALGOS",
    "ConfigError",
    "HYPERPARAMS_DIR",
    "LinearSchedule",
    "algo_class",
    "apply_override",
    "load_hyperparams",
    "parse_override",
    "parse_value",
    "sb3_kwargs",
    "validate_config",
]

#: Algorithms with a hyperparameter file.
ALGOS = ("sac", "td3", "ppo")
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: Keys of a config entry that are not SB3 keywords, with their expected types.
RUN_KEYS: dict[str, type | tuple[type, ...]] = {
    "env": dict, "wrapper": dict, "rlc": dict, "n_envs": int, "zero_init": bool,
    "noise_type": (str, type(None)), "noise_std": (float, int, list),
}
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
    """The SB3 class of ``algo`` (``"sac"``, ``"td3"``, ``"ppo"``)."""
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"sac": SAC, "td3": TD3, "ppo": PPO}
    if algo not in classes:
        raise ConfigError(f"unknown algo {algo!r}; valid: {list(ALGOS)}")
    return classes[algo]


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


def _valid_keys(algo: str, cfg: dict[str, Any]) -> dict[str, set[str] | None]:
    """Valid keys per section (``None``: free-form)."""
    from baselines.rlc import RepetitiveLearningController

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
        "wrapper": _params(ResidualWrapper.__init__) - {"self", "env", "base", "rlc_kwargs", "base_agent"},
        "rlc": _params(RepetitiveLearningController.__init__) - {"self"},
        "policy_kwargs": _params(pcls.__init__) - {"self", "observation_space", "action_space", "lr_schedule"},
    }


def validate_config(algo: str, cfg: dict[str, Any]) -> None:
    """Raise :class:`ConfigError` on unknown keys or wrongly typed run-level keys."""
    valid = _valid_keys(algo, cfg)
    unknown = sorted(set(cfg) - valid[""])
    if unknown:
        raise ConfigError(f"unknown {algo} hyperparameter(s) {unknown}; valid: {sorted(valid[''])}")
    for key, typ in RUN_KEYS.items():
        if key in cfg and (not isinstance(cfg[key], typ) or (typ is int and isinstance(cfg[key], bool))):
            raise ConfigError(f"{key} must be of type {typ}, got {cfg[key]!r}")
    for section in ("env", "wrapper", "rlc", "policy_kwargs"):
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
            raise ConfigError(f"unknown {section} key(s) {bad}{hint}; valid: {sorted(valid[section])}")
    if "n_envs" in cfg and cfg["n_envs"] < 1:
        raise ConfigError(f"n_envs must be >= 1, got {cfg['n_envs']}")


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``over``; nested dicts merge key by key (copies, inputs untouched)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_value(text: str) -> Any:
    """Parse an override value: YAML (``16``, ``true``, ``[64, 64]``, ``null``) plus ``1e-3`` floats."""
    t = text.strip()
    if _FLOAT_RE.match(t):
        return float(t)
    try:
        v = yaml.safe_load(t)
    except yaml.YAMLError as exc:
        raise ConfigError(f"cannot parse value {text!r}: {exc}") from None
    if isinstance(v, list):  # YAML leaves "1e-3" inside lists as a string too
        v = [float(x) if isinstance(x, str) and _FLOAT_RE.match(x) else x for x in v]
    return v


def parse_override(item: str) -> tuple[list[str], Any]:
    """``"a.b=value"`` -> ``(["a", "b"], parsed value)``."""
    if "=" not in item:
        raise ConfigError(f"override {item!r} must look like key=value")
    key, text = item.split("=", 1)
    path = key.strip().split(".")
    if not all(path):
        raise ConfigError(f"override {item!r} has an empty key")
    return path, parse_value(text)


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
    """Set ``cfg[path[0]][path[1]]... = value`` in place, creating nested dicts as needed."""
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


def load_hyperparams(algo: str, scenario: str, overrides: list[str] | tuple[str, ...] = (),
                     path: str | Path | None = None, base: str = "feedback") -> dict[str, Any]:
    """Resolved hyperparameters of ``algo`` for ``scenario``: default, scenario entry, overrides.

    Args:
        algo: ``"sac"``, ``"td3"`` or ``"ppo"``.
        scenario: the scenario spec (``"nominal"``, ``"payload+coulomb"``, ...).
        overrides: ``"key=value"`` strings, applied in order.
        path: the YAML file; default ``train/hyperparams/<algo>.yml``.
        base: ``"feedback"`` or ``"rlc"``; with ``"rlc"`` the entries' ``base_rlc`` sections apply.

    Raises:
        ConfigError: missing file or ``default`` entry, malformed override, unknown key.
    """
    algo_class(algo)
    path = Path(path) if path is not None else HYPERPARAMS_DIR / f"{algo}.yml"
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no hyperparameter file {path}") from None
    if not isinstance(data, dict) or not isinstance(data.get("default"), dict):
        raise ConfigError(f"{path} must be a mapping with a 'default' entry")
    if base not in ("feedback", "rlc"):
        raise ConfigError(f"unknown base {base!r}; valid: ['feedback', 'rlc']")
    cfg: dict[str, Any] = {}
    for name in ("default", scenario):
        entry = data.get(name) or {}
        if not isinstance(entry, dict):
            raise ConfigError(f"{path}: entry {name!r} must be a mapping")
        entry = dict(entry)
        hybrid = entry.pop("base_rlc", None) or {}
        if not isinstance(hybrid, dict) or "base_rlc" in hybrid:
            raise ConfigError(f"{path}: {name}.base_rlc must be a mapping without its own base_rlc")
        if name == "default":
            validate_config(algo, deep_merge(entry, hybrid))  # keys of base_rlc are checked even when unused
        cfg = deep_merge(cfg, entry)
        if base == "rlc":
            cfg = deep_merge(cfg, hybrid)
    for item in overrides:
        apply_override(cfg, *parse_override(item))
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

"""The algorithms: one table from a name to its SB3 class and policy class, as rl-baselines3-zoo's ``ALGOS``.

Every algorithm with a hyperparameter file ``train/hyperparams/<name>.yml`` is in :data:`ALGOS`;
the benchmark's ``<name>_residual`` and ``<name>_<variant>`` methods are generated from this table
and the variants each file holds (:mod:`bench.methods`). Adding an algorithm is one row here and
its YAML file.

An SB3-compatible class outside the table is named by its import path (``my_pkg.algos:MySAC``,
:func:`resolve`): it trains with ``dolc-train --algo my_pkg.algos:MySAC`` on the hyperparameter
file of the built-in algorithm it subclasses (or ``--hyperparams FILE``). Its run directories
load with the built-in policy class its policy is (the allow-list :func:`policy_classes`): a run
directory never names code to import.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from typing import Any

__all__ = ["Algorithm", "ALGOS", "AlgorithmError", "resolve", "algo_class", "policy_classes", "is_class_path"]


class AlgorithmError(ValueError):
    """An algorithm name that is neither in :data:`ALGOS` nor an importable SB3-compatible class."""


@dataclass(frozen=True)
class Algorithm:
    """One algorithm.

    Attributes:
        name: the name used by ``--algo``, the hyperparameter file and the run directories.
        cls: import path of the SB3 class (``module:Class``).
        policy: import path of the policy class its ``MlpPolicy`` is (``module:Class``).
        package: the distribution that provides it (named in the error when it is missing).
        file: the hyperparameter file's stem (``train/hyperparams/<file>.yml``).
        label: the name as written in prose and tables' legends (``CrossQ``).
    """

    name: str
    cls: str
    policy: str
    package: str
    file: str
    label: str = ""

    @property
    def policy_name(self) -> str:
        """The policy class's name (``type(policy).__name__``), as ``agent.json`` records it."""
        return self.policy.rpartition(":")[2]


#: Built-in algorithms (SB3: SAC, TD3, PPO; sb3-contrib: TQC, CrossQ).
ALGOS: dict[str, Algorithm] = {a.name: a for a in (
    Algorithm("sac", "stable_baselines3:SAC", "stable_baselines3.sac.policies:SACPolicy", "stable-baselines3", "sac", "SAC"),
    Algorithm("td3", "stable_baselines3:TD3", "stable_baselines3.td3.policies:TD3Policy", "stable-baselines3", "td3", "TD3"),
    Algorithm("ppo", "stable_baselines3:PPO", "stable_baselines3.common.policies:ActorCriticPolicy",
              "stable-baselines3", "ppo", "PPO"),
    Algorithm("tqc", "sb3_contrib:TQC", "sb3_contrib.tqc.policies:TQCPolicy", "sb3-contrib", "tqc", "TQC"),
    Algorithm("crossq", "sb3_contrib:CrossQ", "sb3_contrib.crossq.policies:CrossQPolicy", "sb3-contrib", "crossq", "CrossQ"),
)}

_PATH = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


def is_class_path(name: str) -> bool:
    """``"module.sub:Class"`` (an import path) rather than a table name."""
    return isinstance(name, str) and bool(_PATH.match(name))


def _load(path: str, package: str) -> Any:
    module, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        raise AlgorithmError(f"{path} needs {package}: pip install {package} ({exc})") from None
    except AttributeError:
        raise AlgorithmError(f"{module} has no {attr!r}") from None


def resolve(name: str) -> Algorithm:
    """The :class:`Algorithm` of a table name or of an SB3-compatible class path.

    A class path must name a subclass of SB3's ``BaseAlgorithm`` whose ``MlpPolicy`` is one of the
    built-in policy classes; its hyperparameter file is that of the built-in algorithm it subclasses.

    Raises:
        AlgorithmError: an unknown name, an unimportable path, or a class that does not qualify.
    """
    if name in ALGOS:
        return ALGOS[name]
    if not is_class_path(name):
        raise AlgorithmError(f"unknown algo {name!r}; valid: {', '.join(ALGOS)}, or an SB3 class path "
                             "such as my_pkg.algos:MySAC")
    cls = _load(name, name.partition(":")[0].partition(".")[0])
    from stable_baselines3.common.base_class import BaseAlgorithm

    if not (isinstance(cls, type) and issubclass(cls, BaseAlgorithm)):
        raise AlgorithmError(f"--algo {name}: not a Stable-Baselines3 algorithm class (a BaseAlgorithm subclass)")
    parent = next((a for a in ALGOS.values() if _maybe(a.cls) is not None and issubclass(cls, _maybe(a.cls))), None)
    policy = getattr(cls, "policy_aliases", {}).get("MlpPolicy")
    own = next((a for a in ALGOS.values() if policy is not None and _maybe(a.policy) is policy), None)
    if own is None:
        raise AlgorithmError(f"--algo {name}: its MlpPolicy must be one of the built-in policy classes "
                             f"({', '.join(a.policy_name for a in ALGOS.values())}), so that its run directories "
                             "load without importing code")
    return Algorithm(name, name, own.policy, name.partition(":")[0], parent.file if parent else "", cls.__name__)


def _maybe(path: str) -> Any:
    try:
        return _load(path, "")
    except AlgorithmError:
        return None


def algo_class(name: str) -> type:
    """The SB3 class of ``name`` (a table name or a class path, :func:`resolve`)."""
    algo = ALGOS.get(name) or resolve(name)
    return _load(algo.cls, algo.package)


def policy_classes() -> dict[str, tuple[str, str]]:
    """``{policy class name: (import path, package)}``: the policy classes a run directory may name."""
    return {a.policy_name: (a.policy, a.package) for a in ALGOS.values()}


def policy_class(name: str) -> type:
    """The built-in policy class called ``name`` (``SACPolicy``, ...), never anything else."""
    allowed = policy_classes()
    if name not in allowed:
        raise AlgorithmError(f"policy class {name!r} is not one of {sorted(allowed)}")
    return _load(*allowed[name])

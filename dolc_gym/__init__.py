"""dolc_gym: learning control of robot manipulators under disturbance observers.

Importing the package registers ``dolc_gym/TwoLinkDOB-v0`` with Gymnasium::

    import gymnasium as gym
    import dolc_gym  # noqa: F401
    env = gym.make("dolc_gym/TwoLinkDOB-v0")

(``gym.make("dolc_gym:dolc_gym/TwoLinkDOB-v0")`` imports the package itself.)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gymnasium as gym

from ._lazy import lazy_getattr
from .registration import DEFAULT_MAX_EPISODE_STEPS, ENV_ID, make_env  # noqa: F401  (DEFAULT_MAX_EPISODE_STEPS: kept for importers)

if TYPE_CHECKING:
    from .control import DisturbanceObserver, DOBConfig, FeedbackGains
    from .metrics import trial_metrics
    from .physics import ArmParams
    from .scenarios import SCENARIOS, make_scenario
    from .task import CircleTask

#: The package's names and the modules that define them, imported on first use (PEP 562): importing
#: the package costs Gymnasium only, so a tool's ``--help`` needs no numba or SciPy.
_LAZY = {"DisturbanceObserver": "control", "DOBConfig": "control", "FeedbackGains": "control",
         "trial_metrics": "metrics", "ArmParams": "physics", "SCENARIOS": "scenarios",
         "make_scenario": "scenarios", "CircleTask": "task"}


__getattr__ = lazy_getattr(__name__, _LAZY)


__version__ = "0.1.0"

# No registered max_episode_steps: the entry point (dolc_gym.registration.make_trial_env) wraps the env
# in a TimeLimit of its own trial's length, so env.spec.max_episode_steps follows frame_skip, period_s,
# sim_dt and task; an explicit gym.make(..., max_episode_steps=N) still wins (see dolc_gym.registration).
# The vector entry point accepts the max_episode_steps that gym.make_vec passes on.
if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="dolc_gym.registration:make_trial_env",
        vector_entry_point="dolc_gym.registration:make_vector_env",
    )

__all__ = [
    "ArmParams",
    "CircleTask",
    "DOBConfig",
    "DisturbanceObserver",
    "FeedbackGains",
    "SCENARIOS",
    "make_scenario",
    "trial_metrics",
    "ENV_ID",
    "make_env",
    "__version__",
]

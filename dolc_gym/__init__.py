"""dolc_gym: learning control of robot manipulators under disturbance observers.

Importing the package registers ``dolc_gym/TwoLinkDOB-v0`` with Gymnasium::

    import gymnasium as gym
    import dolc_gym  # noqa: F401
    env = gym.make("dolc_gym/TwoLinkDOB-v0")

(``gym.make("dolc_gym:dolc_gym/TwoLinkDOB-v0")`` imports the package itself.)
"""

from __future__ import annotations

import gymnasium as gym

from .control import DisturbanceObserver, DOBConfig, FeedbackGains
from .metrics import trial_metrics
from .physics import ArmParams
from .scenarios import SCENARIOS, make_scenario
from .task import CircleTask

__version__ = "0.1.0"

ENV_ID = "dolc_gym/TwoLinkDOB-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="dolc_gym.envs.two_link_dob:TwoLinkDOBEnv",
        vector_entry_point="dolc_gym.envs.two_link_dob_vector:TwoLinkDOBVectorEnv",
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
    "__version__",
]

"""Non-neural agents acting through the environment's feed-forward torque, and the rollout runner.

Importing the package registers the controllers in :data:`CONTROLLERS` (one import line each).
"""

from .agent import CONTROLLERS, Agent, CheckpointError, Variant, controller, register
from .ilc import DTypeILC, NormOptimalILC, PDTypeILC
from .ilc_constrained import ConstrainedILC
from .ilc_datadriven import DataDrivenILC
from .ilc_gradient import GradientILC
from .oracle import OracleFeedforward
from .rlc import RepetitiveLearningController
from .runner import TrialLog, run_trials, run_trials_vector
from .simple import NominalFeedforward, ZeroFeedforward

__all__ = [
    "Agent",
    "CONTROLLERS",
    "CheckpointError",
    "Variant",
    "controller",
    "register",
    "RepetitiveLearningController",
    "ZeroFeedforward",
    "NominalFeedforward",
    "OracleFeedforward",
    "DTypeILC",
    "PDTypeILC",
    "NormOptimalILC",
    "ConstrainedILC",
    "DataDrivenILC",
    "GradientILC",
    "run_trials",
    "run_trials_vector",
    "TrialLog",
]

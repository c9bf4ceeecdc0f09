"""Gymnasium environments of dolc_gym."""

from .two_link_dob import OBS_SLICES, RESET_MODES, TwoLinkDOBEnv
from .two_link_dob_vector import TwoLinkDOBVectorEnv

__all__ = ["TwoLinkDOBEnv", "TwoLinkDOBVectorEnv", "OBS_SLICES", "RESET_MODES"]

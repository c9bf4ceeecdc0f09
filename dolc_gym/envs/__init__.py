"""Gymnasium environments of dolc_gym."""

from .two_link_dob import OBS_SLICES, RESET_MODES, TwoLinkDOBEnv

__all__ = ["TwoLinkDOBEnv", "OBS_SLICES", "RESET_MODES"]

"""Compile the simulation kernels once (numba caches them on disk), e.g. right after installing."""

from __future__ import annotations

import time
from typing import Any, cast

__all__ = ["compile_kernels"]


def compile_kernels(verbose: bool = True) -> float:
    """Run one step of the single env and of a 1- and a 64-arm vector env and one fused trial of
    each (serial and threaded kernels), without and with Coulomb friction; returns the seconds it
    took (about a minute the first time, a few seconds once numba's cache holds them)."""
    import gymnasium as gym
    import numpy as np

    from . import ENV_ID

    t0 = time.perf_counter()
    # the step API's and the fused trial's kernels, serial (1 arm) and threaded (64 arms), without
    # and with Coulomb friction (the fused trial played through the vector env's play_trial)
    for scenario in ("nominal", "payload+coulomb"):
        env = gym.make(ENV_ID, scenario=scenario)
        env.reset(seed=0)
        env.step(np.zeros(2))
        for n in (1, 64):
            venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                                autoreset_mode="disabled", scenario=scenario)
            venv.reset(seed=0)
            venv.step(np.zeros((n, 2)))
            venv.reset(seed=0)
            base = cast(Any, venv.unwrapped)
            base.play_trial(np.zeros((n, base.steps_per_trial, 2)), None, False)
    wall = time.perf_counter() - t0
    if verbose:
        print(f"dolc_gym kernels ready in {wall:.1f} s")
    return wall

"""Compile the simulation kernels once (numba caches them on disk), e.g. right after installing."""

from __future__ import annotations

import time

__all__ = ["compile_kernels"]


def compile_kernels(verbose: bool = True) -> float:
    """Run one step of the single env and of a 64-arm vector env (serial and threaded kernels);
    returns the seconds it took (long the first time, ~1 s once numba's cache holds them)."""
    import gymnasium as gym
    import numpy as np

    from . import ENV_ID

    t0 = time.perf_counter()
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    env.step(np.zeros(2))
    venv = gym.make_vec(ENV_ID, num_envs=64, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    venv.step(np.zeros((64, 2)))
    wall = time.perf_counter() - t0
    if verbose:
        print(f"dolc_gym kernels ready in {wall:.1f} s")
    return wall

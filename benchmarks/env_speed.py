"""Steps per second of one ``dolc_gym/TwoLinkDOB-v0`` through ``gymnasium.make`` vs ``Acrobot-v1``.

Both are stepped in this process, alternately, in several rounds; the best round of each counts.
Usage: ``python benchmarks/env_speed.py [--steps N] [--rounds R]``. Prints both rates and the ratio.
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np

import dolc_gym


def rate(env: gym.Env, action, n_steps: int) -> float:
    """Steps/s over ``n_steps`` steps, resetting at episode ends (resets included in the time)."""
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return n_steps / (time.perf_counter() - t0)


def main() -> None:
    """Run the comparison and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    ours = gym.make(dolc_gym.ENV_ID)
    acro = gym.make("Acrobot-v1")
    rate(ours, np.zeros(2), 100)  # compile / warm up
    best_ours, best_acro = 0.0, 0.0
    for _ in range(args.rounds):
        best_acro = max(best_acro, rate(acro, 1, args.steps))
        best_ours = max(best_ours, rate(ours, np.zeros(2), args.steps))
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()}")
    print(f"Acrobot-v1              {best_acro:12,.0f} steps/s")
    print(f"dolc_gym/TwoLinkDOB-v0  {best_ours:12,.0f} steps/s  (1 kHz: DOB + feedback + RK4 per step)")
    print(f"ratio                   {best_ours / best_acro:12.2f} x")


if __name__ == "__main__":
    main()

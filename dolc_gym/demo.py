"""Roll out one trial of each base configuration with zero feed-forward and print its metrics.

Usage: ``python -m dolc_gym.demo [--seed S] [--version]`` (also ``python -m dolc_gym``, ``dolc-demo``).
Configurations: feedback + DOB with the smooth and constant time laws (the paper's first trial,
before any learning) and feedback alone (no DOB).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from . import ENV_ID, __version__

CONFIGS = (
    ("feedback + DOB, smooth law", {"time_law": "smooth"}),
    ("feedback + DOB, constant law", {"time_law": "constant"}),
    ("feedback only (no DOB), smooth law", {"time_law": "smooth", "dob": False}),
    ("feedback only (no DOB), constant law", {"time_law": "constant", "dob": False}),
)


def rollout(seed: int = 0, **env_kwargs) -> dict:
    """Run one trial with zero feed-forward torque; return its ``trial_metrics``."""
    env = gym.make(ENV_ID, **env_kwargs)
    env.reset(seed=seed)
    zero = np.zeros(2)
    while True:
        _, _, terminated, truncated, info = env.step(zero)
        if terminated or truncated:
            env.close()
            return info["trial_metrics"]


def main(argv: list[str] | None = None) -> None:
    """Print a Markdown table of one-trial metrics for every configuration in :data:`CONFIGS`."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--version", action="version", version=f"dolc-demo {__version__}")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    print("| configuration | Cartesian RMS (mm) | mean (mm) | max (mm) | joint RMS (mrad) | RMS torque (N m) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, kw in CONFIGS:
        m = rollout(args.seed, **kw)
        jr = ", ".join(f"{1e3 * v:.2f}" for v in m["joint_rms_rad"])
        tr = ", ".join(f"{v:.1f}" for v in m["torque_rms_nm"])
        print(f"| {name} | {1e3 * m['cartesian_rms_m']:.3f} | {1e3 * m['cartesian_mean_m']:.3f} | "
              f"{1e3 * m['cartesian_max_m']:.3f} | {jr} | {tr} |")
    print(f"\n(one trial of T = 2 s at 1 kHz each; nominal scenario; {time.perf_counter() - t0:.1f} s wall)")


if __name__ == "__main__":
    main()

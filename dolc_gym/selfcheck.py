"""One trial of each base configuration with zero feed-forward: the env package checking itself.

``python -m dolc_gym`` prints the table (:func:`print_table`); ``dolc-demo`` adds videos and the
learning law.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from . import ENV_ID

__all__ = ["CONFIGS", "rollout", "print_table"]

CONFIGS = (
    ("feedback + DOB, smooth law", {"time_law": "smooth"}),
    ("feedback + DOB, constant law", {"time_law": "constant"}),
    ("feedback only (no DOB), smooth law", {"time_law": "smooth", "dob": False}),
    ("feedback only (no DOB), constant law", {"time_law": "constant", "dob": False}),
)


def rollout(seed: int = 0, **env_kwargs: Any) -> dict[str, Any]:
    """Run one trial with zero feed-forward torque; return its ``trial_metrics``."""
    env = gym.make(ENV_ID, **env_kwargs)
    env.reset(seed=seed)
    zero = np.zeros(2)
    while True:
        _, _, terminated, truncated, info = env.step(zero)
        if terminated or truncated:
            env.close()
            return info["trial_metrics"]


def print_table(seed: int = 0) -> None:
    """Print a Markdown table of one-trial metrics (mm, mrad, N m) for every configuration in :data:`CONFIGS`."""
    print("| configuration | Cartesian RMS (mm) | mean (mm) | max (mm) | joint RMS (mrad) | RMS torque (N m) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, kw in CONFIGS:
        m = rollout(seed, **kw)
        jr = ", ".join(f"{1e3 * v:.2f}" for v in m["joint_rms_rad"])
        tr = ", ".join(f"{v:.1f}" for v in m["torque_rms_nm"])
        print(f"| {name} | {1e3 * m['cartesian_rms_m']:.3f} | {1e3 * m['cartesian_mean_m']:.3f} | "
              f"{1e3 * m['cartesian_max_m']:.3f} | {jr} | {tr} |")
    print("\n(one trial of T = 2 s at 1 kHz each; nominal scenario; zero feed-forward)")

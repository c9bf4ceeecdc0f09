"""Per-trial RMS of this checkout's kernel against another commit's kernel, on the same trials.

Usage: ``python benchmarks/kernel_accuracy.py [--against COMMIT] [--seeds 16] [--trials 20]``.

Runs a fixed set of cases (the learning controller and PD-ILC on ``nominal``,
``payload+coulomb`` and ``nonrepeating+sensor_noise``, fused; the learning controller stepped through
the Gymnasium API; the atlas-like per-arm parameters) here and, in a ``git worktree`` of
``--against`` (default: :data:`REFERENCE`, the last kernel that called the C library), in a
separate process, and prints the largest relative difference of the per-trial Cartesian RMS for
each case. Used to check that the kernel's own vectorisable ``sin``/``cos``
(:func:`dolc_gym.physics._sincos`, <= 1 ulp from the C library's) keeps every per-trial RMS within
1e-12 relative of the libm kernel (issue 13). A measurement script, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

#: The last commit whose kernel called the C library's sin/cos (before the SIMD kernel).
REFERENCE = "fcb678b"

CASES = [  # (name, scenario, agent, fused)
    ("rlc nominal fused", "nominal", "rlc", True),
    ("rlc payload+coulomb fused", "payload+coulomb", "rlc", True),
    ("rlc nonrepeating+sensor_noise fused", "nonrepeating+sensor_noise", "rlc", True),
    ("pd-ilc nominal fused", "nominal", "pdilc", True),
    ("rlc nominal step API", "nominal", "rlc", False),
    ("rlc per-arm params (atlas-like) fused", "params", "rlc", True),
]


def measure(seeds: int, trials: int) -> dict[str, list[list[float]]]:
    """Per-trial Cartesian RMS (m), ``[seed][trial]``, of every case, in this process's checkout."""
    import gymnasium as gym

    import dolc_gym
    from baselines import PDTypeILC, RepetitiveLearningController, run_trials_vector
    from dolc_gym.physics import ArmParams

    out = {}
    for name, scenario, agent_name, fused in CASES:
        kwargs = {"scenario": scenario}
        if scenario == "params":
            rng = np.random.default_rng(7)
            kwargs = {"params": [ArmParams().replace(m2=float(m)) for m in rng.uniform(1.0, 4.0, seeds)]}
        venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=seeds, vectorization_mode="vector_entry_point",
                            autoreset_mode="disabled", **kwargs)
        agent = RepetitiveLearningController() if agent_name == "rlc" else PDTypeILC()
        n = trials if fused else min(trials, 3)
        logs = run_trials_vector(venv, agent, n, seed=0, fused=fused)
        out[name] = [[float(m["cartesian_rms_m"]) for m in log.metrics] for log in logs]
        out[name + " stopped"] = [[bool(m["diverged"]) for m in log.metrics] for log in logs]
        venv.close()
    return out


def main() -> None:
    """Measure here and at ``--against``; print the largest relative difference per case."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default=REFERENCE, help="commit to compare with (default: %(default)s)")
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--emit", help=argparse.SUPPRESS)  # internal: write this checkout's numbers here
    args = ap.parse_args()
    if args.emit:
        with open(args.emit, "w") as f:
            json.dump(measure(args.seeds, args.trials), f)
        return
    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                          check=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        tree = os.path.join(tmp, "ref")
        subprocess.run(["git", "-C", root, "worktree", "add", "--detach", tree, args.against], check=True,
                       capture_output=True)
        try:
            ref_json = os.path.join(tmp, "ref.json")
            env = {**os.environ, "PYTHONPATH": tree, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba")}
            subprocess.run([sys.executable, os.path.abspath(__file__), "--emit", ref_json, "--seeds",
                            str(args.seeds), "--trials", str(args.trials)], check=True, env=env, cwd=tree)
            with open(ref_json) as f:
                ref = json.load(f)
        finally:
            subprocess.run(["git", "-C", root, "worktree", "remove", "--force", tree], check=True)
    here = measure(args.seeds, args.trials)
    print(f"per-trial Cartesian RMS, this checkout vs {args.against} ({args.seeds} seeds x {args.trials} trials; "
          "step API cases 3 trials)")
    worst = 0.0
    for name, _, _, _ in CASES:
        a, b = np.array(here[name]), np.array(ref[name])
        stopped = np.array(here[name + " stopped"]) | np.array(ref[name + " stopped"])
        rel_all = np.abs(a - b) / np.abs(b)
        rel = float(np.max(rel_all[~stopped])) if np.any(~stopped) else 0.0
        worst = max(worst, rel)
        if np.any(~stopped) and rel > 1e-12:
            seed, trial = np.unravel_index(np.argmax(np.where(stopped, 0.0, rel_all)), a.shape)
            print(f"    worst: seed {seed}, trial {trial + 1}: {1e3 * a[seed, trial]:.6g} mm here, "
                  f"{1e3 * b[seed, trial]:.6g} mm there")
        extra = (f"; {int(stopped.sum())} trials stopped by a bound, max {np.max(rel_all[stopped]):.2e} there"
                 if stopped.any() else "")
        print(f"  {name:40s} max relative difference {rel:.2e}   (bit-identical trials: "
              f"{np.count_nonzero(a == b)}/{a.size}{extra})")
    print(f"largest over trials that ran to the end: {worst:.2e}  (target <= 1e-12: "
          f"{'met' if worst <= 1e-12 else 'MISSED'})")


if __name__ == "__main__":
    main()

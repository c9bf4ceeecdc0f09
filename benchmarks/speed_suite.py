"""Speed of dolc_gym against Gymnasium's own environments, measured side by side in one run.

Usage: ``python benchmarks/speed_suite.py [--quick] [--profile] [--sections kernel,single,...]``.
Prints the CPU (model, LLVM target, ISA features), then:

0. the serial kernel's ns per arm-step (one thread) at N = 1024 and 16384, without the per-sample
   record (as the vector env and the sweeps run it; the target's case) and with it (the single env's);
   benchmarks/kernel_profile.py breaks it down pass by pass;
1. one env through ``gymnasium.make`` vs ``Acrobot-v1`` and MuJoCo's ``Reacher-v5`` (skipped with a
   note if ``mujoco`` is not installed: ``pip install mujoco imageio``);
2. the native vector env vs Gymnasium's native ``CartPole-v1`` vector env at N = 1, 64, 1024,
   16384 (env-steps/s; zero actions; both through ``gymnasium.make_vec``);
3. the 20-trial paper reproduction (``dolc-reproduce``: both time laws, 4 methods, no figures);
4. a sweep of 1000 seeds x 20 trials of the learning controller (40 million env-steps at 1 kHz)
   through :func:`baselines.run_trials_vector` (the fused path), against the CartPole-v1 vector
   env at N = 16384 (the issue-13 target);
5. the real convergence atlas (``dolc-atlas``, default grid, 308 configurations x 300 trials),
   projected to the issue's 1024 configurations by its time per configuration;

each with its rate and the ratio against the baseline run in the same process. ``--profile``
adds where one single-env step's time goes (wrappers, kernel call, outputs, info dict) and a
breakdown of the sweep's time (compiled kernel vs Python). No timing assertions: this is a
measurement script.
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import platform
import pstats
import time

import gymnasium as gym
import numpy as np
from env_speed import rate  # the single-env rate, shared with env_speed.py (same folder)

import dolc_gym
from baselines import RepetitiveLearningController, run_trials_vector


def best_rate(fn, rounds: int) -> float:
    """Best of ``rounds`` calls of ``fn() -> steps/s``."""
    return max(fn() for _ in range(rounds))


def vector_rate(venv, action, n_steps: int) -> float:
    """Env-steps/s of a vector env over ``n_steps`` batched steps."""
    venv.reset(seed=0)
    venv.step(action)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        venv.step(action)
    return venv.num_envs * n_steps / (time.perf_counter() - t0)


TARGETS = {}  # name -> (ratio, target) filled by the sections, printed at the end
CPU: dict = {}  # this machine's CPU (provenance), filled by main


def section_single(quick: bool, profile: bool = False) -> None:
    """One env through gymnasium.make vs Acrobot-v1 and Reacher-v5."""
    n, rounds = (5000, 2) if quick else (20000, 5)
    ours = gym.make(dolc_gym.ENV_ID)
    rate(ours, np.zeros(2), 100)
    acro = gym.make("Acrobot-v1")
    r_acro = best_rate(lambda: rate(acro, 1, n), rounds)
    r_ours = best_rate(lambda: rate(ours, np.zeros(2), n), rounds)
    print("\n## 1. One environment through gymnasium.make (steps/s)")
    print(f"{'Acrobot-v1':28s} {r_acro:12,.0f}")
    try:
        reacher = gym.make("Reacher-v5")
        zero = np.zeros(reacher.action_space.shape)
        r_reach = best_rate(lambda: rate(reacher, zero, n), rounds)
        print(f"{'Reacher-v5 (MuJoCo)':28s} {r_reach:12,.0f}")
    except Exception as exc:  # mujoco missing or broken
        r_reach = None
        print(f"{'Reacher-v5 (MuJoCo)':28s}      skipped ({type(exc).__name__}: {exc})")
    print(f"{'dolc_gym/TwoLinkDOB-v0':28s} {r_ours:12,.0f}   {r_ours / r_acro:.2f}x Acrobot"
          + (f", {r_ours / r_reach:.2f}x Reacher" if r_reach else ""))
    TARGETS["one env via gym.make vs Acrobot-v1"] = (r_ours / r_acro, 5.0)
    if profile:
        single_step_profile(ours, n, rounds)


def single_step_profile(env, n: int, rounds: int) -> None:
    """Where one step of the single env goes (us per step, best of ``rounds``): the wrappers, the
    compiled kernel call (with its Python around it), the outputs of the arm and the info dict."""
    u = env.unwrapped
    sim, zero = u.sim, np.zeros(2)

    def per_step(body) -> float:
        best = math.inf
        for _ in range(rounds):
            u.reset(seed=0)
            steps = min(n, u.steps_per_trial - 1)
            t = time.perf_counter()
            for _ in range(steps):
                body()
            best = min(best, (time.perf_counter() - t) / steps)
        return 1e6 * best

    o, tracking, diverged, k, ff, nt = sim.arm_outputs(0)
    parts = {
        "gym.make stack (TimeLimit, OrderEnforcing, PassiveEnvChecker)": per_step(lambda: env.step(zero)),
        "TwoLinkDOBEnv.step (unwrapped)": per_step(lambda: u.step(zero)),
        "  BatchSim.step (kernel call, numba dispatch, obs copy)": per_step(lambda: sim.step(u.frame_skip)),
        "  BatchSim.arm_outputs (the info row, reward, status)": per_step(lambda: sim.arm_outputs(0)),
        "  the info dict (17 per-joint (2,) arrays and 7 scalars)": per_step(lambda: u._info(o, k, ff, nt, tracking,
                                                                                          diverged)),
    }
    print("profile of one step (us, best of the rounds):")
    for name, us in parts.items():
        print(f"  {us:6.2f}  {name}")


def section_vector(quick: bool) -> None:
    """Native vector env vs CartPole-v1's native vector env: the ratio of each of 3 rounds (each
    round measures both, one after the other, so a busy spell hits one round, not one env)."""
    print("\n## 2. Native vector environments (env-steps/s; ratio per round, best rate of the rounds)")
    print(f"{'N':>6s} {'CartPole-v1 vector':>20s} {'TwoLinkDOB-v0 vector':>22s} {'ratios (3 rounds)':>22s}")
    for n in (1, 64, 1024, 16384):
        steps = max(60, (20_000 if quick else 200_000) // n)  # >= 60 batched steps: a few ms of work at large N
        cp = gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point")
        ours = gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point")
        a_cp = np.zeros(n, dtype=np.int64)
        a_ours = np.zeros((n, 2))
        rounds = [(vector_rate(cp, a_cp, steps), vector_rate(ours, a_ours, steps)) for _ in range(3)]
        ratios = [o / c for c, o in rounds]
        r_cp, r_ours = max(c for c, _ in rounds), max(o for _, o in rounds)
        print(f"{n:6d} {r_cp:20,.0f} {r_ours:22,.0f} {'  '.join(f'{r:.2f}' for r in ratios):>22s}")
        if n in (1024, 16384):
            TARGETS[f"vector env N={n} vs CartPole-v1 vector (worst of 3 rounds)"] = (min(ratios), 1.0)
        if n == 16384:
            TARGETS["_cartpole_16384"] = (r_cp, None)
        cp.close()
        ours.close()


def section_kernel(quick: bool) -> None:
    """One thread: ns per arm-step of the serial kernel (1 kHz, default settings), as the vector env
    and the sweeps run it (``record=False``); and with the per-sample record the single env keeps
    (``record=True``), which is not what the target is about."""
    from dolc_gym.sim import BatchSim, SimSettings

    wide = "avx512f" in (CPU.get("features") or [])
    target = 30.0 if wide else 60.0
    print(f"\n## 0. Kernel, one thread, every arm running a trial (ns per arm-step, best of 5; target for "
          f"{'AVX-512' if wide else 'AVX2/other'}: <= {target:g}; record off, as the vector env and sweeps run it)")
    for record in (False, True):
        for n in (1024, 16384):
            for per_call in (1, 10):  # simulation steps per kernel call (the env's frame_skip)
                sim = BatchSim(SimSettings.build(record=record), num=n, threads=1).start_all()
                sim.step(1)
                calls = (10 if quick else 50) // per_call
                best = math.inf
                for _ in range(5):
                    t0 = time.perf_counter()
                    for _ in range(calls):
                        sim.step(per_call)
                    best = min(best, (time.perf_counter() - t0) / (calls * per_call * n) * 1e9)
                assert sim.running().all(), "every arm must still be running (a stopped arm costs less)"
                print(f"N = {n:5d}, {per_call:2d} simulation step(s) per call, record {'on ' if record else 'off'}: "
                      f"{best:6.1f} ns" + ("   (the single env's per-sample record: not the target's case)" if record else ""))
                if not record:
                    TARGETS[f"one thread, N={n}, {per_call} step(s)/call: ns per arm-step (lower is better)"] = (best, target)


def section_reproduce() -> None:
    """The paper's 20-trial reproduction (2 laws x 4 methods x 20 trials), as dolc-reproduce runs it."""
    import tempfile

    from bench import reproduce

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        reproduce.main(["--out", f"{tmp}/r", "--quiet", "--no-plots"])
        wall = time.perf_counter() - t0
    print("\n## 3. Paper reproduction (2 laws x 4 methods x 20 trials = 160 trials, 320k env-steps, report included)")
    print(f"wall {wall:.2f} s  ->  {320_000 / wall:,.0f} env-steps/s (target: under 60 s)")


def sweep(n_seeds: int, n_trials: int) -> float:
    """``n_seeds`` x ``n_trials`` of the learning controller in one batch; returns wall seconds."""
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=n_seeds, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled")
    run_trials_vector(venv, RepetitiveLearningController(), 1, seed=0)  # warm-up (compile)
    t0 = time.perf_counter()
    logs = run_trials_vector(venv, RepetitiveLearningController(), n_trials, seed=0)
    wall = time.perf_counter() - t0
    rms = np.array([log.column("cartesian_rms_m") for log in logs])
    print(f"trial 1 / {n_trials} Cartesian RMS over seeds: {1e3 * rms[:, 0].mean():.3f} / "
          f"{1e3 * rms[:, -1].mean():.3f} mm")
    return wall


def section_sweep(quick: bool, profile: bool) -> None:
    """1000 seeds x 20 trials of the learning controller."""
    n_seeds = 200 if quick else 1000
    steps = n_seeds * 20 * 2000
    print(f"\n## 4. Sweep: {n_seeds} seeds x 20 trials of the learning controller ({steps / 1e6:.0f}M env-steps)")
    wall = sweep(n_seeds, 20)
    print(f"wall {wall:.1f} s  ->  {steps / wall:,.0f} env-steps/s (fused path)")
    cp = TARGETS.get("_cartpole_16384", (None,))[0]
    if cp:
        TARGETS["1000-seed sweep vs CartPole-v1 vector N=16384"] = (steps / wall / cp, 1.0)
    atlas = 1024 * 300 * 2000 / (steps / wall)
    print(f"1024 configurations x 300 trials (614M arm-steps) at this rate: {atlas:.0f} s (at the sweep's rate; "
          "section 5 runs the real atlas)")
    if profile:
        prof = cProfile.Profile()
        prof.enable()
        sweep(n_seeds, 5)
        prof.disable()
        stats = pstats.Stats(prof)
        total = stats.total_tt
        rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:8]
        print("profile of a 5-trial sweep (self time):")
        for (file, line, fn), (_, _, tt, _, _) in rows:
            print(f"  {100 * tt / total:5.1f} %  {fn} ({os.path.basename(file)}:{line})")

def section_atlas(quick: bool) -> None:
    """The real atlas run (dolc-atlas, default grid: 308 configurations x 300 trials), projected to
    the issue's 1024 configurations by its per-configuration time."""
    import tempfile

    from bench import atlas

    trials = 30 if quick else 300
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        atlas.main(["--out", f"{tmp}/a", "--no-plots", "--quiet", "--no-estimate", "--trials", str(trials)])
        wall = time.perf_counter() - t0
    projected = wall * (1024 / 308) * (300 / trials)
    print(f"\n## 5. Convergence atlas: dolc-atlas, default grid (308 configurations x {trials} trials, analysis included)")
    print(f"wall {wall:.1f} s  ->  1024 configurations x 300 trials projected: {projected:.0f} s (target <= 60 s)")
    TARGETS["atlas 1024 x 300 trials (projected s, lower is better)"] = (projected, 60.0)


def main() -> None:
    """Run every section and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    ap.add_argument("--profile", action="store_true", help="profile the single env step and the sweep")
    ap.add_argument("--sections", help="comma-separated subset of kernel,single,vector,reproduce,sweep,atlas")
    args = ap.parse_args()
    import numba

    from dolc_gym.results.provenance import provenance

    CPU.update(provenance().get("cpu") or {})
    print(f"# dolc_gym speed suite -- {time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numba {numba.__version__} ({numba.get_num_threads()} threads)")
    print(f"CPU: {CPU.get('model')}; LLVM target {CPU.get('target') or CPU.get('llvm_name')}; "
          f"ISA features {', '.join(CPU.get('features') or []) or '?'}")
    sections = {"kernel": lambda: section_kernel(args.quick), "single": lambda: section_single(args.quick, args.profile),
                "vector": lambda: section_vector(args.quick), "reproduce": section_reproduce,
                "sweep": lambda: section_sweep(args.quick, args.profile), "atlas": lambda: section_atlas(args.quick)}
    chosen = args.sections.split(",") if args.sections else list(sections)
    unknown = sorted(set(chosen) - set(sections))
    if unknown:
        ap.error(f"--sections: unknown {unknown}; choose from {','.join(sections)}")
    for name in sections:
        if name in chosen:
            sections[name]()
    print("\n## Targets (ratios measured in this run)")
    for name, (value, target) in TARGETS.items():
        if name.startswith("_"):
            continue
        lower = "lower is better" in name
        ok = value <= target if lower else value >= target
        print(f"{name:58s} {value:8.2f}  target {'<=' if lower else '>='} {target:g}  {'met' if ok else 'MISSED'}")


if __name__ == "__main__":
    main()

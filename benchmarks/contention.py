"""Speed of the batched kernel on a quiet machine and beside a competing busy process.

Usage::

    python benchmarks/contention.py [--quick] [--repeat R] [--sizes 64,1024,16384] [--pin CPU]
                                    [--sections vector,sweep] [--busy K] [--threads T]
    python benchmarks/contention.py --compare [other options]   # several configurations

Measures, each once on the quiet machine and once beside ``K`` (default 1) busy processes
(``python -c "while True: pass"``, optionally pinned to one CPU, killed afterwards):

* the native vector env (``gym.make_vec(..., vectorization_mode="vector_entry_point")``), env-steps/s
  at N = 64, 1024, 16384 with zero (or ``--actions random``) actions, after a warm-up;
* the sweep of ``--seeds`` x ``--trials`` (1000 x 20; ``--quick``: 200 x 5) of
  :class:`baselines.RepetitiveLearningController` through :func:`baselines.run_trials_vector`.

Quiet and busy runs alternate ``--repeat`` times in this one process (each pair after waiting up
to ``--wait-quiet`` s for other processes to go idle); each line prints the medians of both rates
and their ratio (quiet / busy: how many times slower the busy machine is), plus the CPU time other
processes used meanwhile (median and max over the runs, cores, from ``/proc/stat``: the machine may
be shared; "steal" is time the hypervisor took), the numba threading layer, thread count and
OpenMP wait settings. ``--compare`` runs this
script in child processes for several threading configurations (environment variables set before
numba starts its threads) and prints one summary table. No timing assertions: a measurement script.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import subprocess
import sys
import time

WAIT_VARS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME", "NUMBA_THREADING_LAYER", "NUMBA_NUM_THREADS")

#: ``--compare`` configurations: (name, environment overrides, extra arguments). A value of None
#: removes the variable from the child's environment.
CONFIGS = (
    ("default", {}, []),
    # libgomp's own default (no wait policy: ~3 ms spin after each parallel region), as before issue 11
    ("omp-spin", {"GOMP_SPINCOUNT": "300000", "KMP_BLOCKTIME": "200"}, []),
    ("omp-passive", {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"}, []),
    ("workqueue", {"NUMBA_THREADING_LAYER": "workqueue"}, []),
    ("tbb", {"NUMBA_THREADING_LAYER": "tbb"}, []),  # needs `pip install tbb`
    ("serial", {}, ["--threads", "1"]),
)


# ---------------------------------------------------------------------------------- measurement
def _clk() -> float:
    return float(os.sysconf("SC_CLK_TCK"))


def _proc_cpu(pid: int | str = "self") -> float:
    """CPU seconds (user + system, all threads) of process ``pid``; 0 if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / _clk()


def _machine_cpu() -> tuple[float, float]:
    """CPU seconds all cores spent busy, and stolen by the hypervisor, since boot (``/proc/stat``)."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]] + [0] * 8
    except OSError:
        return 0.0, 0.0
    busy = v[0] + v[1] + v[2] + v[5] + v[6]  # user nice system irq softirq
    return busy / _clk(), v[7] / _clk()


class CpuMeter:
    """CPU time of this process, of the busy processes and of everything else over a with-block."""

    def __init__(self, busy_pids=()):
        self.busy_pids = list(busy_pids)

    def __enter__(self):
        self.t0 = time.perf_counter()
        (self.m0, self.st0), self.s0 = _machine_cpu(), _proc_cpu()
        self.b0 = sum(_proc_cpu(p) for p in self.busy_pids)
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.t0
        own = _proc_cpu() - self.s0
        busy = sum(_proc_cpu(p) for p in self.busy_pids) - self.b0
        m1, st1 = _machine_cpu()
        self.own_cores = own / self.wall
        self.other_cores = max(0.0, (m1 - self.m0 - own - busy) / self.wall)
        self.steal_cores = (st1 - self.st0) / self.wall
        return False


@contextlib.contextmanager
def busy_processes(count: int, pin: int | None):
    """``count`` spinning Python processes (pinned to CPU ``pin`` if given), killed on exit."""
    procs = []
    try:
        for _ in range(count):
            p = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            procs.append(p)
            if pin is not None:
                os.sched_setaffinity(p.pid, {pin})
        time.sleep(0.3)  # let them start spinning
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def wait_for_quiet(max_wait_s: float, threshold: float = 0.15) -> float:
    """Wait (up to ``max_wait_s``) until other processes use under ``threshold`` cores over 0.5 s.

    Returns the load of the last 0.5 s window (cores). The machine may be shared: the quiet
    runs are only meaningful when nobody else is computing.
    """
    deadline = time.perf_counter() + max_wait_s
    while True:
        with CpuMeter() as m:
            time.sleep(0.5)
        if m.other_cores < threshold or time.perf_counter() > deadline:
            return m.other_cores


def vector_rate(venv, actions, n_steps: int) -> float:
    """Env-steps/s of ``n_steps`` batched steps (actions cycled from ``actions``)."""
    venv.reset(seed=0)
    t0 = time.perf_counter()
    for i in range(n_steps):
        venv.step(actions[i % len(actions)])
    return venv.num_envs * n_steps / (time.perf_counter() - t0)


def sweep_rate(venv, n_trials: int) -> float:
    """Env-steps/s of ``n_trials`` trials of the learning controller on every sub-env of ``venv``."""
    from baselines import RepetitiveLearningController, run_trials_vector

    t0 = time.perf_counter()
    run_trials_vector(venv, RepetitiveLearningController(), n_trials, seed=0)
    wall = time.perf_counter() - t0
    return venv.num_envs * n_trials * venv.unwrapped.steps_per_trial / wall


def quiet_and_busy(fn, repeat: int, n_busy: int, pin: int | None, max_wait_s: float = 0.0) -> dict:
    """Alternate ``fn()`` (a rate) on the quiet machine and beside busy processes; medians.

    Before each pair, waits up to ``max_wait_s`` for other processes to go idle."""
    quiet, busy, other, steal = [], [], [], []
    for _ in range(repeat):
        if max_wait_s > 0:
            wait_for_quiet(max_wait_s)
        with CpuMeter() as m:
            quiet.append(fn())
        other.append(m.other_cores)
        steal.append(m.steal_cores)
        with busy_processes(n_busy, pin) as pids:
            with CpuMeter(pids) as mb:
                busy.append(fn())
        other.append(mb.other_cores)
        steal.append(mb.steal_cores)
    q, b = statistics.median(quiet), statistics.median(busy)
    return {"quiet": q, "busy": b, "ratio": q / b, "quiet_all": quiet, "busy_all": busy,
            "other_cores": statistics.median(other), "other_max": max(other), "steal_max": max(steal)}


# ------------------------------------------------------------------------------------ reporting
def threading_info() -> dict:
    """The numba threading layer and thread count in use, and the OpenMP wait settings."""
    import numba

    numba.np.ufunc.parallel._launch_threads()
    info = {"layer": numba.threading_layer(), "threads": numba.get_num_threads(),
            "numba": numba.__version__}
    info.update({k: os.environ.get(k) for k in WAIT_VARS})
    return info


def _line(label: str, r: dict, unit: str) -> str:
    spread = (f"quiet {min(r['quiet_all']):,.0f}-{max(r['quiet_all']):,.0f}, "
              f"busy {min(r['busy_all']):,.0f}-{max(r['busy_all']):,.0f}")
    return (f"{label:22s} {r['quiet']:14,.0f} {r['busy']:14,.0f} {r['ratio']:7.2f}x   "
            f"other load {r['other_cores']:.2f} (max {r['other_max']:.2f}, steal {r['steal_max']:.2f}) cores; "
            f"{spread} {unit}")


def run(args) -> list[dict]:
    """Every measurement of this process; prints one line each and returns the results."""
    import gymnasium as gym
    import numpy as np

    import dolc_gym
    from dolc_gym import sim

    if args.min_batch is not None:
        sim.PARALLEL_MIN_BATCH = args.min_batch
    env_kw = {} if args.threads is None else {"threads": args.threads}  # the vector env's keyword
    info = threading_info()
    if args.threads is not None:
        info["threads"] = args.threads
    print(f"# {time.strftime('%Y-%m-%d %H:%M')} {platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f}; numba {info['numba']} threading layer {info['layer']!r}, "
          f"{info['threads']} threads; " + ", ".join(f"{k}={info[k]}" for k in WAIT_VARS if info[k] is not None))
    print(f"# busy: {args.busy} x `python -c 'while True: pass'`" + (f" pinned to CPU {args.pin}" if args.pin is not None
                                                                  else " (not pinned)")
          + f"; medians of {args.repeat} alternating quiet/busy runs; ratio = quiet / busy")
    print(f"{'measurement':22s} {'quiet /s':>14s} {'busy /s':>14s} {'ratio':>8s}")
    results = []
    rng = np.random.default_rng(0)
    if "vector" in args.sections:
        for n in args.sizes:
            venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **env_kw)
            kernel = venv.unwrapped.sim._kernel.__name__ if hasattr(venv.unwrapped.sim, "_kernel") else "?"
            lim = venv.unwrapped.single_action_space.high
            if args.actions == "random":
                actions = [rng.uniform(-lim, lim, size=(n, 2)) for _ in range(16)]
            else:
                actions = [np.zeros((n, 2))]
            n_steps = max(100, args.vec_env_steps // n)
            vector_rate(venv, actions, min(n_steps, 200))  # warm-up (compiles on first use)
            r = quiet_and_busy(lambda: vector_rate(venv, actions, n_steps), args.repeat, args.busy, args.pin,
                               args.wait_quiet)
            r.update(name=f"vector N={n}", steps=n_steps, kernel=kernel)
            print(_line(f"vector N={n}", r, f"env-steps/s, {n_steps} steps, {kernel}"), flush=True)
            results.append(r)
            venv.close()
    if "sweep" in args.sections:
        venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=args.seeds, vectorization_mode="vector_entry_point",
                            autoreset_mode="disabled", **env_kw)
        sweep_rate(venv, 1)  # warm-up
        r = quiet_and_busy(lambda: sweep_rate(venv, args.trials), args.sweep_repeat or args.repeat,
                           args.busy, args.pin, args.wait_quiet)
        steps = args.seeds * args.trials * venv.unwrapped.steps_per_trial
        name = f"sweep {args.seeds}x{args.trials}"
        r.update(name=name, quiet_s=steps / r["quiet"], busy_s=steps / r["busy"])
        print(_line(name, r, f"env-steps/s; wall quiet {r['quiet_s']:.1f} s, busy {r['busy_s']:.1f} s"), flush=True)
        results.append(r)
        venv.close()
    for r in results:
        r["config"] = info
    return results


def compare(args, argv: list[str]) -> None:
    """Run this script once per configuration of :data:`CONFIGS` in a child process; one table."""
    rows = []
    for name, env_over, extra in CONFIGS:
        if args.configs and name not in args.configs:
            continue
        env = dict(os.environ)
        for k, v in env_over.items():
            if v is None:
                env.pop(k, None)
            else:
                env[k] = v
        print(f"\n## {name}: {' '.join(f'{k}={v}' for k, v in env_over.items())} {' '.join(extra)}", flush=True)
        cmd = [sys.executable, os.path.abspath(__file__), *argv, *extra, "--json"]
        proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True)
        out = proc.stdout
        if proc.returncode != 0:
            print(f"   (failed with exit code {proc.returncode}: layer not available?)", flush=True)
        for line in out.splitlines():
            if line.startswith("RESULT "):
                rows.extend(dict(r, option=name) for r in json.loads(line[7:]))
            else:
                print(line, flush=True)
    print("\n## summary (medians; ratio = quiet / busy)")
    print(f"{'option':28s} {'measurement':22s} {'quiet /s':>14s} {'busy /s':>14s} {'ratio':>7s}  layer, threads")
    for r in rows:
        c = r["config"]
        print(f"{r['option']:28s} {r['name']:22s} {r['quiet']:14,.0f} {r['busy']:14,.0f} {r['ratio']:6.2f}x  "
              f"{c['layer']}, {c['threads']}")


def main(argv: list[str] | None = None) -> None:
    """Parse the options and run the measurements (or ``--compare``)."""
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps, 200 seeds x 5 trials")
    ap.add_argument("--sections", default="vector,sweep", help="comma list of: vector, sweep")
    ap.add_argument("--sizes", default="64,1024,16384", help="vector env batch sizes")
    ap.add_argument("--vec-env-steps", type=int, default=None,
                    help="env-steps per vector measurement (default 4M; --quick 1M)")
    ap.add_argument("--actions", choices=("zero", "random"), default="zero")
    ap.add_argument("--seeds", type=int, default=None, help="sweep batch (default 1000; --quick 200)")
    ap.add_argument("--trials", type=int, default=None, help="sweep trials (default 20; --quick 5)")
    ap.add_argument("--repeat", type=int, default=3, help="alternating quiet/busy runs (medians)")
    ap.add_argument("--sweep-repeat", type=int, default=None, help="repeats of the sweep (default --repeat)")
    ap.add_argument("--busy", type=int, default=1, help="number of busy processes")
    ap.add_argument("--pin", type=int, default=None, help="pin the busy processes to this CPU")
    ap.add_argument("--wait-quiet", type=float, default=60.0,
                    help="before each quiet/busy pair wait up to this many s for other processes to go idle")
    ap.add_argument("--threads", type=int, default=None,
                    help="the vector env's threads keyword (1: serial kernel); default: automatic")
    ap.add_argument("--min-batch", type=int, default=None, help="override dolc_gym.sim.PARALLEL_MIN_BATCH")
    ap.add_argument("--compare", action="store_true", help="run every configuration in a child process")
    ap.add_argument("--configs", default="", help="with --compare: comma list of configuration names")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    args.sections = [s for s in args.sections.split(",") if s]
    args.sizes = [int(s) for s in args.sizes.split(",") if s]
    args.configs = [s for s in args.configs.split(",") if s]
    if args.vec_env_steps is None:
        args.vec_env_steps = 1_000_000 if args.quick else 4_000_000
    if args.seeds is None:
        args.seeds = 200 if args.quick else 1000
    if args.trials is None:
        args.trials = 5 if args.quick else 20
    if args.compare:
        child = [a for a in argv if a != "--compare"]
        compare(args, child)
        return
    results = run(args)
    if args.json:
        print("RESULT " + json.dumps(results))


if __name__ == "__main__":
    main()

"""Start-up times of dolc_gym's tools against the issue-23 targets, quiet and beside a busy process.

Usage: ``python benchmarks/startup.py [--cold] [--rounds 3]``. Each figure is the best of
``--rounds`` fresh interpreters (the machine's noise is one-sided), measured first on a quiet
machine, then beside ``python -c "while True: pass"`` on another core:

1. ``--version`` and ``--help`` of every console script and ``python -m`` tool (target <= 1 s);
2. a first env step in a fresh process with a warm numba cache: ``import gymnasium, dolc_gym``,
   ``gym.make``, ``reset``, ``step`` (target <= 1.5 s);
3. with ``--cold`` (minutes): a tiny ``dolc-bench`` run of the default methods and scenarios (1 seed,
   1 trial, the default workers) with an empty numba cache: its wall time, the compile of what it
   needs (``compile_kernels`` before the workers start, as the run prints it) and each kernel's
   compile seconds (target: <= 45 s on 2 cores).

Prints the CPU line, then one table per condition and the targets. A measurement script: no
assertions (``tests/test_cli.py`` checks the 1 s answer of ``--help``/``--version``).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from importlib.metadata import entry_points
from typing import Iterator

TOOLS = sorted(ep.name for ep in entry_points(group="console_scripts")
               if ep.value.split(".")[0].split(":")[0] in ("bench", "train", "dolc_gym"))
MODULES = ("dolc_gym", "train.search", "bench")
FIRST_STEP = ("import gymnasium as gym, dolc_gym\nenv = gym.make('dolc_gym/TwoLinkDOB-v0')\n"
              "env.reset(seed=0)\nenv.step(env.action_space.sample())")
BIN = os.path.dirname(sys.executable)


def _wall(cmd: list[str], rounds: int, env: dict[str, str] | None = None) -> float:
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True, env=env, timeout=600)
        best = min(best, time.perf_counter() - t0)
    return best


@contextmanager
def busy() -> Iterator[None]:
    """A CPU-bound process beside the measurement."""
    p = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        yield
    finally:
        p.kill()
        p.wait()


def measure(rounds: int) -> list[tuple[str, float, float]]:
    """``(what, seconds, target)`` rows."""
    rows = []
    for tool in TOOLS:
        for flag in ("--version", "--help"):
            rows.append((f"{tool} {flag}", _wall([os.path.join(BIN, tool), flag], rounds), 1.0))
    for mod in MODULES:
        for flag in ("--version", "--help"):
            rows.append((f"python -m {mod} {flag}", _wall([sys.executable, "-m", mod, flag], rounds), 1.0))
    _wall([sys.executable, "-c", FIRST_STEP], 1)  # the kernel in the cache (compiled if it was not)
    rows.append(("first env step, fresh process, warm cache", _wall([sys.executable, "-c", FIRST_STEP], rounds), 1.5))
    return rows


def cold_bench() -> tuple[float, float, list[tuple[str, int]]]:
    """A tiny default ``dolc-bench`` run with an empty numba cache: wall seconds, the seconds of its
    kernel compile (``nan`` if it printed none) and the per-kernel compile lines."""
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        t0 = time.perf_counter()
        p = subprocess.run([os.path.join(BIN, "dolc-bench"), "--seeds", "1", "--trials", "1", "--results-dir", out,
                            "--no-plots"], capture_output=True, text=True, env=env, timeout=3600)
        wall = time.perf_counter() - t0
    kernels = [(m.group(1), int(m.group(2))) for m in re.finditer(r"dolc_gym: (\w+) kernel ready in (\d+) s", p.stderr)]
    ready = re.search(r"simulation kernels ready in ([\d.]+) s", p.stderr)
    if p.returncode != 0:
        print(p.stderr[-2000:], file=sys.stderr)
    return wall, float(ready.group(1)) if ready else float("nan"), kernels


def _cpu() -> str:
    try:
        import numba.misc.numba_sysinfo as si

        info = si.get_sysinfo()
        return f"{info.get('CPU Name', '?')}, {os.cpu_count()} CPUs"
    except Exception:  # noqa: BLE001  (a printout only)
        return f"{os.cpu_count()} CPUs"


def main() -> None:
    ap = argparse.ArgumentParser(prog="benchmarks/startup.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cold", action="store_true", help="also the cold compile of a tiny default dolc-bench run")
    args = ap.parse_args()
    print(f"CPU: {_cpu()}; best of {args.rounds} fresh processes each")
    quiet = measure(args.rounds)
    with busy():
        loaded = measure(args.rounds)
    print("\n| what | quiet (s) | busy (s) | target (s) | met |\n|---|---:|---:|---:|---|")
    for (what, q, target), (_, b, _) in zip(quiet, loaded):
        print(f"| {what} | {q:.2f} | {b:.2f} | <= {target:g} | {'yes' if max(q, b) <= target else 'no'} |")
    if args.cold:
        wall, compile_s, kernels = cold_bench()
        print(f"\ncold: a default dolc-bench run (1 seed, 1 trial, default workers) with an empty numba cache took "
              f"{wall:.0f} s; its kernel compile {compile_s:.0f} s (target <= 45 s: "
              f"{'met' if compile_s <= 45 else 'missed'}); per kernel, as they ran side by side:")
        for name, s in kernels:
            print(f"- {name}: {s} s")

if __name__ == "__main__":
    main()

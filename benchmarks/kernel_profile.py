"""Where one simulation step's time goes, pass by pass, on this CPU, and whether LLVM vectorised it.

Usage: ``python benchmarks/kernel_profile.py [--arms N] [--reps R] [--use-cache]``. Prints:

1. the CPU (model, the name LLVM compiles for, its vector features);
2. per pass of the step kernel (:data:`dolc_gym.loop.INNER_PASSES`, one thread): ns per arm-step,
   whether its loop over arms was vectorised and how wide, the masked stores left in it (slow on
   AMD's AVX2 cores) and the vector registers spilled to the stack;
3. the whole step (serial kernel, every arm running a trial) at N = 1024 and 16384 arms, at 50
   and at one simulation step per call, the per-call passes alone, and the kernel's working set
   against the last-level cache; without the per-sample record (the vector env's and the sweeps'
   case) and with it (the single env's: 21 numbers per arm-step into ``rec``, at 16384 arms a
   5.5 GB array whose pages fault in as the trial goes).

The kernels are compiled in this process into a fresh temporary cache (numba cannot show the code
of kernels loaded from its cache), unless ``--use-cache`` (then only timings are printed). Each
pass is timed by a compiled driver that runs it over every block ``R`` times: the passes' inputs are
the state a real step left, so the timings are those of real data. No assertions: a measurement.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time


def _cpu() -> dict:
    from dolc_gym.results.provenance import provenance

    return provenance().get("cpu") or {}


def _llc_bytes() -> int | None:
    """Size of the last-level cache (bytes) from sysfs, or None."""
    base = "/sys/devices/system/cpu/cpu0/cache"
    try:
        sizes = []
        for idx in sorted(os.listdir(base)):
            with open(os.path.join(base, idx, "size")) as f:
                text = f.read().strip()
            mult = {"K": 1024, "M": 1024 ** 2}.get(text[-1], 1)
            sizes.append(int(text.rstrip("KM")) * mult)
        return max(sizes)
    except (OSError, ValueError):
        return None


def _code_facts(fn) -> str:
    """Vector width of the pass's loop, masked stores and stack spills, from its LLVM IR and asm."""
    try:
        sig = fn.signatures[0]
        ir, asm = fn.inspect_llvm(sig), fn.inspect_asm(sig)
    except Exception as exc:  # cached code cannot be inspected
        return f"(code not inspectable: {type(exc).__name__})"
    widths = [int(w) for w in re.findall(r"<(\d+) x double>", ir)] if "vector.body" in ir else []
    vec = f"vectorised {max(widths)} x f64" if widths else "not vectorised"
    masked = len(re.findall(r"llvm\.masked\.store", ir))
    spills = len(re.findall(r"[xyz]mm\d+, -?\d*\(%rsp\)|(?:\bstr\b|\bstp\b).*\[sp", asm))
    return f"{vec:22s} masked stores {masked:3d}  vector spills {spills:4d}"


def main() -> None:
    """Profile the passes and the whole step."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", type=int, default=1024, help="arms of the batch the passes are timed on")
    ap.add_argument("--reps", type=int, default=100, help="runs of each pass over every block")
    ap.add_argument("--use-cache", action="store_true", help="load cached kernels (no code facts)")
    args = ap.parse_args()
    if not args.use_cache:
        os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="dolc_kernel_profile_")
    from numba import njit

    from dolc_gym import loop as L
    from dolc_gym.sim import BatchSim, SimSettings

    cpu = _cpu()
    print(f"# kernel profile -- {time.strftime('%Y-%m-%d %H:%M')}, Python {sys.version.split()[0]}")
    print(f"CPU: {cpu.get('model')}; LLVM target {cpu.get('target') or cpu.get('llvm_name')}; "
          f"features {', '.join(cpu.get('features') or []) or '?'}")

    @njit(nogil=True)
    def drive_block_pass(fn, reps, pv, state, tau_ff, ref, filt, cfg, out, rec, status, scratch, nb):
        for _ in range(reps):
            for c in range(state.shape[0]):
                lo = c * L.LANES
                hi = min(lo + L.LANES, nb)
                fn(lo, hi, state[c], out[c], pv[c if pv.shape[0] > 1 else 0], scratch[0], tau_ff, ref, filt, cfg,
                   rec, status)

    @njit(nogil=True)
    def drive_integrate(fn, reps, pv, state, scratch, nb, h):
        for _ in range(reps):
            for c in range(state.shape[0]):
                lo = c * L.LANES
                fn(min(lo + L.LANES, nb) - lo, pv[c if pv.shape[0] > 1 else 0], scratch[0], h)

    n = args.arms
    sim = BatchSim(SimSettings.build(record=False), num=n, threads=1).start_all()
    sim.step(20)  # compiles the step kernel, and leaves a running trial's data in every row
    pv = sim._kernel_pv()
    print(f"\n## Passes of one simulation step, {n} arms, one thread (ns per arm-step; {args.reps} runs of each)")
    total = 0.0
    for name, fn in L.INNER_PASSES[False].items():
        if name == "record_rows":
            continue  # only with record=True (single envs, tests)
        if name == "integrate":
            run = lambda reps: drive_integrate(fn, reps, pv, sim._state_k, sim._scratch_k, n, 5e-4)  # noqa: E731
        else:
            kargs = (pv, sim._state_k, sim.tau_ff, sim.ref, sim.filt, sim.cfg, sim._out_k, sim.rec, sim.status,
                     sim._scratch_k, n)
            run = lambda reps: drive_block_pass(fn, reps, *kargs)  # noqa: E731
        run(1)
        best = min(_timed(run, args.reps) for _ in range(3)) / (args.reps * n) * 1e9
        used = not name.endswith("_some") and name not in ("integrate", "measured_reward")
        total += best if used else 0.0
        print(f"  {name:16s} {best:7.1f}  {_code_facts(fn)}{'' if used else '   (not in the default step)'}")
    print(f"  {'sum (default step)':16s} {total:7.1f}")

    print("\n## Whole step, serial kernel, every arm running (ns per arm-step, best of 5; record off, as the "
          "vector env and sweeps run it, and on, as the single env keeps its per-sample record)")
    llc = _llc_bytes()
    for record, n in ((False, 1024), (False, 16384), (True, 1024), (True, 16384)):
        sim = BatchSim(SimSettings.build(record=record), num=n, threads=1).start_all()
        sim.step(1)
        many = min(_timed(lambda r: sim.step(r), 50) for _ in range(5)) / (50 * n) * 1e9
        one = min(_timed(lambda r: [sim.step(1) for _ in range(r)], 20) for _ in range(5)) / (20 * n) * 1e9
        call = min(_timed(lambda r: [sim.step(0) for _ in range(r)], 20) for _ in range(5)) / (20 * n) * 1e9
        assert sim.running().all()
        arrays = (sim._kernel_pv(), sim._state_k, sim._out_k, sim._scratch_k, sim.obs, sim.tau_ff, sim.status, sim.ref)
        ws = sum(a.nbytes for a in arrays)
        print(f"  record {'on ' if record else 'off'}, N = {n:5d}: {many:6.1f} ns at 50 steps per call, {one:6.1f} ns at one step per call "
              f"(a call's own begin + finish: {call:5.1f} ns per arm); working set {ws / 2**20:5.1f} MiB"
              + (f" (last-level cache {llc / 2**20:.0f} MiB)" if llc else ""))


def _timed(run, reps: int) -> float:
    t0 = time.perf_counter()
    run(reps)
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()

"""Compile the simulation kernels once (numba caches them on disk), e.g. right after installing.

The kernels come in two friction variants (without and with Coulomb/Stribeck friction, whose passes
differ), each with a step and a fused-trial kernel, serial and threaded (:class:`dolc_gym.loop.Kernels`).
A cold compile costs about a minute per variant on this project's 2-core reference machine, almost
all of it in the variant's own passes, so :func:`compile_kernels` compiles the two variants side by
side in two processes and says so as it goes.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import sys
import time
import traceback
from typing import Any, cast

__all__ = ["compile_kernels"]


def _compile_variant(coulomb: bool, threaded: bool) -> float:
    """In this process: the step and fused kernels of one friction variant, serial (1 arm) and, if
    ``threaded``, threaded (64 arms); returns the seconds it took."""
    import gymnasium as gym
    import numpy as np

    from . import ENV_ID

    t0 = time.perf_counter()
    scenario = "payload+coulomb" if coulomb else "nominal"
    env = gym.make(ENV_ID, scenario=scenario)
    env.reset(seed=0)
    env.step(np.zeros(2))
    for n in (1, 64) if threaded else (1,):
        venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode="disabled",
                            scenario=scenario)
        venv.reset(seed=0)
        venv.step(np.zeros((n, 2)))
        venv.reset(seed=0)
        base = cast(Any, venv.unwrapped)
        base.play_trial(np.zeros((n, base.steps_per_trial, 2)), None, False)
    return time.perf_counter() - t0


def _child(coulomb: bool, threaded: bool, parent: int, results: Any, verbose: bool = True) -> None:
    """A compile process: ignores Ctrl-C (the parent stops it) and dies with its parent; not
    ``verbose``: its kernel announcements (:func:`dolc_gym.sim._call_kernel`) unsaid, as the parent's."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not verbose:
        logging.getLogger("dolc_gym").setLevel(logging.WARNING)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass
    if os.getppid() != parent:
        return
    try:
        results.put((coulomb, _compile_variant(coulomb, threaded), None))
    except BaseException:  # noqa: BLE001  (reported to the parent, which raises it)
        results.put((coulomb, float("nan"), traceback.format_exc()))


def _label(coulomb: bool) -> str:
    return "with" if coulomb else "without"


def compile_kernels(verbose: bool = True, threaded: bool = True, processes: int | None = None) -> float:
    """Compile (or load from numba's cache) the step and fused kernels of both friction variants,
    serial and, if ``threaded``, threaded; the variants in ``processes`` processes side by side
    (default: 2 if this process may use 2 CPUs: this one and a spawned one). ``verbose``: a line as
    the work starts and as each variant is ready (INFO records of this module's logger, on stderr
    unless the application configured logging: :func:`dolc_gym.cli.status_logger`). Returns the wall
    seconds (about a minute cold on 2 cores, about a second warm)."""
    import multiprocessing as mp

    from .cli import status_logger
    from .results.provenance import usable_cpus

    logger = status_logger(__name__)

    def say(text: str) -> None:
        if verbose:
            logger.info("%s", text)

    t0 = time.perf_counter()
    variants = (False, True)
    n = min(2, usable_cpus()) if processes is None else processes
    say(f"compiling or loading the simulation kernels ({'serial and threaded' if threaded else 'serial'}, without and "
        f"with Coulomb friction{f', in {n} processes' if n > 1 else ''}; the first time about a minute each, then "
        "cached) ...")
    if n <= 1:
        for coulomb in variants:
            secs = _compile_variant(coulomb, threaded)
            say(f"kernels {_label(coulomb)} Coulomb friction ready in {secs:.0f} s")
    else:  # the variant with Coulomb friction in a second process, the other one here meanwhile
        ctx = mp.get_context("spawn")
        results = ctx.Queue()
        child = ctx.Process(target=_child, args=(True, threaded, os.getpid(), results, verbose), daemon=True)
        child.start()
        try:
            secs = _compile_variant(False, threaded)
            say(f"kernels {_label(False)} Coulomb friction ready in {secs:.0f} s")
            while True:
                try:
                    coulomb, secs, error = results.get(timeout=0.5)
                    break
                except queue.Empty:  # still at work, unless it ended without a word (killed, or orphaned)
                    if child.exitcode is not None:
                        raise RuntimeError(f"the kernel compile process ended (exit code {child.exitcode}) "
                                           "without its result") from None
            if error is not None:
                raise RuntimeError(f"compiling the kernels {_label(coulomb)} Coulomb friction failed:\n{error}")
            say(f"kernels {_label(coulomb)} Coulomb friction ready in {secs:.0f} s")
        finally:
            if child.is_alive():
                child.terminate()
            child.join(timeout=5)
    wall = time.perf_counter() - t0
    say(f"simulation kernels ready in {wall:.1f} s")
    return wall

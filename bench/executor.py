"""Run the benchmark's work items in this process or in a pool of worker processes, fault-tolerantly.

A *work item* is ``(method label, scenario, seeds)``: the seeds of a batched (vector) method run
together, the others one seed per item. Every item ends as an :class:`Outcome`:

* ``ok``: its per-seed results;
* ``failed``: it raised (the traceback is kept) or its worker process died twice while running it
  (a death breaks the whole pool; the items it interrupted in the other workers are retried without
  being charged: each worker announces the item it starts, and only the dead worker's item counts).

One item's failure never stops the others. Workers are spawned, pin their BLAS, OpenMP and numba
threads to one (so results do not depend on the worker count or placement), ignore SIGINT (the
main process decides), and end themselves when the main process goes away (``PR_SET_PDEATHSIG``
on Linux, and a watchdog that notices the parent's exit elsewhere). The main process turns
SIGTERM into ``SystemExit(143)``; on SIGINT or SIGTERM it stops the pool's processes before it
exits.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable

from .signals import install_signal_handlers, raise_if_signalled  # noqa: F401  (re-exported)
from .work import Item, Outcome, execute_item, pinned_threads

__all__ = ["Item", "Outcome", "backend_problem", "run_items", "execute_item", "pinned_threads", "install_signal_handlers",
           "raise_if_signalled"]

#: Attempts of an item whose worker process died before giving up on it.
MAX_ATTEMPTS = 2


def _die_with_parent(parent: int) -> None:
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watchdog").start()


#: In a worker: the queue on which :func:`_announced` tells the main process which item it starts.
_STARTED: Any = None


def _announced(fn: Callable[[Any, dict[str, Any]], Outcome], item: Any, cfg: dict[str, Any]) -> Outcome:
    """``fn(item, cfg)`` in a worker, after telling the main process ``(pid, item)``: if the worker dies,
    the item it was running is known (and only that one is charged an attempt)."""
    if _STARTED is not None:
        _STARTED.put((os.getpid(), item))
    return fn(item, cfg)


def _worker_init(parent: int, started: Any = None) -> None:
    global _STARTED
    _STARTED = started
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)
    import numba

    numba.set_num_threads(1)  # torch is pinned where it is used (bench/rl.py), not imported here


def _stop_pool(pool: cf.ProcessPoolExecutor) -> dict[int, int | None]:
    """Stop the pool's processes; returns their exit codes ``{pid: exitcode}``."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)  # (shutdown forgets it)
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)
        if p.is_alive():
            p.kill()
            p.join(timeout=5)
    # The pool's manager thread closes its wake-up pipe as it ends; joined here, so the interpreter's exit
    # hook (concurrent.futures.process._python_exit) cannot race it and write to a closed pipe (EBADF).
    if manager is not None:
        manager.join(timeout=5)
    return {p.pid: p.exitcode for p in procs}


def _drain(started: Any, running: dict[int, Any]) -> None:
    """Read the workers' announcements: ``running[pid]`` = the item that worker started last."""
    while not started.empty():
        pid, item = started.get()
        running[pid] = item


def _blame(pending: list[Any], running: dict[int, Any], exits: dict[int, int | None]) -> set[Any]:
    """The unfinished items to charge an attempt after the pool broke: those whose worker died by itself
    (any end but the SIGTERM the pool sends the others once it is broken); if that cannot be told, every
    unfinished item that had started; if none had started, every unfinished item."""
    live = {item for item in running.values() if item in pending}
    dead = {running[pid] for pid, code in exits.items() if pid in running and code != -signal.SIGTERM}
    return (dead & live) or live or set(pending)


def backend_problem(backend: str, address: str | None) -> str | None:
    """What is wrong with a ``--backend`` / ``--address`` choice (one line), or ``None``."""
    if address and backend != "ray":
        return "--address needs --backend ray"
    if backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            return "--backend ray needs Ray: pip install 'dolc_gym[ray]'"
    return None


def run_items(items: list[Any], cfg: dict[str, Any], workers: int, on_done: Callable[[Any, Outcome], None],
              backend: str = "process", address: str | None = None,
              fn: Callable[[Any, dict[str, Any]], Outcome] = None) -> None:
    """Run every item; ``on_done(item, outcome)`` is called in this process as each one ends.

    ``backend="process"``: ``workers == 1`` runs the items here, one after the other; otherwise in
    ``workers`` spawned processes, heaviest (SB3) items first. ``backend="ray"``: as Ray tasks
    (:mod:`bench.ray_backend`; ``address`` of a cluster, or a local Ray with ``workers`` CPUs).
    KeyboardInterrupt / SystemExit propagate after the workers are stopped. ``fn(item, cfg)`` is
    the work (a module-level function, picklable; default :func:`execute_item`); it must return
    an :class:`Outcome` and never raise.
    """
    fn = fn or execute_item
    raise_if_signalled()  # a signal swallowed during the kernel compile that precedes this call
    if backend == "ray":
        from .ray_backend import run_items_ray

        run_items_ray(items, cfg, workers, on_done, address=address, fn=fn)
        return
    if backend != "process":
        raise ValueError(f"unknown backend {backend!r}; valid: process, ray")
    if workers <= 1 or len(items) <= 1:
        for item in items:
            on_done(item, fn(item, cfg))
            raise_if_signalled()
        return
    # one thread per worker, inherited by the spawned workers before they import anything; set only
    # while the pools live, so this process's own numba/BLAS settings are left as they were
    pins = {var: "1" for var in WORKER_THREAD_ENV if var not in os.environ}
    os.environ.update(pins)
    try:
        _run_pool(items, cfg, workers, on_done, fn)
    finally:
        for var in pins:
            os.environ.pop(var, None)


#: Thread-count variables every worker process starts with (at 1 unless already set).
WORKER_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _run_pool(items: list[Any], cfg: dict[str, Any], workers: int, on_done: Callable[[Any, Outcome], None],
              fn: Callable[[Any, dict[str, Any]], Outcome]) -> None:
    """The process-pool loop of :func:`run_items` (retries after a worker's death)."""
    attempts = {item: 0 for item in items}
    pending = list(items)
    ctx = mp.get_context("spawn")
    while pending:
        started = ctx.SimpleQueue()  # (pid, item) as each item starts in a worker
        running: dict[int, Any] = {}
        pool = cf.ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=ctx,
                                      initializer=_worker_init, initargs=(os.getpid(), started))
        broken = False
        try:
            futures = {pool.submit(_announced, fn, item, cfg): item for item in pending}
            for fut in cf.as_completed(futures):
                _drain(started, running)  # (keeps the pipe from filling up)
                item = futures[fut]
                try:
                    outcome = fut.result()
                except BrokenProcessPool:
                    broken = True
                    continue
                except Exception:  # e.g. a result that could not be sent back
                    outcome = Outcome("failed", error=traceback.format_exc())
                pending.remove(item)
                on_done(item, outcome)
                raise_if_signalled()
        finally:
            exits = _stop_pool(pool)
        if broken:
            _drain(started, running)
            for item in _blame(pending, running, exits):
                attempts[item] += 1
            for item in list(pending):
                if attempts[item] >= MAX_ATTEMPTS:
                    pending.remove(item)
                    on_done(item, Outcome("failed", error=f"its worker process died in {attempts[item]} attempts "
                                                          "(killed, or out of memory)"))

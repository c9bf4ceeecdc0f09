"""The benchmark's work items as Ray tasks: on a local Ray or on a cluster (``dolc-bench --backend ray``).

What is shipped and how results come back:

* Each work item (method label, scenario, seeds) and the resolved run settings are the arguments
  of one Ray task (``num_cpus=1``). The task runs :func:`bench.executor.execute_item`, exactly the
  function a process-pool worker runs, and returns its :class:`~bench.executor.Outcome` (per-trial
  metric dicts, or the failure's traceback) through Ray's object store to the driver, which
  verifies nothing remotely and writes every unit file itself, atomically, as each task ends, so
  ``--resume`` and the unit checksums work as with the process backend.
* The project's code travels with the job: the packages ``dolc_gym``, ``baselines``, ``train``
  and ``bench`` of this checkout are uploaded as ``py_modules`` when connecting to a cluster (the
  cluster's Python environment must have the dependencies, e.g. ``pip install dolc_gym[rl]`` of
  the same versions). A local Ray imports them from this environment.
* Every worker pins its compiled-kernel (numba), BLAS/OpenMP and torch threads to one: the
  job's ``env_vars`` set ``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` and
  ``NUMBA_NUM_THREADS`` to 1, and each task also applies threadpoolctl's limit, so results are bit
  for bit those of the process backend.
* A task whose worker dies is retried once by Ray (``max_retries=1``); an exception inside a unit
  is a ``failed`` outcome (recorded under ``failures/``), never a lost result.
* A local Ray leaves nothing behind, even if the driver is killed (SIGKILL, out of memory): Ray's
  head processes die with the driver, but the raylet's agents (dashboard agent, runtime-env agent)
  and its busy workers would live on for about a minute. Every process of the local Ray carries
  ``DOLC_RAY_SESSION=<id>`` in its environment, and a small reaper process (:data:`_REAPER`), which
  waits for the driver's end on a pipe, SIGKILLs the processes carrying that id then (on Linux,
  read from ``/proc``; the reaper never touches another process).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import uuid
from pathlib import Path
from typing import Any, Callable

from .signals import raise_if_signalled
from .work import Outcome, execute_item

__all__ = ["run_items_ray", "THREAD_ENV", "BackendError"]


class BackendError(RuntimeError):
    """The Ray cluster cannot be used as asked (printed as one line, exit status 2)."""

#: Thread pins of every Ray worker.
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
_ROOT = Path(__file__).resolve().parent.parent


def _task(fn: Callable[[Any, dict[str, Any]], Outcome], item: Any, cfg: dict[str, Any]) -> Outcome:
    import numba

    numba.set_num_threads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    return fn(item, cfg)


#: The environment variable naming the local Ray session a process belongs to.
SESSION_ENV = "DOLC_RAY_SESSION"

#: The reaper: ``python -c _REAPER <id>``, its stdin the read end of a pipe the driver holds open. At EOF
#: (the driver closed it, or died) it SIGKILLs every process whose environment has ``DOLC_RAY_SESSION=<id>``,
#: until none is left (at most 10 s).
_REAPER = r"""
import os, signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
try:
    while os.read(0, 4096):
        pass
except OSError:
    pass
mark, me = ("%s=%s" % (sys.argv[1], sys.argv[2])).encode(), os.getpid()
end = time.monotonic() + 10.0
while time.monotonic() < end:
    found = 0
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == me:
            continue
        try:
            with open("/proc/%s/environ" % d, "rb") as fh:
                if mark not in fh.read().split(b"\0"):
                    continue
            os.kill(int(d), signal.SIGKILL)
            found += 1
        except OSError:
            pass
    if not found:
        break
    time.sleep(0.2)
"""


def _start_reaper(session: str) -> Callable[[], None]:
    """Start the reaper of the local Ray session ``session`` (Linux); returns the function that lets it run
    now (closes the pipe). If the driver dies first, the pipe closes by itself."""
    if not sys.platform.startswith("linux") or not os.path.isdir("/proc"):
        return lambda: None
    r, w = os.pipe()  # not inheritable: no child of the driver holds the write end
    env = {k: v for k, v in os.environ.items() if k != SESSION_ENV}
    try:
        subprocess.Popen([sys.executable, "-c", _REAPER, SESSION_ENV, session], stdin=r, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, env=env, close_fds=True, start_new_session=True)
    except OSError:
        os.close(w)
        return lambda: None
    finally:
        os.close(r)
    return lambda: os.close(w)


def run_items_ray(items: list[Any], cfg: dict[str, Any], workers: int, on_done: Callable[[Any, Outcome], None],
                  address: str | None = None, fn: Callable[[Any, dict[str, Any]], Outcome] = execute_item) -> None:
    """Run every item as a Ray task; ``on_done(item, outcome)`` runs in the driver as each ends.

    ``address=None`` starts a local Ray with ``workers`` CPUs (and shuts it down afterwards);
    otherwise connects to ``address`` (``"auto"``, ``"ray://host:10001"``, ...) and ships the
    project's packages to it.
    """
    import ray

    started = False
    reap: Callable[[], None] = lambda: None  # noqa: E731
    ours = signal.getsignal(signal.SIGTERM)  # SIGTERM -> exit 143 (bench.executor): Ray's init replaces it
    if not ray.is_initialized():
        runtime_env: dict[str, Any] = {"env_vars": dict(THREAD_ENV)}
        if address is None:
            session = uuid.uuid4().hex
            reap = _start_reaper(session)
            os.environ[SESSION_ENV] = session  # inherited by every process of the local Ray
            try:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env,
                         logging_level="ERROR")
            except BaseException:
                reap()
                raise
            finally:
                os.environ.pop(SESSION_ENV, None)
        else:
            runtime_env["py_modules"] = [str(_ROOT / p) for p in ("dolc_gym", "baselines", "train", "bench")]
            try:
                ray.init(address=address, log_to_driver=False, runtime_env=runtime_env, logging_level="ERROR")
            except (ConnectionError, RuntimeError, ValueError) as exc:  # no cluster there, a bad address
                raise BackendError(f"--address {address}: cannot connect to a Ray cluster "
                                   f"({str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__})") from None
        started = True
        if signal.getsignal(signal.SIGTERM) is not ours and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, ours)  # Ray's handler dumps a stack and exits 134
    task = ray.remote(num_cpus=1, max_retries=1)(_task)
    refs: dict[Any, Any] = {}
    try:
        refs = {task.remote(fn, item, cfg): item for item in items}
        while refs:
            try:
                done, _ = ray.wait(list(refs), num_returns=1)
            except SystemExit:  # Ray's check of signals inside wait() drops our SIGTERM's code 143 (exits 1)
                raise_if_signalled()
                raise
            for ref in done:
                item = refs.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as exc:  # worker died twice, task cancelled, ...
                    outcome = Outcome("failed", error=f"Ray task failed: {exc}")
                on_done(item, outcome)
                raise_if_signalled()
    finally:
        try:
            for ref in refs:
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()
        finally:
            reap()

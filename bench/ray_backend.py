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
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Any, Callable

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


def run_items_ray(items: list[Any], cfg: dict[str, Any], workers: int, on_done: Callable[[Any, Outcome], None],
                  address: str | None = None, fn: Callable[[Any, dict[str, Any]], Outcome] = execute_item) -> None:
    """Run every item as a Ray task; ``on_done(item, outcome)`` runs in the driver as each ends.

    ``address=None`` starts a local Ray with ``workers`` CPUs (and shuts it down afterwards);
    otherwise connects to ``address`` (``"auto"``, ``"ray://host:10001"``, ...) and ships the
    project's packages to it.
    """
    import ray

    started = False
    ours = signal.getsignal(signal.SIGTERM)  # SIGTERM -> exit 143 (bench.executor): Ray's init replaces it
    if not ray.is_initialized():
        runtime_env: dict[str, Any] = {"env_vars": dict(THREAD_ENV)}
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env,
                     logging_level="ERROR")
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
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                item = refs.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as exc:  # worker died twice, task cancelled, ...
                    outcome = Outcome("failed", error=f"Ray task failed: {exc}")
                on_done(item, outcome)
    finally:
        for ref in refs:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()

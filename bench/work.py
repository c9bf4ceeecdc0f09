"""One unit of the benchmark's work: what an item is, how it ends, and how any process runs it.

Shared by the process pool (:mod:`bench.executor`) and the Ray backend (:mod:`bench.ray_backend`).
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Item", "Outcome", "execute_item", "pinned_threads"]

#: One work item: (method label, track, seeds); a track is a task under a scenario (:func:`bench.units.track_key`).
Item = tuple[str, str, tuple[int, ...]]


@dataclass
class Outcome:
    """How one work item ended."""

    status: str  # "ok" | "failed"
    results: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    error: str = ""
    wall_s: float = 0.0


class pinned_threads:
    """Context: BLAS/OpenMP pools (threadpoolctl) and numba at one thread, as in every worker."""

    def __enter__(self) -> "pinned_threads":
        from threadpoolctl import threadpool_limits

        self._limits = threadpool_limits(limits=1)
        return self

    def __exit__(self, *exc: Any) -> None:
        self._limits.restore_original_limits()


def execute_item(item: Item, cfg: dict[str, Any]) -> Outcome:
    """Run one item (in whatever process); exceptions become a ``failed`` outcome."""
    from .methods import resolve_method, run_unit
    from .units import split_track

    label, track, seeds = item
    t0 = time.perf_counter()
    try:
        task, scenario = split_track(track)
        run = resolve_method(cfg["method_specs"][label], cfg["frame_skip"])
        env_kwargs = {**cfg["env_kwargs"], **cfg.get("tasks", {}).get(task, {})}
        with pinned_threads():
            res = run_unit(run, scenario, list(seeds), cfg["trials"], env_kwargs,
                           {"pretrained": cfg.get("pretrained"), "trust_pickle": cfg.get("trust_pickle", False)})
        return Outcome("ok", res, wall_s=time.perf_counter() - t0)
    except Exception:  # recorded with its traceback; the run goes on
        return Outcome("failed", error=traceback.format_exc(), wall_s=time.perf_counter() - t0)

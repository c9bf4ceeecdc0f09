"""The run scaffolding of ``dolc-bench`` and ``dolc-atlas``, over the project's one command-line front
end :mod:`dolc_gym.cli` (:class:`UsageError`, :class:`Parser`, :func:`make_parser`, re-exported here):

* :class:`Progress`: a tqdm bar on a terminal, one plain line per finished work item otherwise;
* :func:`interruptible`: SIGINT (status 130) and SIGTERM (143) end a run as :class:`Interrupted`,
  after the executor has stopped its workers; the tool says how to go on and returns the status.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from dolc_gym.cli import Parser, UsageError, make_parser, version_text

from .executor import Item, Outcome, backend_problem
from .signals import install_signal_handlers, raise_if_signalled

__all__ = ["UsageError", "Parser", "make_parser", "version_text", "execution_workers", "Progress", "UnitProgress",
           "Interrupted", "interruptible"]

logger = logging.getLogger(__name__)


def execution_workers(args: argparse.Namespace) -> int:
    """The worker count of ``--workers`` (default: the usable CPUs), with ``--backend``/``--address``
    checked (:class:`UsageError` naming the bad flag)."""
    from dolc_gym.results.provenance import usable_cpus

    problem = backend_problem(args.backend, args.address)
    if problem:
        raise UsageError(problem)
    workers = args.workers if args.workers is not None else usable_cpus()
    if workers < 1:
        raise UsageError("--workers must be >= 1")
    return int(workers)


class Progress:
    """Work done out of a total: a tqdm bar on a terminal, one plain line per finished item otherwise
    (an INFO record of this module's logger: ``<prog>: [done/total ...] ...`` on a tool's stderr).

    A subclass names the tool, the counted thing (``unit`` on the bar, ``noun`` in the line) and, in
    :meth:`describe`, how many an item counts and what it is called.
    """

    tool = "dolc"
    unit = "item"
    noun = "items"

    def __init__(self, total: int, quiet: bool) -> None:
        self.total, self.done, self.quiet = total, 0, quiet
        self.t0 = time.perf_counter()
        self.bar = None
        if not quiet and total and sys.stderr.isatty():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit=self.unit, desc=self.tool)

    def describe(self, item: Any) -> tuple[int, str, str]:
        """``(count, name in the line, name on the bar)`` of a finished item."""
        raise NotImplementedError

    def update(self, item: Any, outcome: Outcome) -> None:
        n, what, short = self.describe(item)
        self.done += n
        ok = outcome.status == "ok"
        if self.bar is not None:
            self.bar.update(n)
            self.bar.set_postfix_str(short + ("" if ok else " FAILED"))
        elif not self.quiet:
            logger.info("[%d/%d %s, %.0f s] %s: %s in %.1f s", self.done, self.total, self.noun,
                     time.perf_counter() - self.t0, what, "done" if ok else "FAILED", outcome.wall_s)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class UnitProgress(Progress):
    """``dolc-bench``'s: an item is ``(method label, scenario, seeds)``, one unit per seed."""

    tool, unit, noun = "dolc-bench", "unit", "units"

    def describe(self, item: Item) -> tuple[int, str, str]:
        n = len(item[2])
        return n, f"{item[0]} / {item[1]} / seed{'s' if n > 1 else ''} {','.join(map(str, item[2]))}", \
            f"{item[0]} / {item[1]}"


class Interrupted(Exception):
    """A run stopped by SIGINT (:attr:`status` 130, "interrupted") or SIGTERM (143, "terminated")."""

    def __init__(self, status: int) -> None:
        super().__init__("interrupted" if status == 130 else "terminated")
        self.status = status


@contextmanager
def interruptible() -> Iterator[None]:
    """The block under :func:`bench.signals.install_signal_handlers` (SIGTERM -> ``SystemExit(143)``,
    restored after); a SIGINT or SIGTERM leaves it as :class:`Interrupted` (status 130 or 143)."""
    restore = install_signal_handlers()
    try:
        yield
        raise_if_signalled()  # a signal whose exception was swallowed (numba's cache-load ctypes callback)
    except KeyboardInterrupt:
        raise Interrupted(130) from None
    except SystemExit as exc:
        if exc.code == 143:
            raise Interrupted(143) from None
        raise
    finally:
        restore()

"""The command-line front end every tool of the project is built on (``dolc-bench``, ``dolc-atlas``,
``dolc-reproduce``, ``dolc-demo``, ``dolc-train``, ``dolc-evaluate``, ``python -m train.search``,
``python -m dolc_gym``): one convention for all.

* :func:`make_parser`: an :mod:`argparse` parser named after the program, described by the first
  paragraph of the tool's docstring, with ``--version``;
* a bad command line is a :class:`UsageError`, printed by :func:`run` as one line
  ``<prog>: error: ...`` with exit status 2 (no usage dump), before any work starts;
* status and progress lines are :mod:`logging` records of the module that says them
  (``logging.getLogger(__name__)`` under ``dolc_gym``, ``bench``, ``train``); :func:`run` is the one
  place that shows them: on stderr, one line ``<prog>: <message>`` each (``dolc_gym: <message>`` for
  the library's own, such as a kernel compile), flushed at once, at INFO, or WARNING when the
  parsed flags have ``quiet`` set (``--quiet`` of dolc-bench, dolc-atlas, dolc-reproduce);
* ``--help`` and ``--version`` import nothing heavy: a tool parses its arguments first and imports
  numba, SciPy, torch or Stable-Baselines3 only for the work itself (measured by
  ``benchmarks/startup.py``; tested in ``tests/test_cli.py``).

>>> ap = make_parser("dolc-x", "Do x.\\n\\nMore.")
>>> ap.parse_args(["--nope"])
Traceback (most recent call last):
...
dolc_gym.cli.UsageError: unrecognized arguments: --nope
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Callable, Sequence

__all__ = ["UsageError", "Parser", "make_parser", "version_text", "run", "status_logger"]

#: The project's logger hierarchies, whose records a tool run by :func:`run` shows.
PACKAGES = ("dolc_gym", "bench", "train")


class UsageError(Exception):
    """A bad command line: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are :class:`UsageError` (one line, no usage dump); flags parsed
    with ``quiet`` set (``--quiet``) leave only warnings on the stderr of the tool :func:`run` runs."""

    def error(self, message: str):
        raise UsageError(message)

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        ns, extra = super().parse_known_args(args, namespace)
        if getattr(ns, "quiet", False) is True and _TOOL is not None:
            _TOOL.setLevel(logging.WARNING)
        return ns, extra


def version_text(prog: str) -> str:
    """``"<prog> <package version>"``, the answer to ``--version``."""
    from . import __version__

    return f"{prog} {__version__}"


def make_parser(prog: str, doc: str, epilog: str | None = None) -> Parser:
    """The parser of a command: described by the first paragraph of ``doc``, with ``--version``."""
    ap = Parser(prog=prog, description=doc.strip().split("\n\n")[0], epilog=epilog,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=version_text(prog))
    return ap


class _Stderr(logging.StreamHandler):
    """A handler on whatever ``sys.stderr`` is when a record comes (pytest's capsys replaces it); like
    every :class:`logging.StreamHandler` it flushes each record, so a line shows at once, piped too."""

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:  # (set by StreamHandler.setStream; stderr it stays)
        pass


class _ToolFormat(logging.Formatter):
    """``<prog>: <message>``; the library's records (``dolc_gym.*``) as ``dolc_gym: <message>``."""

    def __init__(self, prog: str) -> None:
        super().__init__("%(message)s")
        self.prog = prog

    def format(self, record: logging.LogRecord) -> str:
        who = "dolc_gym" if record.name.partition(".")[0] == "dolc_gym" else self.prog
        return f"{who}: {super().format(record)}"


class _ToolHandler(_Stderr):
    """The stderr of a tool :func:`run` runs."""

    def __init__(self, prog: str) -> None:
        super().__init__()
        self.setFormatter(_ToolFormat(prog))


#: The handler of the tool :func:`run` runs, if any (``--quiet`` raises its level).
_TOOL: logging.Handler | None = None


@contextmanager
def _tool_logging(prog: str) -> Iterator[logging.Handler]:
    """The project's records on stderr as ``<prog>: <message>`` at INFO while the block runs (an outer
    tool's handler set aside meanwhile); the loggers as they were after."""
    global _TOOL
    handler = _ToolHandler(prog)
    saved = []
    for name in PACKAGES:
        logger = logging.getLogger(name)
        outer = [h for h in logger.handlers if isinstance(h, _ToolHandler)]
        saved.append((logger, logger.level, outer))
        for h in outer:
            logger.removeHandler(h)
        logger.addHandler(handler)
        logger.setLevel(min(logger.getEffectiveLevel(), logging.INFO))
    previous, _TOOL = _TOOL, handler
    try:
        yield handler
    finally:
        _TOOL = previous
        for logger, level, outer in saved:
            logger.removeHandler(handler)
            logger.setLevel(level)
            for h in outer:
                logger.addHandler(h)


def run(prog: str, body: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None) -> int:
    """``body(argv)``'s exit status (``None`` is 0); a :class:`UsageError` it raises is one line on
    stderr, ``<prog>: error: ...``, and status 2. While it runs, the project's status lines show on
    stderr (see the module's docstring)."""
    with _tool_logging(prog):
        try:
            status = body(argv)
        except UsageError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
    return 0 if status is None else int(status)


class _Fallback(_Stderr):
    """``dolc_gym: <message>`` on stderr, only while no other handler would take the record (the
    application configured logging since it was added: then the application's logging decides)."""

    def __init__(self) -> None:
        super().__init__()
        self.setFormatter(logging.Formatter("dolc_gym: %(message)s"))

    def filter(self, record: logging.LogRecord) -> bool:
        logger: logging.Logger | None = logging.getLogger(record.name)
        while logger is not None:
            if any(h is not self for h in logger.handlers):
                return False
            logger = logger.parent if logger.propagate else None
        return bool(super().filter(record))


_FALLBACK_LOCK = threading.Lock()


def status_logger(name: str) -> logging.Logger:
    """``logging.getLogger(name)`` for a status line that library users must see too (a kernel
    compile: a script calling ``gym.make`` would otherwise sit 40 s in silence).

    If the application configured no logging (no handler above ``name``), the package's logger
    (``dolc_gym``, ``train``) gets a stderr handler, ``dolc_gym: <message>`` at INFO, which stays
    silent once the application configures logging; an application with logging decides itself.
    """
    logger = logging.getLogger(name)
    with _FALLBACK_LOCK:
        if not logger.hasHandlers():
            top = logging.getLogger(name.partition(".")[0])
            top.addHandler(_Fallback())
            if top.level == logging.NOTSET:
                top.setLevel(logging.INFO)
    return logger

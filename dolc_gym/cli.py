"""The command-line front end every tool of the project is built on (``dolc-bench``, ``dolc-atlas``,
``dolc-reproduce``, ``dolc-demo``, ``dolc-train``, ``dolc-evaluate``, ``python -m train.search``,
``python -m dolc_gym``): one convention for all.

* :func:`make_parser`: an :mod:`argparse` parser named after the program, described by the first
  paragraph of the tool's docstring, with ``--version``;
* a bad command line is a :class:`UsageError`, printed by :func:`run` as one line
  ``<prog>: error: ...`` with exit status 2 (no usage dump), before any work starts;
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
import sys
from typing import Callable, Sequence

__all__ = ["UsageError", "Parser", "make_parser", "version_text", "run"]


class UsageError(Exception):
    """A bad command line: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are :class:`UsageError` (one line, no usage dump)."""

    def error(self, message: str):
        raise UsageError(message)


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


def run(prog: str, body: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None) -> int:
    """``body(argv)``'s exit status (``None`` is 0); a :class:`UsageError` it raises is one line on
    stderr, ``<prog>: error: ...``, and status 2."""
    try:
        status = body(argv)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0 if status is None else int(status)

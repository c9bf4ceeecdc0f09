"""Regenerate the result tables of README.md, train/README.md, docs/tasks.md and docs/reproduce.md from the committed code
(``make docs-tables``).

Each table in a README sits between two markers naming a block of :data:`BLOCKS`::

    <!-- table:reproduce -->
    | method | ... |
    <!-- /table -->

The block's command runs into ``results/docs-<name>/`` and the table of its ``table.md`` (the
Markdown table only, not its legend) replaces the lines between the markers, so a README shows
only what a run of the committed code printed. Usage::

    python -m bench.docs_tables                 # every block
    python -m bench.docs_tables reproduce race  # some
    python -m bench.docs_tables --cheap         # the blocks a test re-runs (tests/test_docs_tables.py)
    python -m bench.docs_tables --check         # compare, write nothing; exit 1 on a difference
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Block", "BLOCKS", "read_block", "table_of", "comparable", "main"]

ROOT = Path(__file__).resolve().parent.parent
_BEGIN = re.compile(r"^<!-- table:([A-Za-z0-9_-]+) -->$")
_END = "<!-- /table -->"
#: Columns left out of a comparison: wall time varies from run to run.
VOLATILE = ("s/trial",)


@dataclass(frozen=True)
class Block:
    """A README table: the command (``argv`` of the console script's ``main``; ``{out}`` is the results
    folder), the ``table.md`` under it (its ``nth`` table), and whether a test re-runs it (``cheap``:
    under a minute). Blocks with the same tool and command share one run."""

    tool: str
    argv: tuple[str, ...]
    table: str = "table.md"
    cheap: bool = False
    nth: int = 0


_SUITE = ("--preset", "suite", "--results-dir", "{parent}", "--name", "{name}", "--overwrite", "--quiet")
BLOCKS: dict[str, Block] = {
    "reproduce": Block("reproduce", ("--out", "{out}", "--no-plots", "--quiet"), cheap=True),
    "reproduce-long": Block("reproduce", ("--out", "{out}", "--long", "--no-plots", "--quiet"), "long/table.md",
                            cheap=True),
    "reproduce-long-benchmark": Block("reproduce", ("--out", "{out}", "--long", "--limits", "benchmark", "--no-plots",
                                                   "--quiet"), "long/table.md", cheap=True),
    "bench-default": Block("bench", ("--results-dir", "{parent}", "--name", "{name}", "--overwrite", "--quiet")),
    "race": Block("bench", ("--preset", "race", "--results-dir", "{parent}", "--name", "{name}", "--overwrite",
                            "--no-plots", "--quiet")),
    "race-long": Block("bench", ("--preset", "race_long", "--results-dir", "{parent}", "--name", "{name}",
                                 "--overwrite", "--no-plots", "--quiet")),
    "tasks": Block("tasks", ("--out", "{root}/docs/figures", "--table", "{out}/table.md")),
    **{name: Block("bench", _SUITE, "suite.md", nth=k) for k, name in enumerate(("suite", "suite-aggregate",
                                                                                 "suite-improvement"))},
}
FILES = ("README.md", "train/README.md", "docs/tasks.md", "docs/reproduce.md")
_RUNS: dict[tuple[str, tuple[str, ...], str], Path] = {}  # (tool, argv, results) -> folder: blocks of one run share it


def run_block(name: str, results: Path) -> list[str]:
    """Run block ``name`` into ``results/docs-<name>`` (or reuse the run of an earlier block with the
    same command) and return its table's lines."""
    block = BLOCKS[name]
    key = (block.tool, block.argv, str(results))
    if key not in _RUNS:
        out = results / f"docs-{name}"
        argv = [a.format(out=out, parent=results, name=out.name, root=ROOT) for a in block.argv]
        if block.tool == "reproduce":
            from .reproduce import main as tool
        elif block.tool == "tasks":
            from .task_figures import main as tool
        else:
            from .cli import main as tool
        status = tool(argv)
        if status != 0:
            raise RuntimeError(f"block {name}: {block.tool} {' '.join(argv)} exited with {status}")
        _RUNS[key] = out
    return table_of((_RUNS[key] / block.table).read_text(), block.nth)


def reuse_block(name: str, folder: Path, allow_code_change: bool = False) -> list[str]:
    """The table of a finished run of block ``name``'s command in ``folder``; refused if that run's code is not
    this checkout's, unless ``allow_code_change`` (then both hashes and the run's commit are printed)."""
    from dolc_gym.io import read_json

    from .units import code_hash

    cfg = read_json(folder / "config.json")
    ran, now = cfg.get("code_hash"), code_hash()
    if ran != now:
        commit = (cfg.get("provenance", {}).get("git") or {}).get("commit")
        msg = f"{folder} was computed by code {ran} (commit {commit}), this checkout is {now}"
        if not allow_code_change:
            raise SystemExit(f"{msg}: re-run the block, or pass --allow-code-change and say so beside the table")
        print(f"warning: {msg}", file=sys.stderr)
    return table_of((folder / BLOCKS[name].table).read_text(), BLOCKS[name].nth)


def table_of(markdown: str, nth: int = 0) -> list[str]:
    """The ``nth`` (default: first) Markdown table of ``markdown`` (its lines)."""
    lines = markdown.splitlines()
    end = 0
    for _ in range(nth + 1):
        start = next(i for i in range(end, len(lines)) if lines[i].startswith("|"))
        end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return lines[start:end]


def comparable(table: list[str]) -> list[list[str]]:
    """Cells of a table without the :data:`VOLATILE` columns (and without alignment padding)."""
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in table]
    drop = {i for i, h in enumerate(rows[0]) if h in VOLATILE}
    return [[c for i, c in enumerate(r) if i not in drop] for k, r in enumerate(rows) if k != 1]


def read_block(text: str, name: str) -> list[str] | None:
    """The table lines of block ``name`` in ``text`` (``None``: no such block)."""
    lines = text.splitlines()
    for i, ln in enumerate(lines):
        m = _BEGIN.match(ln.strip())
        if m and m.group(1) == name:
            end = lines.index(_END, i)
            return lines[i + 1:end]
    return None


def write_block(text: str, name: str, table: list[str]) -> str:
    """``text`` with block ``name``'s lines replaced by ``table``."""
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.strip() == f"<!-- table:{name} -->")
    end = lines.index(_END, i)
    return "\n".join(lines[:i + 1] + table + lines[end:]) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(prog="docs-tables", description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help=f"blocks to regenerate (default: all of {', '.join(BLOCKS)})")
    ap.add_argument("--cheap", action="store_true", help="only the blocks a test re-runs")
    ap.add_argument("--check", action="store_true", help="compare with the READMEs and write nothing")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--from", dest="source", default=None,
                    help="with one block: take the table from this finished run of the block's command (its folder) "
                         "instead of running it; refused if that run's code differs from this checkout's")
    ap.add_argument("--allow-code-change", action="store_true", help="with --from: accept a run of other code")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in BLOCKS]
    if unknown:
        ap.error(f"unknown block(s) {unknown}; valid: {list(BLOCKS)}")
    names = args.names or [n for n, b in BLOCKS.items() if b.cheap or not args.cheap]
    status = 0
    if args.source is not None and len(names) != 1:
        ap.error("--from takes exactly one block name")
    for name in names:
        table = run_block(name, Path(args.results_dir)) if args.source is None else reuse_block(name, Path(args.source),
                                                                                      args.allow_code_change)
        for rel in FILES:
            path = ROOT / rel
            text = path.read_text()
            old = read_block(text, name)
            if old is None:
                continue
            if args.check:
                same = comparable(old) == comparable(table)
                print(f"{rel} {name}: {'same' if same else 'DIFFERS'}")
                status |= 0 if same else 1
            elif old != table:
                path.write_text(write_block(text, name, table))
                print(f"{rel} {name}: regenerated")
            else:
                print(f"{rel} {name}: unchanged")
    return status


if __name__ == "__main__":
    sys.exit(main())

"""Regenerate the result tables of README.md, train/README.md, docs/tasks.md and docs/reproduce.md from the committed code,
and the measured figures of README.md and docs/install.md from their records (``make docs-tables``).

Each table in a README sits between two markers naming a block of :data:`BLOCKS`::

    <!-- table:reproduce -->
    | method | ... |
    <!-- /table -->

The block's command runs into ``results/docs-<name>/`` and the table of its ``table.md`` (the
Markdown table only, not its legend) replaces the lines between the markers, so a README shows
only what a run of the committed code printed.

A second kind of block holds figures measured by a tool too slow or too disturbing to run here (the
quick start's timings: ``python -m bench.quickstart [--busy]``, about 15 minutes a condition), which
records them in ``docs/measurements/``; each run of this module renders such a block again from those
records (no measurement, just rendering: :data:`FIGURES`), and a missing record reads "not measured"::

    <!-- figures:quickstart -->
    | step | quiet | busy |
    ...
    <!-- /figures -->

Usage::

    python -m bench.docs_tables                 # every block
    python -m bench.docs_tables reproduce race  # some
    python -m bench.docs_tables quickstart      # the figures of the quick start only (instant)
    python -m bench.docs_tables --cheap         # the blocks a test re-runs (tests/test_docs_tables.py), and the figures
    python -m bench.docs_tables --check         # compare, write nothing; exit 1 on a difference
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

__all__ = ["Block", "BLOCKS", "FIGURES", "read_block", "table_of", "comparable", "render_quickstart", "main"]

ROOT = Path(__file__).resolve().parent.parent
#: The records the figures blocks are rendered from (written by ``bench.quickstart``).
MEASUREMENTS = ROOT / "docs" / "measurements"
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
FILES = ("README.md", "train/README.md", "docs/tasks.md", "docs/reproduce.md", "docs/install.md")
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


def read_block(text: str, name: str, kind: str = "table") -> list[str] | None:
    """The lines of block ``name`` (between ``<!-- kind:name -->`` and ``<!-- /kind -->``) in ``text``
    (``None``: no such block)."""
    lines = text.splitlines()
    for i, ln in enumerate(lines):
        if ln.strip() == f"<!-- {kind}:{name} -->":
            end = lines.index(f"<!-- /{kind} -->", i)
            return lines[i + 1:end]
    return None


def write_block(text: str, name: str, table: list[str], kind: str = "table") -> str:
    """``text`` with the lines of every block ``name`` of this ``kind`` replaced by ``table``."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        out.append(lines[i])
        if lines[i].strip() == f"<!-- {kind}:{name} -->":
            i = lines.index(f"<!-- /{kind} -->", i)
            out += table
            continue
        i += 1
    return "\n".join(out) + "\n"


#: The quick start's steps as the figures block names them (``bench.quickstart.STEPS``).
QUICKSTART_ROWS = (("install", "`make install` (pip, then the kernels' one compile)"),
                   ("bench", "`make bench` (kernels compiled)"),
                   ("test", "`make test`"))
QUICKSTART_CONDITIONS = ("quiet", "busy")


def duration(seconds: float) -> str:
    """Whole seconds, with the minutes beside from a minute on: ``42 s``, ``163 s (2 min 43 s)``, ``120 s (2 min)``."""
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    m, r = divmod(s, 60)
    return f"{s} s ({m} min {r} s)" if r else f"{s} s ({m} min)"


def _step_cell(record: dict | None, step: str) -> str:
    entry = next((e for e in (record or {}).get("steps", []) if e.get("step") == step), None)
    if entry is None:
        return "not measured"
    if entry.get("status") == "not run":
        return "not run"
    if entry.get("status") != "ok" or entry.get("seconds") is None:
        return f"failed (exit {entry.get('exit_code')})"
    cell = duration(entry["seconds"])
    tests = (entry.get("pytest") or {}).get("tests")
    return f"{cell}, {tests} tests" if tests is not None else cell


def _provenance_line(condition: str, record: dict | None, folder: Path) -> str:
    if record is None:
        file = folder / f"quickstart-{condition}.json"
        rel = file.relative_to(ROOT) if file.is_relative_to(ROOT) else file
        flag = " --busy" if condition == "busy" else ""
        return f"- {condition}: not measured (`python -m bench.quickstart{flag}` writes `{rel}`)"
    date = datetime.fromisoformat(record["date"]).astimezone(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    cpu = record.get("cpu") or {}
    model = cpu.get("model") or cpu.get("llvm_name") or "CPU unknown"
    if cpu.get("llvm_name") and cpu["llvm_name"] not in model:
        model = f"{model} {cpu['llvm_name']}"
    flags = f" ({', '.join(cpu['features'])})" if cpu.get("features") else ""
    load = record.get("load_average_start")
    line = (f"- {condition}: commit {record['commit'][:7]}, {date}, {model}{flags}, {record.get('cpus')} CPUs"
            + (f", load average {load[0]:.2f} at the start" if load else ""))
    busy = record.get("busy")
    if busy:
        line += f"; beside `{busy['command']}`"
    return line


def render_quickstart(folder: Path | None = None) -> list[str]:
    """The figures block ``quickstart``: a table step | quiet | busy of ``bench.quickstart``'s records in
    ``folder`` (default :data:`MEASUREMENTS`), then one line per record naming its commit, date and CPU."""
    from dolc_gym.io import read_json

    folder = MEASUREMENTS if folder is None else Path(folder)
    records = {c: read_json(folder / f"quickstart-{c}.json") if (folder / f"quickstart-{c}.json").is_file() else None
               for c in QUICKSTART_CONDITIONS}
    lines = ["| step | " + " | ".join(QUICKSTART_CONDITIONS) + " |",
             "|---|" + "---:|" * len(QUICKSTART_CONDITIONS)]
    for step, label in QUICKSTART_ROWS:
        lines.append(f"| {label} | " + " | ".join(_step_cell(records[c], step) for c in QUICKSTART_CONDITIONS) + " |")
    lines.append("")
    lines += [_provenance_line(c, records[c], folder) for c in QUICKSTART_CONDITIONS]
    return lines


#: Blocks rendered from records (``<!-- figures:NAME -->``): name -> renderer (no argument: the committed records).
FIGURES = {"quickstart": render_quickstart}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(prog="docs-tables", description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help=f"blocks to regenerate (default: all of {', '.join([*FIGURES, *BLOCKS])})")
    ap.add_argument("--cheap", action="store_true", help="only the blocks a test re-runs (and the figures blocks)")
    ap.add_argument("--check", action="store_true", help="compare with the READMEs and write nothing")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--from", dest="source", default=None,
                    help="with one block: take the table from this finished run of the block's command (its folder) "
                         "instead of running it; refused if that run's code differs from this checkout's")
    ap.add_argument("--allow-code-change", action="store_true", help="with --from: accept a run of other code")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in BLOCKS and n not in FIGURES]
    if unknown:
        ap.error(f"unknown block(s) {unknown}; valid: {[*FIGURES, *BLOCKS]}")
    names = args.names or [*FIGURES, *(n for n, b in BLOCKS.items() if b.cheap or not args.cheap)]
    status = 0
    if args.source is not None and (len(names) != 1 or names[0] not in BLOCKS):
        ap.error("--from takes exactly one table block name")
    for name in names:
        if name in FIGURES:  # rendered from the records: cheap, compared line for line
            kind, new = "figures", FIGURES[name]()
        elif args.source is None:
            kind, new = "table", run_block(name, Path(args.results_dir))
        else:
            kind, new = "table", reuse_block(name, Path(args.source), args.allow_code_change)
        label = name if kind == "table" else f"{kind}:{name}"
        for rel in FILES:
            path = ROOT / rel
            text = path.read_text()
            old = read_block(text, name, kind)
            if old is None:
                continue
            if args.check:
                same = (comparable(old) == comparable(new)) if kind == "table" else old == new
                print(f"{rel} {label}: {'same' if same else 'DIFFERS'}")
                status |= 0 if same else 1
            elif old != new:
                path.write_text(write_block(text, name, new, kind))
                print(f"{rel} {label}: regenerated")
            else:
                print(f"{rel} {label}: unchanged")
    return status

if __name__ == "__main__":
    sys.exit(main())

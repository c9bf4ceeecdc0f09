"""``report.html``: the report as one self-contained page (no network, no script: figures and data inline).

Written by :func:`dolc_gym.results.report.write_report` beside ``table.md``; it shows

* the comparison table, cell for cell the one of ``table.md`` (:func:`dolc_gym.results.report.table_parts`;
  limited cells keep their dagger †) split in two so that it fits the page: the main table (the keys and
  the error columns: RMS@k, greedy, P(beats), executions to 1 mm, limited trials, diverged) and, on demand
  (a ``<details>``), the other columns (seeds, executions, torque, wall time) of the same rows; every
  header names its unit (:func:`header`); a cell's CI may wrap under its value; a table still wider than
  the page scrolls in its own box, its first column sticky; then its legend and the run's legend;
* the learning curves, one figure per task, scenario and time law: the figures of the PNG files, drawn once
  by :func:`dolc_gym.results.report.plot_curves` (matplotlib) and inlined as SVG (text as text, no script):
  the executed IQM over seeds of every method with its 95 % CI band, a dotted line for the greedy
  evaluation (never executed) of noisy methods; log y axis in mm. Methods of one family
  (:func:`~dolc_gym.results.report.family`: ``rlc@1kHz``, ``rlc@100Hz``, ``rlc_filtered@1kHz``) get
  distinct dashes and open markers in method order (:func:`~dolc_gym.results.report.curve_styles`), so
  curves that coincide still show (the dashes let the line below through) and tell apart in the legend;
* the definitions (those of ``summary.json``), the provenance (``config["provenance"]``: versions,
  git commit, machine, CPU) and the whole configuration (``config.json``).

Every text that comes from the run (method and scenario names, the legend, the configuration) is
escaped with :func:`html.escape`; in the figures, by matplotlib's SVG writer.
"""

from __future__ import annotations

import html
import json
import os
import re
from pathlib import Path
from typing import Any

from dolc_gym.io import to_jsonable, write_atomic

__all__ = ["write_html", "header"]

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 1.5em auto; max-width: 1400px;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ddd; }
nav a { margin-right: 1em; }
.scroll { overflow-x: auto; max-width: 100%; }
table { border-collapse: collapse; font-size: 0.85em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.4em; white-space: nowrap; }
th { background: #f3f3f3; vertical-align: bottom; }
table.data th { white-space: normal; min-width: 4em; }
th .h { display: block; max-width: 8em; margin: 0 auto; } th .unit { color: #555; font-weight: normal; white-space: nowrap; }
table.data tr > :first-child { position: sticky; left: 0; z-index: 1; background: #fff; }
table.data thead tr > :first-child { background: #f3f3f3; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.wrap { white-space: normal; }
td .ci { white-space: nowrap; color: #555; font-size: 0.92em; }
td.limited, table.data tr > td.limited:first-child { background: #fff4e0; }
tbody tr:nth-child(even) td:not(.limited) { background: #fafafa; }
details.more { margin: 0.6em 0; } details.more > summary { cursor: pointer; color: #0645ad; }
.legend { font-size: 0.85em; color: #444; max-width: 100em; }
.plot { margin: 1em 0; border: 1px solid #eee; }
.plot svg { display: block; max-width: 100%; height: auto; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.8em; }
dt { font-weight: bold; margin-top: 0.5em; } dd { margin-left: 1.5em; }
code { background: #f3f3f3; padding: 0 0.2em; }
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _inline(text: str) -> str:
    """Escaped text with Markdown's `code` and **bold**."""
    s = _e(text)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)


def _markdown_lite(text: str) -> str:
    """The run's legend (Markdown from the caller: paragraphs, ``- `` lists, `code`, **bold**) as HTML."""
    out: list[str] = []
    para: list[str] = []
    items: list[str] = []

    def flush() -> None:
        if para:
            out.append("<p>" + " ".join(_inline(p) for p in para) + "</p>")
            para.clear()
        if items:
            out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in items) + "</ul>")
            items.clear()

    for line in text.splitlines():
        line = line.strip()
        if line.startswith(("- ", "* ")):
            if para:
                flush()
            items.append(line[2:])
        elif not line:
            flush()
        else:
            if items:
                flush()
            para.append(line)
    flush()
    return "\n".join(out)


#: Units of the comparison table's columns (:func:`dolc_gym.results.report.table_parts`), by column name:
#: ``(pattern, label, unit)``; ``label`` may use the pattern's groups. Text columns (method, task,
#: scenario, protocol, time law) carry none, nor does a probability named ``P(...)``.
HEADER_UNITS: tuple[tuple[str, str, str], ...] = (
    (r"RMS@(\d+)", r"RMS@\1", "mm"),  # Cartesian RMS error, IQM [95 % CI] (report._mm: metres -> mm)
    (r"greedy@(\d+)", r"greedy@\1", "mm"),  # the greedy evaluation's RMS, same cells
    (r"executions@(\d+)", r"executions@\1", "count"),  # plant executions, median over seeds
    (r"torque RMS@(\d+) \(N m\)", r"torque RMS@\1, joints 1, 2", "N m"),  # torque_rms_nm_1, _2
    (r"executions to 1 mm", "executions to 1 mm", "count"),
    (r"limited trials", "limited trials", "count/total"),  # over seeds x trials
    (r"diverged", "diverged", "seeds"),  # "sim k/n, learning k/n" or "no"
    (r"s/trial", "wall time", "s/trial"),  # wall_s_per_trial
    (r"seeds", "seeds", "count"),
)
#: Columns of the comparison table shown on demand (a ``<details>`` under the main table), not in it.
DETAIL_COLUMNS = re.compile(r"seeds|executions@\d+|torque RMS@.*|s/trial")
_CI = re.compile(r"(\S+) (\[[^\]]*\](?: †)?)")


def header(col: str) -> tuple[str, str]:
    """``(label, unit)`` of a comparison-table column (``table.md``'s name; :data:`HEADER_UNITS`);
    ``unit`` is ``""`` for text columns, probabilities ``P(...)`` and names not listed."""
    for pattern, label, unit in HEADER_UNITS:
        m = re.fullmatch(pattern, col)
        if m:
            return m.expand(label), unit
    return col, ""


def _breakable(text: str, underscore: bool = True) -> str:
    """Escaped ``text`` that may break (``<wbr>``, no character added) after ``+`` (and ``_``) and before ``@``."""
    after = "[_+]" if underscore else "[+]"
    return re.sub(rf"(?<={after})|(?=@)", "<wbr>", _e(text)).removeprefix("<wbr>")


def _th(col: str, units: dict[str, str] | None) -> str:
    """A header cell: the label and its unit (``units``: the unit of each column, ``None``: :func:`header`);
    ``data-col`` keeps ``table.md``'s column name."""
    label, unit = header(col) if units is None else (col, units.get(col, ""))
    u = f' <span class="unit">({_e(unit)})</span>' if unit else ""
    return f'<th data-col="{_e(col)}" scope="col"><span class="h">{_breakable(label)}{u}</span></th>'


def _td(text: str, how: str, first: bool = False) -> str:
    """A cell, its text unchanged; a value with its CI (``v [lo, hi]``) may wrap before the bracket, a
    name (left-aligned) where :func:`_breakable` lets it, except in the first column (the method)."""
    text = str(text)
    cls = ["num"] if how == "right" else [] if first else ["wrap"]
    if text.endswith("†"):
        cls.append("limited")
    m = _CI.fullmatch(text) if how == "right" else None
    inner = _breakable(text, underscore=False) if "wrap" in cls else _e(text)
    if m:
        cls.append("wrap")
        inner = f'<span class="v">{_e(m.group(1))}</span> <span class="ci">{_e(m.group(2))}</span>'
    attr = f' class="{" ".join(cls)}"' if cls else ""
    return f"<td{attr}>{inner}</td>"


def _table_html(rows: list[dict[str, str]], align: list[str], table_id: str | None = None,
                columns: list[str] | None = None, units: dict[str, str] | None = None) -> str:
    """``rows`` (of ``columns``, default all) as a table in its own horizontal scroll box (a fallback: the
    page itself never scrolls sideways); ``units``: see :func:`_th`."""
    how = dict(zip(rows[0], align))
    cols = list(rows[0]) if columns is None else columns
    head = "".join(_th(c, units) for c in cols)
    body = ["<tr>" + "".join(_td(row[c], how[c], k == 0) for k, c in enumerate(cols)) + "</tr>" for row in rows]
    ident = f' id="{_e(table_id)}"' if table_id else ""
    return (f'<div class="scroll"><table{ident} class="data"><thead><tr>{head}</tr></thead>\n<tbody>\n'
            + "\n".join(body) + "\n</tbody></table></div>")


def _comparison_html(rows: list[dict[str, str]], align: list[str]) -> str:
    """The comparison table: the main table (keys and error columns) and, in a ``<details>``, the
    :data:`DETAIL_COLUMNS` of the same rows beside their keys (the left-aligned columns)."""
    how = dict(zip(rows[0], align))
    keys = [c for c in rows[0] if how[c] == "left"]
    detail = [c for c in rows[0] if how[c] != "left" and DETAIL_COLUMNS.fullmatch(c)]
    main = [c for c in rows[0] if c not in detail]
    out = _table_html(rows, align, "comparison", main)
    if detail:
        names = ", ".join(f"{label} ({unit})" if unit else label for label, unit in map(header, detail))
        out += (f'\n<details class="more" id="comparison-more"><summary>More columns: {_e(names)}</summary>\n'
                + _table_html(rows, align, "comparison-details", keys + detail) + "\n</details>")
    return out


def _suite_units(heading: str, rows: list[dict[str, str]], align: list[str]) -> dict[str, str]:
    """Units of a task-suite table's columns (:func:`dolc_gym.results.suite.suite_parts`): mm for the
    methods' RMS per track, the score's and the profile's fractions; the probabilities name themselves."""
    units: dict[str, str] = {}
    for col, how in zip(rows[0], align):
        if how == "left":
            continue
        if heading.startswith("RMS@"):
            units[col] = "mm"
        elif col.startswith("score"):
            units[col] = "dimensionless"
        elif col.startswith("runs <="):
            units[col] = "fraction of runs"
        elif next(iter(rows[0])).startswith("P("):
            units[col] = "probability"
    return units


def _plots_html(figures: list[tuple[str, str]]) -> str:
    """The figures ``(title, inline <svg>)`` of :func:`dolc_gym.results.report.plot_curves`, one per section."""
    parts = [f'<h3>{_e(title)}</h3>\n<div class="plot" id="curves-{k}">{svg}</div>'
             for k, (title, svg) in enumerate(figures)]
    return "\n".join(parts) or "<p>(no results)</p>"


def _provenance_html(prov: Any) -> str:
    if not isinstance(prov, dict):
        return "<p>(no provenance recorded)</p>"
    git = prov.get("git") or {}
    commit = git.get("commit") or "unknown"
    rows = [("git commit", f"{commit}{' (work tree dirty)' if git.get('dirty') else ''}")]
    rows += [(k, prov[k]) for k in ("platform", "machine", "cpus", "time") if k in prov]
    cpu = prov.get("cpu")
    if isinstance(cpu, dict):  # one line: model, LLVM name, numba's target, features
        rows.append(("cpu", f"{cpu.get('model') or 'unknown'} (LLVM {cpu.get('llvm_name') or 'unknown'}); numba "
                            f"target {cpu.get('target') or 'unknown'}; {' '.join(cpu.get('features') or []) or '-'}"))
    rows += [(f"version: {k}", v) for k, v in (prov.get("versions") or {}).items()]
    rows += [(k, json.dumps(to_jsonable(v))) for k, v in prov.items()
             if k not in ("git", "versions", "platform", "machine", "cpus", "time")
             and not (k == "cpu" and isinstance(v, dict))]
    return ('<table id="provenance"><tbody>'
            + "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows) + "</tbody></table>")


def write_html(figures: list[tuple[str, str]], config: dict[str, Any], out_path: str | os.PathLike,
               table: tuple[list[dict[str, str]], list[str], list[str]], definitions: dict[str, str],
               title: str | None = None, legend: str = "",
               suite: list[tuple[str, list[dict[str, str]], list[str], list[str]]] | None = None) -> Path:
    """Write the report page to ``out_path`` (atomically) and return its path.

    Args:
        figures: the learning curves, ``(title, inline <svg>)`` (:func:`dolc_gym.results.report.plot_curves`).
        config: the run's configuration (``config.json``), with its ``provenance``.
        out_path: the file to write (``report.html`` of the results folder).
        table: ``(rows, align, legend lines)`` of :func:`dolc_gym.results.report.table_parts`, the
            cells of ``table.md``.
        definitions: the definitions shown (as in summary.json).
        title: the page's heading (default: "dolc_gym report" and the run's name).
        legend: extra Markdown shown after the table (e.g. the method names).
        suite: the task suite's tables ``(heading, rows, align, legend lines)``
            (:func:`dolc_gym.results.suite.suite_parts`), shown in a "Task suite" section.
    """
    out_path = Path(out_path)
    if title is None:
        title = "dolc_gym report" + (f": {config['name']}" if isinstance(config, dict) and config.get("name") else "")
    rows, align, legend_lines = table
    table_html = _comparison_html(rows, align) if rows else "<p>(no results)</p>"
    table_legend = "".join(f"<p>{_e(line)}</p>" for line in legend_lines if line.strip())
    suite_html = "".join(f"<h3>{_e(h)}</h3>\n{_table_html(r, a, units=_suite_units(h, r, a))}\n<div class=\"legend\">"
                         + "".join(f"<p>{_e(line)}</p>" for line in lg if line.strip()) + "</div>\n"
                         for h, r, a, lg in (suite or []) if r)
    if suite_html:
        suite_html = f'<h2 id="suite">Task suite</h2>\n{suite_html}'
    config_json = json.dumps(to_jsonable({k: v for k, v in config.items() if k != "provenance"}), indent=2,
                             ensure_ascii=False)
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(title)}</title>
<style>{_CSS}</style>
</head>
<body>
<h1>{_e(title)}</h1>
<nav><a href="#table">Table</a>{'<a href="#suite">Task suite</a>' if suite_html else ''}<a href="#curves">Learning curves</a><a href="#definitions">Definitions</a>
<a href="#provenance-section">Provenance</a><a href="#configuration">Configuration</a></nav>
<h2 id="table">Comparison</h2>
{table_html}
<div class="legend">{table_legend}</div>
<div class="legend">{_markdown_lite(legend)}</div>
{suite_html}
<h2 id="curves">Learning curves</h2>
<p class="legend">Interquartile mean over seeds of the trials as executed (a line: solid, or dashed with open
markers for the second and later methods of a family such as rlc, so that curves that coincide still show) and its
95 % CI (band); dotted: the greedy evaluation (never executed) of methods that explore. The PNG files
<code>learning_curves_*.png</code>, where written, hold the same figures.</p>
{_plots_html(figures)}
<h2 id="definitions">Definitions</h2>
<dl>{"".join(f"<dt>{_e(k)}</dt><dd>{_e(v)}</dd>" for k, v in definitions.items())}</dl>
<h2 id="provenance-section">Provenance</h2>
{_provenance_html(config.get("provenance"))}
<h2 id="configuration">Configuration</h2>
<pre id="config">{_e(config_json)}</pre>
</body>
</html>
"""
    return write_atomic(out_path, page)

"""``report.html``: the report as one self-contained page (no network: plotly.js and the data inlined).

Written by :func:`dolc_gym.results.report.write_report` beside ``table.md``; it shows

* the comparison table, cell for cell the one of ``table.md`` (:func:`dolc_gym.results.report.table_parts`;
  limited cells keep their dagger †), its legend and the run's legend;
* the learning curves, one interactive plot (plotly) per scenario and time law: the executed IQM over
  seeds of every method with its 95 % CI band, a dotted line for the greedy evaluation (never executed) of
  noisy methods; log y axis in mm; hovering a point shows method, trial and value;
* the definitions (those of ``summary.json``), the provenance (``config["provenance"]``: versions,
  git commit, machine, CPU) and the whole configuration (``config.json``).

Every text that comes from the run (method and scenario names, the legend, the configuration) is
escaped with :func:`html.escape`; in the plots it goes through plotly as escaped entities, which plotly
shows as plain text. The page holds plotly.js once (about 4.8 MB), inline.
"""

from __future__ import annotations

import html
import json
import os
import re
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from dolc_gym.io import to_jsonable, write_atomic

__all__ = ["write_html", "curve_figures"]

#: Trace colours (plotly's default qualitative sequence), cycled over the methods of a plot.
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 1.5em auto; max-width: 1400px;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ddd; }
nav a { margin-right: 1em; }
.scroll { overflow-x: auto; }
table { border-collapse: collapse; font-size: 0.85em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.5em; white-space: nowrap; }
th { background: #f3f3f3; position: sticky; top: 0; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.limited { background: #fff4e0; }
tbody tr:nth-child(even) td:not(.limited) { background: #fafafa; }
.legend { font-size: 0.85em; color: #444; max-width: 100em; }
.plot { margin: 1em 0; border: 1px solid #eee; }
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


def _table_html(rows: list[dict[str, str]], align: list[str]) -> str:
    head = "".join(f"<th>{_e(c)}</th>" for c in rows[0])
    body = []
    for row in rows:
        cells = []
        for (col, text), how in zip(row.items(), align):
            cls = ["num"] if how == "right" else []
            if str(text).endswith("†"):
                cls.append("limited")
            attr = f' class="{" ".join(cls)}"' if cls else ""
            cells.append(f"<td{attr}>{_e(text)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f'<div class="scroll"><table id="comparison"><thead><tr>{head}</tr></thead>\n<tbody>\n'
            + "\n".join(body) + "\n</tbody></table></div>")


def _mm_list(values: Iterable[float]) -> list[float | None]:
    """Metres -> mm, 6 significant digits (keeps the page small); non-finite and non-positive -> null
    (a log axis cannot show them)."""
    out: list[float | None] = []
    for v in values:
        v = None if v is None else float(v)
        out.append(float(f"{1e3 * v:.6g}") if v is not None and np.isfinite(v) and v > 0 else None)
    return out


def _rgba(hex_colour: str, alpha: float) -> str:
    r, g, b = (int(hex_colour[i:i + 2], 16) for i in (1, 3, 5))
    return f"rgba({r},{g},{b},{alpha})"


def curve_figures(records: list[dict[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    """The learning-curve figures as plotly figure dicts, one per task, scenario and time law: ``(title, fig)``."""
    key = lambda r: (r.get("task", "circle"), r["scenario"], r["time_law"])  # noqa: E731
    groups = list(dict.fromkeys(key(r) for r in records))
    multi_law = len({law for _, _, law in groups}) > 1
    tasks = {task for task, _, _ in groups} != {"circle"}
    figures = []
    for task, scenario, law in groups:
        data: list[dict[str, Any]] = []
        group = [r for r in records if key(r) == (task, scenario, law)]
        for k, r in enumerate(group):
            colour = COLOURS[k % len(COLOURS)]
            name = html.escape(r["method"], quote=False)  # plotly shows &lt; &gt; &amp; as text: never markup
            t = list(range(1, r["n_trials"] + 1))
            c = r["curve"]
            lo, hi = _mm_list(c["ci_low"]), _mm_list(c["ci_high"])
            lg = f"m{k}"
            if lo != hi:
                data.append({"type": "scatter", "x": t, "y": hi, "mode": "lines", "line": {"width": 0},
                             "legendgroup": lg, "showlegend": False, "hoverinfo": "skip"})
                data.append({"type": "scatter", "x": t, "y": lo, "mode": "lines", "line": {"width": 0},
                             "fill": "tonexty", "fillcolor": _rgba(colour, 0.2), "legendgroup": lg,
                             "showlegend": False, "hoverinfo": "skip"})
            data.append({"type": "scatter", "x": t, "y": _mm_list(c["iqm"]), "mode": "lines", "name": name,
                         "legendgroup": lg, "line": {"color": colour, "width": 2},
                         "customdata": [[a, b] for a, b in zip(lo, hi)],
                         "hovertemplate": "<b>%{fullData.name}</b><br>trial %{x}<br>executed IQM %{y:.4g} mm"
                                          "<br>95 % CI [%{customdata[0]:.4g}, %{customdata[1]:.4g}] mm<extra></extra>"})
            ex = r.get("greedy_curve")
            if ex is not None:
                data.append({"type": "scatter", "x": t, "y": _mm_list(ex["iqm"]), "mode": "lines",
                             "name": f"{name} (greedy, not executed)", "legendgroup": lg,
                             "line": {"color": colour, "width": 1, "dash": "dot"},
                             "hovertemplate": "<b>%{fullData.name}</b><br>trial %{x}<br>greedy IQM %{y:.4g} mm"
                                              " (an evaluation, not executed)<extra></extra>"})
        title = f"{f'{task}, ' if tasks else ''}{scenario}{f', {law} law' if multi_law else ''}"
        layout: dict[str, Any] = {
            "title": {"text": f"{html.escape(title, quote=False)}: executed trials, IQM over seeds, 95 % CI"},
            "xaxis": {"title": {"text": "trial"}, "rangemode": "tozero"},
            "yaxis": {"title": {"text": "Cartesian RMS error (mm)"}, "type": "log"},
            "hovermode": "closest", "height": 480, "margin": {"l": 70, "r": 20, "t": 50, "b": 50},
            "legend": {"font": {"size": 11}, "traceorder": "grouped"}, "plot_bgcolor": "white",
        }
        layout["xaxis"].update(showgrid=True, gridcolor="#e5e5e5", zeroline=False)
        layout["yaxis"].update(showgrid=True, gridcolor="#e5e5e5")
        figures.append((title, {"data": data, "layout": layout}))
    return figures


def _plots_html(records: list[dict[str, Any]]) -> str:
    import plotly.io as pio

    parts = []
    for k, (title, fig) in enumerate(curve_figures(records)):
        div = pio.to_html(fig, include_plotlyjs=(k == 0), full_html=False, validate=False, div_id=f"curves-{k}",
                          default_height="480px", config={"displaylogo": False, "responsive": True})
        parts.append(f'<h3>{_e(title)}</h3>\n<div class="plot">{div}</div>')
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


def write_html(records: list[dict[str, Any]], config: dict[str, Any], out_path: str | os.PathLike,
               table: tuple[list[dict[str, str]], list[str], list[str]], definitions: dict[str, str],
               title: str | None = None, legend: str = "",
               suite: list[tuple[str, list[dict[str, str]], list[str], list[str]]] | None = None) -> Path:
    """Write the report page to ``out_path`` (atomically) and return its path.

    Args:
        records: :func:`dolc_gym.results.report.summarise` output.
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
    table_html = _table_html(rows, align) if rows else "<p>(no results)</p>"
    table_legend = "".join(f"<p>{_e(line)}</p>" for line in legend_lines if line.strip())
    suite_html = "".join(f"<h3>{_e(h)}</h3>\n{_table_html(r, a)}\n<div class=\"legend\">"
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
<p class="legend">Interquartile mean over seeds of the trials as executed (solid) and its 95 % CI (band);
dotted: the greedy evaluation (never executed) of methods that explore. Click a legend entry to hide a method, drag to zoom, double-click to reset.</p>
{_plots_html(records)}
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

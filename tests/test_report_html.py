"""report.html: a self-contained page, checked in a real headless browser (Debian's chromium).

The browser test loads the page from file:// with name resolution disabled, lets plotly's inlined JS
run (virtual time), and checks the rendered DOM (the comparison table cell for cell, plotly's
``.js-plotly-plot`` divs and ``svg.main-svg`` elements with drawn lines, the legend entries), a
hover label made by plotly itself, and a screenshot (a non-blank PNG with the traces' colours). It is
skipped when no chromium binary is found, except under CI (``CI=true``), where .ci/run installs one.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from dolc_gym.results.report import per_trial_frame, table_parts, write_report
from dolc_gym.results.report_html import COLOURS, curve_figures

#: A method name that would be markup if it were not escaped.
TRICKY = 'x<i>y</i>&"q"@100Hz'
WINDOW = (1280, 2400)


def _rows():
    """Two methods x two scenarios x 4 seeds x 12 trials; TRICKY acts with noise (greedy != online) and
    has a clipped trial 12 in seed 1 (a limited cell)."""
    out = []
    for scenario, scale in (("nominal", 1.0), ("payload+coulomb", 1.1)):
        for method, base in (("rlc@1kHz", 12e-3), (TRICKY, 16e-3)):
            for seed in range(4):
                for t in range(1, 13):
                    rms = scale * base * 0.75 ** t * (1 + 0.05 * seed)
                    row = {"method": method, "scenario": scenario, "seed": seed, "trial": t, "cartesian_rms_m": rms,
                           "executions": t,
                           "ff_saturated_steps": 5 if (method == TRICKY and seed == 1 and t == 12) else 0,
                           "torque_saturated_steps": 0, "diverged": False, "torque_rms_nm_1": 50.0,
                           "torque_rms_nm_2": 18.0, "cartesian_mean_m": 0.7 * rms, "cartesian_max_m": 2.5 * rms}
                    if method == TRICKY:
                        row["greedy_cartesian_rms_m"] = 0.7 * rms
                    out.append(row)
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    config = {"name": "tiny", "seeds": [0, 1, 2, 3],
              "provenance": {"versions": {"python": "3.x", "dolc_gym": "0.1.0"},
                             "git": {"commit": "0123456789abcdef0123456789abcdef01234567", "dirty": False},
                             "platform": "Linux-test", "machine": "x86_64", "cpus": 2, "time": "2026-12-16T00:00:00"}}
    records, _, files = write_report(per_trial_frame(_rows()), out, config, reference="rlc@1kHz", plots=False,
                                     legend="Methods:\n- `rlc@1kHz`: the law\n- <script>alert(1)</script>")
    return out, records, files


def test_page_is_self_contained_and_escaped(report):
    out, records, files = report
    assert "report.html" in files
    page = (out / "report.html").read_text(encoding="utf-8")
    size = len(page.encode())
    assert 3e6 < size < 8e6, size  # plotly.js (~4.8 MB) once, and the data
    assert not re.search(r"<script[^>]*\ssrc=", page) and not re.search(r"<link\b", page)  # nothing fetched
    assert page.count("Plotly.newPlot(") == len(curve_figures(records)) == 2
    assert TRICKY not in page and "<script>alert(1)" not in page
    assert html_escape(TRICKY) in page
    assert "0123456789abcdef0123456789abcdef01234567" in page and "iqm" in page  # provenance, definitions


def test_curve_figures_mm_log_ci_and_greedy(report):
    records = [r for r in report[1] if r["scenario"] == "nominal"]
    (title, fig), = curve_figures(records)
    assert title == "nominal" and fig["layout"]["yaxis"]["type"] == "log"
    names = [t.get("name") for t in fig["data"] if t.get("showlegend", True)]
    assert names == ["rlc@1kHz", html_escape(TRICKY, quote=False),
                     html_escape(TRICKY, quote=False) + " (greedy, not executed)"]
    line = next(t for t in fig["data"] if t.get("name") == "rlc@1kHz")
    assert line["y"][0] == pytest.approx(1e3 * records[0]["curve"]["iqm"][0], rel=1e-5)  # mm
    assert "%{fullData.name}" in line["hovertemplate"] and "trial %{x}" in line["hovertemplate"]
    bands = [t for t in fig["data"] if t.get("fill") == "tonexty"]
    assert len(bands) == 2  # one CI band per method
    greedy = [t for t in fig["data"] if t.get("line", {}).get("dash") == "dot"]
    assert len(greedy) == 1  # only the noisy method


def html_escape(s: str, quote: bool = True) -> str:
    import html

    return html.escape(s, quote=quote)


# -- the browser ------------------------------------------------------------------------------------------


def _chromium() -> str:
    for name in (os.environ.get("DOLC_CHROMIUM"), "chromium", "chromium-browser", "google-chrome",
                 "google-chrome-stable"):
        if name and shutil.which(name):
            return shutil.which(name)
    if os.environ.get("CI"):
        pytest.fail("no chromium binary under CI: .ci/run must install Debian's chromium")
    pytest.skip("no chromium binary found (apt-get install chromium, or set DOLC_CHROMIUM): browser test skipped")


def _browse(page: Path, tmp: Path, screenshot: Path | None = None) -> str:
    """The DOM of ``page`` after its scripts ran (headless chromium, no network, virtual time)."""
    cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", "--host-resolver-rules=MAP * ~NOTFOUND", f"--user-data-dir={tmp / 'profile'}",
           "--virtual-time-budget=5000", f"--window-size={WINDOW[0]},{WINDOW[1]}"]
    if screenshot is not None:
        cmd.append(f"--screenshot={screenshot}")
    cmd += ["--dump-dom", page.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


class _Dom(HTMLParser):
    """What the test reads of the dumped DOM: the comparison table, plotly's elements, legend and hover texts."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[tuple[str, dict]] = []
        self.table: list[list[tuple[str, str]]] = []  # rows of (cell text, class)
        self.table_tags: set[str] = set()
        self.plot_divs = self.main_svgs = self.lines = 0
        self.legend: list[str] = []
        self.hover: list[str] = []
        self.tags: list[str] = []

    def _in(self, pred) -> bool:
        return any(pred(t, a) for t, a in self.stack)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = (a.get("class") or "").split()
        self.tags.append(tag)
        in_table = self._in(lambda t, at: t == "table" and at.get("id") == "comparison")
        if in_table:
            self.table_tags.add(tag)
            if tag == "tr":
                self.table.append([])
        self.plot_divs += tag == "div" and "js-plotly-plot" in cls
        self.main_svgs += tag == "svg" and "main-svg" in cls
        self.lines += tag == "path" and "js-line" in cls and bool(re.search(r"\d", a.get("d") or ""))
        if tag not in ("br", "meta", "img", "input", "hr", "link", "col", "wbr", "source", "area", "base", "embed"):
            self.stack.append((tag, {**a, "class": cls}))
        if in_table and tag in ("td", "th"):
            self.table[-1].append(("", " ".join(cls)))

    def handle_endtag(self, tag):
        while self.stack:
            if self.stack.pop()[0] == tag:
                break

    def handle_data(self, data):
        if not self.stack:
            return
        tag, a = self.stack[-1]
        if tag in ("td", "th") and self._in(lambda t, at: t == "table" and at.get("id") == "comparison"):
            text, cls = self.table[-1][-1]
            self.table[-1][-1] = (text + data, cls)
        if self._in(lambda t, at: t == "text" and "legendtext" in at["class"]):
            self.legend.append(data)
        if self._in(lambda t, at: t == "g" and "hovertext" in at["class"]):
            self.hover.append(data)


def test_report_renders_in_headless_chromium(report, tmp_path):
    out, records, _ = report
    shot = tmp_path / "report.png"
    dom = _Dom()
    dom.feed(_browse(out / "report.html", tmp_path, shot))

    # the table, cell for cell as table.md formats it (the dagger on limited cells), nothing but text inside
    rows, _, _ = table_parts(records)
    assert [c for c, _ in dom.table[0]] == list(rows[0])
    assert [[c for c, _ in r] for r in dom.table[1:]] == [list(r.values()) for r in rows]
    assert dom.table_tags <= {"thead", "tbody", "tr", "th", "td"}
    assert "i" not in dom.tags  # TRICKY's <i> stayed text
    tricky = next(r for r in dom.table[1:] if r[0][0] == TRICKY)
    rms12 = tricky[[c for c, _ in dom.table[0]].index("RMS@12")]
    assert rms12[0].endswith(" †") and "limited" in rms12[1]
    iqm = next(r for r in records if r["method"] == "rlc@1kHz")["trials"]["12"]["iqm"]
    assert any(c.startswith(f"{1e3 * iqm:.3f} [") for c, _ in dom.table[1])  # an IQM cell in mm

    # plotly ran: one plot per scenario, its SVG layers, drawn lines and the legend
    assert dom.plot_divs == 2
    assert dom.main_svgs >= 2 * dom.plot_divs
    assert dom.lines >= 2 * 3  # per plot: 2 executed lines and 1 greedy evaluation
    assert dom.legend == 2 * ["rlc@1kHz", TRICKY, TRICKY + " (greedy, not executed)"]

    # the screenshot: a PNG of the window, not blank, with the traces' colours drawn
    from PIL import Image

    with Image.open(shot) as im:
        assert im.format == "PNG" and im.size == WINDOW
        rgb = im.convert("RGB")
    colours = rgb.getcolors(maxcolors=1 << 20)
    assert len(colours) > 100
    nonwhite = sum(n for n, c in colours if c != (255, 255, 255))
    assert nonwhite > 0.02 * WINDOW[0] * WINDOW[1]
    counts = {c: n for n, c in colours}
    for hex_colour in COLOURS[:2]:
        c = tuple(int(hex_colour[i:i + 2], 16) for i in (1, 3, 5))
        assert counts.get(c, 0) > 100, hex_colour


def test_hover_shows_method_trial_and_value(report, tmp_path):
    """plotly's own hover label (Plotly.Fx.hover on the page's first plot) names method, trial and value."""
    out, records, _ = report
    page = (out / "report.html").read_text(encoding="utf-8")
    fig = curve_figures(records)[0][1]
    k = next(i for i, t in enumerate(fig["data"]) if t.get("name") == html_escape(TRICKY, quote=False))
    probe = ('<script>setTimeout(function () { Plotly.Fx.hover("curves-0", [{curveNumber: %d, pointNumber: 4}]); }, 500);'
             "</script></body>" % k)
    (tmp_path / "hover.html").write_text(page.replace("</body>", probe), encoding="utf-8")
    dom = _Dom()
    dom.feed(_browse(tmp_path / "hover.html", tmp_path))
    rec = next(r for r in records if r["method"] == TRICKY and r["scenario"] == "nominal")
    value = float(f"{1e3 * rec['curve']['iqm'][4]:.6g}")
    assert dom.hover[:3] == [TRICKY, "trial 5", f"executed IQM {value:.4g} mm"], json.dumps(dom.hover)

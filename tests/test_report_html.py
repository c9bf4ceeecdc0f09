"""report.html: a self-contained page, checked in a real headless browser (Debian's chromium).

The learning curves are matplotlib's figures, those of the PNG files, inlined as SVG (no script). The
static tests read the SVG of the page as written (one curve per method, its CI band, the greedy line, the
legend's texts, log axis in mm, coinciding curves told apart by dashes and open markers, a large legend
outside the axes) and the PNG (the curve beneath a coinciding one still shows). The browser test loads
the page from file:// with name resolution disabled and checks the rendered DOM (the comparison table
cell for cell, split into its main and its details table, the figures' drawn curves and legend texts) and
a screenshot (a non-blank PNG with the curves' colours). The layout test renders the page of a wide run
(13 methods, tasks, CIs) at 1400 x 900 px and measures it in the page (a probe script): neither the page
nor any table scrolls sideways, nor does a figure. Browser tests are skipped when no chromium binary is
found, except under CI (``CI=true``), where .ci/run installs one.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from dolc_gym.results.report import (
    COLOURS,
    DASHES,
    GREEDY_DASH,
    SYMBOLS,
    curve_styles,
    family,
    per_trial_frame,
    table_parts,
    write_report,
)
from dolc_gym.results.report_html import header

#: A method name that would be markup if it were not escaped.
TRICKY = 'x<i>y</i>&"q"@100Hz'
#: A method whose curves are those of rlc@1kHz, number for number (as rlc_filtered's in the benchmark).
TWIN = "rlc_filtered@1kHz"
WINDOW = (1280, 2400)
#: The layout test's window: the page must fit 1400 px without scrolling sideways.
LAYOUT_WINDOW = (1400, 900)
#: Units a numeric column's header may carry, in brackets (a probability names itself ``P(...)``).
UNITS = {"mm", "N m", "s/trial", "count", "count/total", "seeds", "dimensionless", "fraction of runs", "probability"}


def _rows():
    """Three methods x two scenarios x 4 seeds x 12 trials; TRICKY acts with noise (greedy != online) and
    has a clipped trial 12 in seed 1 (a limited cell); TWIN's numbers are rlc@1kHz's."""
    out = []
    for scenario, scale in (("nominal", 1.0), ("payload+coulomb", 1.1)):
        for method, base in (("rlc@1kHz", 12e-3), (TRICKY, 16e-3), (TWIN, 12e-3)):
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
    assert size < 300_000, size  # two figures as SVG and the data (plotly.js alone was 4.8 MB)
    assert "<script" not in page and not re.search(r"<link\b", page)  # nothing run
    assert not re.search(r'\s(src|href)="(?!#)', page)  # nothing fetched: every link is within the page
    assert len(_figures(page)) == 2  # one per scenario
    assert TRICKY not in page and "<script>alert(1)" not in page
    assert html_escape(TRICKY) in page
    assert "0123456789abcdef0123456789abcdef01234567" in page and "iqm" in page  # provenance, definitions


# -- the figures' SVG, as written ---------------------------------------------------------------------------

SVG = "{http://www.w3.org/2000/svg}"


def _figures(page: str) -> list[ET.Element]:
    """The inline ``<svg>`` figures of a page, parsed as XML (comments kept: matplotlib's tick labels)."""
    found = re.findall(r'<div class="plot" id="curves-\d+">(<svg\b.*?</svg>)\s*</div>', page, re.S)
    return [ET.fromstring(f, parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))) for f in found]


def _groups(svg: ET.Element, kind: str) -> dict[int, ET.Element]:
    """The figure's groups of one kind of artist (``curve``, ``band``, ``greedy``), by method index."""
    out = {}
    for g in svg.iter(SVG + "g"):
        m = re.fullmatch(rf"c\d+-{kind}-(\d+)", g.get("id") or "")
        if m:
            out[int(m[1])] = g
    return out


def _style(el: ET.Element) -> dict[str, str]:
    return dict(tuple(x.strip() for x in kv.split(":", 1)) for kv in (el.get("style") or "").split(";") if ":" in kv)


def _line(g: ET.Element) -> ET.Element:
    """A line group's stroked path (the curve; its markers are <use> elements)."""
    path, = [p for p in g.iter(SVG + "path") if p.get("id") is None]
    return path


def _vertices(path: ET.Element) -> np.ndarray:
    return np.array(re.findall(r"[ML] (-?[\d.]+) (-?[\d.]+)", path.get("d")), dtype=float)


def _texts(el: ET.Element) -> list[str]:
    return ["".join(t.itertext()).strip() for t in el.iter(SVG + "text")]


def _legend(svg: ET.Element) -> ET.Element:
    legend, = [g for g in svg.iter(SVG + "g") if re.fullmatch(r"c\d+-legend_1", g.get("id") or "")]
    return legend


def _box(path: ET.Element) -> tuple[float, float, float, float]:
    v = _vertices(path)
    return v[:, 0].min(), v[:, 1].min(), v[:, 0].max(), v[:, 1].max()


def _axes_box(svg: ET.Element) -> tuple[float, float, float, float]:
    """The plot area: the axes' background rectangle (the first patch of the axes group)."""
    axes, = [g for g in svg.iter(SVG + "g") if re.fullmatch(r"c\d+-axes_1", g.get("id") or "")]
    return _box(next(axes.iter(SVG + "path")))


def _decades(svg: ET.Element) -> dict[int, float]:
    """The y axis' major ticks: ``{exponent: y}`` of the labels 10^e (the tick marks' positions)."""
    out = {}
    for g in svg.iter(SVG + "g"):
        if not re.fullmatch(r"c\d+-ytick_\d+", g.get("id") or ""):
            continue
        label = [c.text for c in g.iter(ET.Comment) if c.text and "10^" in c.text]
        if label:
            e = int(re.search(r"10\^\{(-?\d+)\}", label[0])[1])
            out[e] = float(next(u for u in g.iter(SVG + "use")).get("y"))
    return out


def test_figures_show_each_method_in_mm_on_a_log_axis(report):
    """Per scenario: one line per method (its IQM at every trial), a CI band each, one dotted greedy line for
    the method that explores; legend texts are the method names; the y axis is logarithmic in mm: each
    curve's points sit where the records' IQM (mm) falls between the axis' decade ticks."""
    out, records, _ = report
    page = (out / "report.html").read_text(encoding="utf-8")
    figures = _figures(page)
    assert len(figures) == 2
    for svg, scenario in zip(figures, ("nominal", "payload+coulomb")):
        group = [r for r in records if r["scenario"] == scenario]
        assert [r["method"] for r in group] == ["rlc@1kHz", TRICKY, TWIN]
        assert _texts(_legend(svg)) == ["rlc@1kHz", TRICKY, TRICKY + " (greedy, not executed)", TWIN]
        texts = _texts(svg)
        assert "Cartesian RMS error (mm)" in texts and "trial" in texts
        assert f"{scenario}: executed trials, IQM over seeds, 95 % CI" in texts
        curves, bands, greedy = _groups(svg, "curve"), _groups(svg, "band"), _groups(svg, "greedy")
        assert sorted(curves) == sorted(bands) == [0, 1, 2] and sorted(greedy) == [1]
        decades = _decades(svg)
        assert len(decades) >= 2
        (e0, y0), (e1, y1) = sorted(decades.items())[:2]
        per_decade = (y0 - y1) / (e1 - e0)  # px per decade (SVG y grows downwards)
        for k, r in enumerate(group):
            v = _vertices(_line(curves[k]))
            assert len(v) == r["n_trials"] == 12
            assert np.allclose(np.diff(v[:, 0]), np.diff(v[:, 0])[0])  # trials 1..12, evenly spaced
            mm = 1e3 * np.asarray(r["curve"]["iqm"])
            assert np.allclose(v[:, 1], y0 - (np.log10(mm) - e0) * per_decade, atol=0.01), r["method"]
        g = _style(_line(greedy[1]))
        assert g["stroke-dasharray"] == "1,2" and float(g.get("stroke-width", 1)) == 1  # dotted, thin (SVG's default)
        assert float(_style(_line(curves[1]))["stroke-width"]) == 1.5
        assert g["stroke"] == _style(_line(curves[1]))["stroke"]  # the method's colour
        gv = _vertices(_line(greedy[1]))
        assert np.all(gv[:, 1] > _vertices(_line(curves[1]))[:, 1])  # greedy = 0.7 x executed: below it


def test_coinciding_curves_have_distinct_styles(report):
    """rlc@1kHz and TWIN draw the same numbers: their lines differ in dash and marker (TWIN's dashes let
    rlc@1kHz's line show through), and no two executed lines of a figure share colour, dash and marker."""
    out, _, _ = report
    figures = _figures((out / "report.html").read_text(encoding="utf-8"))
    assert len(figures) == 2
    for svg in figures:
        curves = _groups(svg, "curve")
        a, b = _line(curves[0]), _line(curves[2])  # rlc@1kHz, TWIN
        assert a.get("d") == b.get("d")  # drawn exactly on top of each other
        sa, sb = _style(a), _style(b)
        assert "stroke-dasharray" not in sa and sb["stroke-dasharray"] == "6,12", (sa, sb)
        assert not list(curves[0].iter(SVG + "use")) and len(list(curves[2].iter(SVG + "use"))) == 12  # open markers

        def look(g):
            s = _style(_line(g))
            marker = [p.get("d") for p in g.iter(SVG + "path") if p.get("id")]
            return s["stroke"], s.get("stroke-dasharray"), s.get("stroke-dashoffset"), tuple(marker)

        looks = [look(g) for g in curves.values()]
        assert len(set(looks)) == len(looks), looks
        for g in curves.values():
            for u in g.iter(SVG + "use"):
                assert _style(u)["fill-opacity"] == "0"  # open


def test_png_shows_coinciding_curves(report, tmp_path):
    """The PNG is the same figure: rlc@1kHz's line shows beneath TWIN's (the same numbers, drawn after it):
    hundreds of pixels of its colour, where before only its legend sample had it (24 pixels)."""
    from PIL import Image

    out, records, _ = report
    write_report(per_trial_frame(_rows()), tmp_path, {}, reference="rlc@1kHz", plots=True)
    with Image.open(tmp_path / "learning_curves_nominal.png") as im:
        size = im.size
        counts = {c: n for n, c in im.convert("RGB").getcolors(maxcolors=1 << 20)}
    for hex_colour in COLOURS[:3]:
        assert counts.get(tuple(int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)), 0) > 300, (hex_colour, counts)
    svg = _figures((out / "report.html").read_text(encoding="utf-8"))[0]
    assert abs(float(svg.get("width")) - size[0]) <= 0.03 * size[0]  # shown at the PNG's size
    assert abs(float(svg.get("height")) - size[1]) <= 0.03 * size[1]


def test_curve_styles_by_family_and_order():
    """Styles follow the family rank in method order (the benchmark's 13 methods; colours repeat after
    ten, and a method whose colour and style an earlier one has takes the next style)."""
    methods = ["fb_only@1kHz", "fb_dob@1kHz", "rlc@1kHz", "rlc@100Hz", "rlc_filtered@1kHz", "ilc_d@1kHz",
               "ilc_pd_q@1kHz", "ilc_norm_opt@1kHz", "ilc_gradient@1kHz", "ilc_constrained@1kHz",
               "ilc_datadriven@1kHz", "oracle@1kHz", "ppo_residual@100Hz"]
    styles = curve_styles(methods)
    assert styles == curve_styles(list(methods))  # deterministic
    assert [family(m) for m in methods[2:5]] == ["rlc"] * 3 and styles[2:5] == [0, 1, 2]
    assert styles[:2] == [0, 1] and styles[5:11] == [0, 1, 2, 3, 4, 5]
    assert styles[12] == 1  # ppo_residual: rlc@1kHz's colour, so not its solid line
    looks = [(COLOURS[k % len(COLOURS)], DASHES[s], SYMBOLS[s]) for k, s in enumerate(styles)]
    assert len(set(looks)) == len(looks)
    assert GREEDY_DASH not in DASHES and DASHES[0] == "solid" and SYMBOLS[0] is None


def test_headers_carry_units(report):
    """Every numeric column of the comparison table names its unit (or is a probability ``P(...)``);
    table.md keeps its own column names."""
    out, records, _ = report
    rows, align, _ = table_parts(records)
    for col, how in zip(rows[0], align):
        label, unit = header(col)
        assert (unit in UNITS) if how == "right" and not col.startswith("P(") else unit == "", (col, unit)
    assert header("RMS@12") == ("RMS@12", "mm") and header("s/trial") == ("wall time", "s/trial")
    assert header("torque RMS@12 (N m)") == ("torque RMS@12, joints 1, 2", "N m")
    md = (out / "table.md").read_text(encoding="utf-8")
    assert md.splitlines()[0].replace(" ", "") == "|" + "|".join(c.replace(" ", "") for c in rows[0]) + "|"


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


def _screenshot_colours(shot: Path, window: tuple[int, int], min_colours: int, min_drawn: float) -> dict:
    """Pixel count per RGB colour of a screenshot, after checking it is a PNG of the ``window``, not blank:
    more than ``min_colours`` colours, more than ``min_drawn`` of the pixels not white."""
    from PIL import Image

    with Image.open(shot) as im:
        assert im.format == "PNG" and im.size == window
        colours = im.convert("RGB").getcolors(maxcolors=1 << 20)
    assert len(colours) > min_colours
    assert sum(n for n, c in colours if c != (255, 255, 255)) > min_drawn * window[0] * window[1]
    return {c: n for n, c in colours}


def _browse(page: Path, tmp: Path, screenshot: Path | None = None, window: tuple[int, int] = WINDOW) -> str:
    """The DOM of ``page`` after its scripts ran (headless chromium, no network, virtual time)."""
    cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", "--host-resolver-rules=MAP * ~NOTFOUND", f"--user-data-dir={tmp / 'profile'}",
           "--virtual-time-budget=5000", f"--window-size={window[0]},{window[1]}"]
    if screenshot is not None:
        cmd.append(f"--screenshot={screenshot}")
    cmd += ["--dump-dom", page.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


class _Dom(HTMLParser):
    """What the test reads of the dumped DOM: the comparison tables, the figures' curves and legend texts."""

    TABLES = ("comparison", "comparison-details")

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[tuple[str, dict]] = []
        self.tables: dict[str, list[list[tuple[str, str]]]] = {t: [] for t in self.TABLES}  # rows of (text, class)
        self.columns: dict[str, list[str]] = {t: [] for t in self.TABLES}  # the headers' data-col
        self.table_tags: set[str] = set()
        self.plot_divs = self.svgs = self.lines = 0
        self.dashes: list[str] = []  # stroke-dasharray of the drawn curves ("" for solid)
        self.legend: list[str] = []
        self.tags: list[str] = []

    @property
    def table(self) -> list[list[tuple[str, str]]]:
        return self.tables["comparison"]

    def _in(self, pred) -> bool:
        return any(pred(t, a) for t, a in self.stack)

    def _table(self) -> str | None:
        return next((a.get("id") for t, a in reversed(self.stack) if t == "table" and a.get("id") in self.TABLES),
                    None)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = (a.get("class") or "").split()
        self.tags.append(tag)
        table = self._table()
        if table:
            self.table_tags.add(tag)
            if tag == "tr":
                self.tables[table].append([])
            if tag == "th":
                self.columns[table].append(a.get("data-col"))
        self.plot_divs += tag == "div" and "plot" in cls
        self.svgs += tag == "svg" and self._in(lambda t, at: t == "div" and "plot" in at["class"])
        curve = self._in(lambda t, at: t == "g" and re.fullmatch(r"c\d+-curve-\d+", at.get("id") or ""))
        if tag == "path" and curve and not a.get("id") and re.search(r"\d", a.get("d") or ""):
            self.lines += 1
            m = re.search(r"stroke-dasharray:\s*([^;]+)", a.get("style") or "")
            self.dashes.append(m.group(1).strip() if m else "")
        if tag not in ("br", "meta", "img", "input", "hr", "link", "col", "wbr", "source", "area", "base", "embed"):
            self.stack.append((tag, {**a, "class": cls}))
        if table and tag in ("td", "th"):
            self.tables[table][-1].append(("", " ".join(cls)))

    def handle_endtag(self, tag):
        if tag == "wbr":
            return
        while self.stack:
            if self.stack.pop()[0] == tag:
                break

    def handle_data(self, data):
        if not self.stack:
            return
        table = self._table()
        if table and self._in(lambda t, at: t in ("td", "th")):
            text, cls = self.tables[table][-1][-1]
            self.tables[table][-1][-1] = (text + data, cls)
        if (data.strip() and self._in(lambda t, at: t == "text")
                and self._in(lambda t, at: t == "g" and re.fullmatch(r"c\d+-legend_1", at.get("id") or ""))):
            self.legend.append(data.strip())


def _cells(dom: _Dom) -> list[dict[str, str]]:
    """The comparison table's rows as ``table_parts`` has them: each row of the main table completed
    with the details table's columns (the same rows, in the same order)."""
    main, more = dom.tables["comparison"], dom.tables["comparison-details"]
    assert len(more) in (0, len(main))
    rows = []
    for k, row in enumerate(main[1:]):
        cells = dict(zip(dom.columns["comparison"], (c for c, _ in row)))
        if more:
            extra = dict(zip(dom.columns["comparison-details"], (c for c, _ in more[k + 1])))
            assert all(cells[c] == v for c, v in extra.items() if c in cells), (cells, extra)  # the keys agree
            cells.update(extra)
        rows.append(cells)
    return rows


def test_report_renders_in_headless_chromium(report, tmp_path):
    out, records, _ = report
    shot = tmp_path / "report.png"
    dom = _Dom()
    dom.feed(_browse(out / "report.html", tmp_path, shot))

    # the table's headers with their units; the table cell for cell as table.md formats it (the dagger
    # on limited cells), nothing but text inside (spans and break opportunities)
    rows, _, _ = table_parts(records)
    shown = [c for t in _Dom.TABLES for c, _ in (dom.tables[t] or [[]])[0]]
    assert len(shown) >= len(rows[0])
    for text in shown:
        unit = re.fullmatch(r".*\(([^()]*)\)", text)
        assert text in ("method", "scenario", "protocol") or text.startswith("P(") or (unit and unit[1] in UNITS), text
    cells = _cells(dom)
    assert [list(c) for c in cells] == [sorted(r, key=list(cells[0]).index) for r in rows]
    assert cells == rows
    assert set(dom.columns["comparison"]) | set(dom.columns["comparison-details"]) == set(rows[0])
    assert {"seeds", "torque RMS@12 (N m)", "s/trial"} <= set(dom.columns["comparison-details"])
    assert dom.table_tags <= {"thead", "tbody", "tr", "th", "td", "span", "wbr"}
    assert "i" not in dom.tags  # TRICKY's <i> stayed text
    heads = dict(zip(dom.columns["comparison"], (c for c, _ in dom.table[0])))
    heads.update(zip(dom.columns["comparison-details"], (c for c, _ in dom.tables["comparison-details"][0])))
    assert heads["RMS@12"] == "RMS@12 (mm)" and heads["s/trial"] == "wall time (s/trial)"
    tricky = next(r for r in dom.table[1:] if r[0][0] == TRICKY)
    rms12 = tricky[dom.columns["comparison"].index("RMS@12")]
    assert rms12[0].endswith(" †") and "limited" in rms12[1]
    iqm = next(r for r in records if r["method"] == "rlc@1kHz")["trials"]["12"]["iqm"]
    assert any(c.startswith(f"{1e3 * iqm:.3f} [") for c, _ in dom.table[1])  # an IQM cell in mm

    # the figures: one per scenario, an inline SVG each, a drawn curve per method (TWIN's dashed) and the
    # legend's texts (TRICKY's as text)
    assert dom.plot_divs == dom.svgs == 2
    assert dom.lines == 2 * 3, dom.lines  # per figure: 3 executed curves
    dashes = [d.replace(" ", "") for d in dom.dashes]
    assert dashes == 2 * ["", "", "6,12"], dom.dashes  # solid rlc@1kHz and TRICKY (another family), dashed TWIN
    assert dom.legend == 2 * ["rlc@1kHz", TRICKY, TRICKY + " (greedy, not executed)", TWIN]

    # the screenshot: a PNG of the window, not blank, with the traces' colours drawn, rlc@1kHz's too
    # (beneath TWIN's dashes)
    counts = _screenshot_colours(shot, WINDOW, min_colours=100, min_drawn=0.02)
    for hex_colour in COLOURS[:3]:
        c = tuple(int(hex_colour[i:i + 2], 16) for i in (1, 3, 5))
        assert counts.get(c, 0) > 30, hex_colour


#: The benchmark's methods (``dolc-bench``'s default set, in its order).
BENCH_METHODS = ("fb_only@1kHz", "fb_dob@1kHz", "rlc@1kHz", "rlc@100Hz", "rlc_filtered@1kHz", "ilc_d@1kHz",
                 "ilc_pd_q@1kHz", "ilc_norm_opt@1kHz", "ilc_gradient@1kHz", "ilc_constrained@1kHz",
                 "ilc_datadriven@1kHz", "oracle@1kHz", "ppo_residual@100Hz")


@pytest.fixture(scope="module")
def wide(tmp_path_factory):
    """The report of a wide run: the 13 benchmark methods x 2 tasks x 2 scenarios (one with identical seeds,
    "one realisation"; one with CIs), 4 seeds x 20 trials, wall times, a limited trial and a diverged seed."""
    rows = []
    for task in ("circle", "figure8"):
        for scenario in ("nominal", "nonrepeating+sensor_noise"):
            for k, m in enumerate(BENCH_METHODS):
                for seed in range(4):
                    for t in range(1, 21):
                        spread = 0.0 if scenario == "nominal" else 0.02 * seed
                        rms = (12e-3 + 1e-3 * k) * (0.5 + 0.04 * (k % 7)) ** t * (1 + spread)
                        rows.append({"method": m, "task": task, "scenario": scenario, "seed": seed, "trial": t,
                                     "cartesian_rms_m": rms, "executions": t,
                                     "ff_saturated_steps": int(m == "rlc@100Hz" and t > 15), "torque_saturated_steps": 0,
                                     "diverged": m == "ppo_residual@100Hz" and seed == 0 and t == 20,
                                     "torque_rms_nm_1": 52.4, "torque_rms_nm_2": 18.8,
                                     "wall_s_per_trial": 1.23e-3 * (k + 1)})
    out = tmp_path_factory.mktemp("wide")
    records, _, _ = write_report(per_trial_frame(rows), out, {"name": "wide"}, reference="rlc@1kHz", plots=False)
    return out, records


#: Measures the page once loaded, every <details> open, into <pre id="probe"> (JSON).
PROBE = """<script>window.addEventListener("load", function () { setTimeout(function () {
  document.querySelectorAll("details").forEach(function (d) { d.open = true; });
  var e = document.documentElement, r = {scrollWidth: e.scrollWidth, innerWidth: window.innerWidth, boxes: [], plots: []};
  document.querySelectorAll("div.scroll").forEach(function (b) {
    var t = b.querySelector("table");
    r.boxes.push({id: t.id, scrollWidth: b.scrollWidth, clientWidth: b.clientWidth,
                  right: t.getBoundingClientRect().right}); });
  document.querySelectorAll(".plot svg").forEach(function (p) { r.plots.push(p.getBoundingClientRect().right); });
  var pre = document.createElement("pre"); pre.id = "probe"; pre.textContent = JSON.stringify(r);
  document.body.appendChild(pre); }, 1000); });</script></body>"""


def test_large_legend_is_outside_the_axes(report, wide):
    """A legend of more than a few entries (the wide run's 13 methods) sits right of the
    plot area, in the figure; a small one (4 entries) inside it."""
    for out, entries, outside in ((report[0], 4, False), (wide[0], 13, True)):
        figures = _figures((out / "report.html").read_text(encoding="utf-8"))
        assert len(figures) == (2 if out == report[0] else 4)
        for svg in figures:
            legend = _legend(svg)
            assert len(_texts(legend)) == entries
            lx0, ly0, lx1, ly1 = _box(next(legend.iter(SVG + "path")))  # the legend's frame
            ax0, ay0, ax1, ay1 = _axes_box(svg)
            width = float(svg.get("viewBox").split()[2])
            if outside:
                assert ax1 < lx0 and lx1 <= width, (ax1, lx0, lx1, width)
            else:
                assert ax0 < lx0 < lx1 < ax1 and ay0 < ly0 < ly1 < ay1


def test_layout_fits_1400px(wide, tmp_path):
    """At 1400 x 900 px the page of a wide run does not scroll sideways, nor does any of its tables (the
    comparison's main and details tables fit the page) or figures, and the screenshot is not blank."""
    import html

    out, records = wide
    rows, _, _ = table_parts(records)
    assert len(rows) == 52 and len(rows[0]) == 16  # task column, P(beats), wall time: the widest table
    page = (out / "report.html").read_text(encoding="utf-8")
    (tmp_path / "probe.html").write_text(page.replace("</body>", PROBE), encoding="utf-8")
    shot = tmp_path / "layout.png"
    dump = _browse(tmp_path / "probe.html", tmp_path, shot, window=LAYOUT_WINDOW)
    probe = json.loads(html.unescape(re.search(r'<pre id="probe">(.*?)</pre>', dump, re.S).group(1)))
    assert probe["innerWidth"] == LAYOUT_WINDOW[0]
    assert probe["scrollWidth"] <= probe["innerWidth"], probe  # the page: no horizontal overflow
    for box in probe["boxes"]:  # the tables fit: their scroll boxes have nothing to scroll
        assert box["scrollWidth"] <= box["clientWidth"] and box["right"] <= probe["innerWidth"], box
    ids = [b["id"] for b in probe["boxes"]]
    assert ids[:2] == ["comparison", "comparison-details"], ids
    assert len(probe["plots"]) == 4 and max(probe["plots"]) <= probe["innerWidth"], probe["plots"]

    counts = _screenshot_colours(shot, LAYOUT_WINDOW, min_colours=50, min_drawn=0.05)
    assert counts.get((0xf3, 0xf3, 0xf3), 0) > 0.1 * 1200 * 40  # the header row of the main table, in view

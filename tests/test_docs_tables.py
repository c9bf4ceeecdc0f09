"""The README's result tables are what the committed code prints (bench/docs_tables.py, ``make docs-tables``)."""

import json

import pytest

from bench import docs_tables
from bench.docs_tables import BLOCKS, FIGURES, FILES, ROOT, comparable, main, read_block, render_quickstart, run_block


def test_every_result_table_of_the_readmes_is_a_regenerated_block():
    """Every comparison table (a header starting '| method') sits inside a <!-- table:NAME --> block of BLOCKS."""
    for rel in FILES:
        lines = (ROOT / rel).read_text().splitlines()
        inside = None
        for ln in lines:
            if ln.startswith("<!-- table:"):
                inside = ln[len("<!-- table:"):-len(" -->")]
                assert inside in BLOCKS, (rel, inside)
            elif ln == "<!-- /table -->":
                inside = None
            elif ln.startswith("| method"):
                assert inside is not None, f"{rel}: a result table outside a regenerated block: {ln[:60]}"


@pytest.mark.parametrize("name", [n for n, b in BLOCKS.items() if b.cheap])
def test_cheap_blocks_match_a_fresh_run(name, tmp_path):
    """A fresh run of the block's command prints, cell for cell (wall times aside), the README's table."""
    fresh = comparable(run_block(name, tmp_path))
    for rel in FILES:
        old = read_block((ROOT / rel).read_text(), name)
        if old is not None:
            assert comparable(old) == fresh, f"{rel} block {name} is stale: run make docs-tables TABLES={name}"


def test_every_figures_block_is_rendered_and_the_quick_start_has_one():
    """Every <!-- figures:NAME --> block names a renderer of FIGURES; README.md and docs/install.md show the
    quick start's timings that way (no hand-typed timing beside them)."""
    seen = set()
    for rel in FILES:
        for ln in (ROOT / rel).read_text().splitlines():
            if ln.startswith("<!-- figures:"):
                name = ln[len("<!-- figures:"):-len(" -->")]
                assert name in FIGURES, (rel, name)
                seen.add((rel, name))
    assert {("README.md", "quickstart"), ("docs/install.md", "quickstart")} <= seen


def test_figures_blocks_match_the_committed_measurements():
    """The figures blocks are what the records in docs/measurements/ render to (python -m bench.docs_tables --check)."""
    for name, render in FIGURES.items():
        fresh = render()
        for rel in FILES:
            old = read_block((ROOT / rel).read_text(), name, "figures")
            if old is not None:
                assert old == fresh, f"{rel} figures block {name} is stale: run make docs-tables TABLES={name}"


_CPU = {"model": "AMD EPYC", "llvm_name": "znver3", "target": "znver3", "features": ["avx", "avx2", "fma", "sse4.2"]}
QUIET = {"condition": "quiet", "commit": "0123456789abcdef0123456789abcdef01234567", "date": "2026-12-20T10:05:09+00:00",
         "cpu": _CPU, "cpus": 2, "load_average_start": [0.12, 0.3, 0.4], "work_tree_dirty": [], "busy": None,
         "steps": [{"step": "install", "command": "make install", "status": "ok", "exit_code": 0, "seconds": 184.4},
                   {"step": "bench", "command": "make bench", "status": "ok", "exit_code": 0, "seconds": 163.0},
                   {"step": "test", "command": "make test", "status": "ok", "exit_code": 0, "seconds": 471.6,
                    "pytest": {"passed": 1204, "deselected": 12, "tests": 1204}}]}
BUSY = {**QUIET, "condition": "busy", "commit": "fedcba9876543210fedcba9876543210fedcba98",
        "date": "2026-12-20T11:30:00+00:00", "load_average_start": [1.0249, 0.9, 0.5],
        "busy": {"command": 'python -c "while True: pass"', "pid": 123, "exit_status": -9},
        "steps": [{"step": "install", "command": "make install", "status": "ok", "exit_code": 0, "seconds": 57.0},
                  {"step": "bench", "command": "make bench", "status": "failed", "exit_code": 2, "seconds": None},
                  {"step": "test", "command": "make test", "status": "not run", "exit_code": None, "seconds": None}]}
#: What QUIET and BUSY render to, worked out by hand.
RENDERED = """\
| step | quiet | busy |
|---|---:|---:|
| `make install` (pip, then the kernels' one compile) | 184 s (3 min 4 s) | 57 s |
| `make bench` (kernels compiled) | 163 s (2 min 43 s) | failed (exit 2) |
| `make test` | 472 s (7 min 52 s), 1204 tests | not run |

- quiet: commit 0123456, 2026-12-20 10:05 UTC, AMD EPYC znver3 (avx, avx2, fma, sse4.2), 2 CPUs, load average 0.12 at \
the start
- busy: commit fedcba9, 2026-12-20 11:30 UTC, AMD EPYC znver3 (avx, avx2, fma, sse4.2), 2 CPUs, load average 1.02 at \
the start; beside `python -c "while True: pass"`""".split("\n")


def test_render_quickstart_from_hand_written_records(tmp_path):
    (tmp_path / "quickstart-quiet.json").write_text(json.dumps(QUIET))
    (tmp_path / "quickstart-busy.json").write_text(json.dumps(BUSY))
    assert render_quickstart(tmp_path) == RENDERED
    (tmp_path / "quickstart-busy.json").unlink()
    lines = render_quickstart(tmp_path)
    assert lines[2:5] == ["| `make install` (pip, then the kernels' one compile) | 184 s (3 min 4 s) | not measured |",
                          "| `make bench` (kernels compiled) | 163 s (2 min 43 s) | not measured |",
                          "| `make test` | 472 s (7 min 52 s), 1204 tests | not measured |"]
    assert lines[-1] == (f"- busy: not measured (`python -m bench.quickstart --busy` writes "
                         f"`{tmp_path / 'quickstart-busy.json'}`)")
    assert [docs_tables.duration(s) for s in (0.4, 59.4, 60, 119.5, 3600)] == [
        "0 s", "59 s", "60 s (1 min)", "120 s (2 min)", "3600 s (60 min)"]


def test_check_reports_a_stale_figures_block_and_a_run_mends_it(tmp_path, monkeypatch, capsys):
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "quickstart-quiet.json").write_text(json.dumps(QUIET))
    (tmp_path / "m" / "quickstart-busy.json").write_text(json.dumps(BUSY))
    stale = ["| step | quiet | busy |", "|---|---:|---:|", "| `make test` | 8 min | 8 min |"]
    text = "# Doc\n\nbefore\n\n<!-- figures:quickstart -->\n" + "\n".join(stale) + "\n<!-- /figures -->\n\nafter\n"
    (tmp_path / "README.md").write_text(text)
    monkeypatch.setattr(docs_tables, "ROOT", tmp_path)
    monkeypatch.setattr(docs_tables, "FILES", ("README.md",))
    monkeypatch.setattr(docs_tables, "MEASUREMENTS", tmp_path / "m")
    assert main(["--check", "quickstart"]) == 1
    assert "README.md figures:quickstart: DIFFERS" in capsys.readouterr().out
    assert (tmp_path / "README.md").read_text() == text  # --check writes nothing
    assert main(["quickstart"]) == 0
    assert (tmp_path / "README.md").read_text() == text.replace("\n".join(stale), "\n".join(RENDERED))
    assert main(["--check", "quickstart"]) == 0
    assert "README.md figures:quickstart: same" in capsys.readouterr().out.splitlines()[-1]
    (tmp_path / "m" / "quickstart-busy.json").unlink()  # a record removed: the block goes back to "not measured"
    assert main(["--check", "quickstart"]) == 1

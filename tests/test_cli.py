"""Every tool on the one front end (dolc_gym.cli): ``--help`` names the program, ``--version`` answers
``<prog> <version>``, both within 1 s and without numba, SciPy, torch or SB3; a bad flag is one line
``<prog>: error: ...`` with exit status 2, before any work (issue 23, item 7)."""

from __future__ import annotations

import subprocess
import sys
import time
from importlib.metadata import entry_points

import pytest

import dolc_gym

#: The heavy libraries a tool imports only for the work itself.
HEAVY = ("numba", "scipy", "torch", "stable_baselines3", "pandas", "matplotlib", "ray", "baselines")


def _console_scripts() -> dict[str, str]:
    scripts = {ep.name: ep.value for ep in entry_points(group="console_scripts")
               if ep.value.split(".")[0].split(":")[0] in ("bench", "train", "dolc_gym")}
    if not scripts:
        pytest.skip("dolc_gym is not installed (no console scripts)")
    return scripts


#: prog -> how to run it: the console scripts by their entry point, the ``python -m`` forms.
TOOLS = {**{name: f"from {v.split(':')[0]} import {v.split(':')[1]} as f; sys.exit(f())"
            for name, v in _console_scripts().items()},
         "python -m dolc_gym": "import runpy; runpy.run_module('dolc_gym', run_name='__main__')",
         "python -m train.search": "import runpy; runpy.run_module('train.search', run_name='__main__')",
         "dolc-bench (python -m bench)": "import runpy; runpy.run_module('bench', run_name='__main__')"}


def _run(code: str, prog: str, *args: str) -> tuple[subprocess.CompletedProcess, float]:
    """The tool with ``args`` in a fresh interpreter; the best wall time of three runs."""
    probe = (f"import sys; sys.argv = [{prog.split(' (')[0]!r}, *{list(args)!r}]\n"
             f"import atexit; atexit.register(lambda: print('HEAVY', sorted(m for m in {HEAVY!r} if m in sys.modules), "
             f"file=sys.stderr))\n{code}")
    best, proc = float("inf"), None
    for _ in range(3):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
        best = min(best, time.perf_counter() - t0)
        if best < 1.0:
            break
    assert proc is not None
    return proc, best


def test_every_console_script_is_listed():
    assert set(_console_scripts()) == {"dolc-bench", "dolc-reproduce", "dolc-atlas", "dolc-demo", "dolc-train",
                                       "dolc-evaluate"}


@pytest.mark.parametrize("prog", list(TOOLS))
def test_help_and_version_answer_within_a_second_without_heavy_imports(prog):
    name = prog.split(" (")[0]
    helped, t_help = _run(TOOLS[prog], prog, "--help")
    assert helped.returncode == 0, helped.stderr
    assert helped.stdout.startswith(f"usage: {name} "), helped.stdout[:200]
    assert "HEAVY []" in helped.stderr, helped.stderr
    versioned, t_version = _run(TOOLS[prog], prog, "--version")
    assert versioned.returncode == 0, versioned.stderr
    assert versioned.stdout.strip() == f"{name} {dolc_gym.__version__}"
    assert "HEAVY []" in versioned.stderr, versioned.stderr
    assert t_help < 1.0 and t_version < 1.0, (t_help, t_version)


@pytest.mark.parametrize("prog", list(TOOLS))
def test_a_bad_flag_is_one_line_with_status_2(prog):
    name = prog.split(" (")[0]
    proc, _ = _run(TOOLS[prog], prog, "--no-such-flag")
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("HEAVY ")]
    assert len(lines) == 1 and lines[0].startswith(f"{name}: error: "), proc.stderr
    assert "HEAVY []" in proc.stderr, proc.stderr


def test_a_bad_video_format_is_refused_before_any_simulation():
    proc, t = _run(TOOLS["dolc-demo"], "dolc-demo", "--video", "out.xyz")
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("HEAVY ")]
    assert len(lines) == 1 and "out.xyz" in lines[0] and ".mp4" in lines[0], proc.stderr
    assert "HEAVY []" in proc.stderr and t < 1.0, (proc.stderr, t)


# -- status lines: logging, shown by run (issue 23, item 8) ----------------------------------------------


def test_every_tool_goes_through_run(monkeypatch, capsys):
    """run() is the one place that shows the status lines: every console script and ``python -m`` form passes there."""
    import runpy
    from contextlib import contextmanager

    from dolc_gym import cli

    seen: list[str] = []

    @contextmanager
    def recorder(prog):
        seen.append(prog)
        yield None

    monkeypatch.setattr(cli, "_tool_logging", recorder)
    for name, value in _console_scripts().items():
        module, attr = value.split(":")
        with pytest.raises(SystemExit):
            getattr(__import__(module, fromlist=[attr]), attr)(["--version"])
        assert seen[-1] == name
    for module, prog in (("dolc_gym", "python -m dolc_gym"), ("train.search", "python -m train.search"),
                         ("bench", "dolc-bench"), ("bench.atlas", "dolc-atlas")):
        monkeypatch.setattr(sys, "argv", [prog, "--version"])
        with pytest.raises(SystemExit):
            runpy.run_module(module, run_name="__main__")
        assert seen[-1] == prog
    capsys.readouterr()


def _say(quiet: bool = False):
    """A tool's body: parses ``--quiet``, then says a line from each of the project's hierarchies."""
    import logging

    from dolc_gym.cli import make_parser

    def body(argv):
        ap = make_parser("dolc-x", "Do x.")
        ap.add_argument("--quiet", action="store_true")
        ap.parse_args(argv)
        logging.getLogger("bench.x").info("%d of %d units to run", 1, 2)
        logging.getLogger("train.y").debug("not shown")
        logging.getLogger("dolc_gym.sim").info("compiling the k kernel ...")
        logging.getLogger("bench.x").warning("re-running 1 invalid unit(s):\n  a.json: bad")
        logging.getLogger("numba.z").warning("another library's")  # not the tool's to show
        return 3

    return body, ["--quiet"] if quiet else []


def test_run_shows_the_status_lines_as_prog_colon_message(capsys):
    import logging

    from dolc_gym.cli import run

    before = {n: (logging.getLogger(n).level, list(logging.getLogger(n).handlers)) for n in ("dolc_gym", "bench", "train")}
    body, argv = _say()
    assert run("dolc-x", body, argv) == 3
    assert capsys.readouterr().err == ("dolc-x: 1 of 2 units to run\ndolc_gym: compiling the k kernel ...\n"
                                       "dolc-x: re-running 1 invalid unit(s):\n  a.json: bad\n")
    # nothing left behind: the loggers as they were
    assert {n: (logging.getLogger(n).level, list(logging.getLogger(n).handlers)) for n in before} == before
    logging.getLogger("bench.x").warning("after the tool")
    assert "dolc-x" not in capsys.readouterr().err


def test_quiet_leaves_the_warnings_only(capsys):
    from dolc_gym.cli import run

    body, argv = _say(quiet=True)
    assert run("dolc-x", body, argv) == 3
    assert capsys.readouterr().err == "dolc-x: re-running 1 invalid unit(s):\n  a.json: bad\n"


def test_a_tool_run_by_a_tool_speaks_as_itself_then_the_outer_one_again(capsys):
    import logging

    from dolc_gym.cli import run

    def inner(argv):
        logging.getLogger("bench.i").info("inner")

    def outer(argv):
        logging.getLogger("bench.o").info("before")
        run("dolc-inner", inner)
        logging.getLogger("bench.o").info("after")

    assert run("dolc-outer", outer) == 0
    assert capsys.readouterr().err == "dolc-outer: before\ndolc-inner: inner\ndolc-outer: after\n"


def test_the_usage_error_line_is_unchanged_by_the_logging(capsys):
    import logging

    from dolc_gym.cli import UsageError, run

    def body(argv):
        logging.getLogger("bench.x").info("starting")
        raise UsageError("--workers must be >= 1")

    assert run("dolc-x", body) == 2
    assert capsys.readouterr().err == "dolc-x: starting\ndolc-x: error: --workers must be >= 1\n"


def test_the_status_lines_come_from_their_modules_loggers(tmp_path, caplog, capsys):
    """caplog sees each module's records under its own name: bench.cli, bench._cli (progress), bench.atlas.cli,
    dolc_gym.warmup."""
    import logging
    import math

    from bench.atlas.cli import _announce
    from bench.cli import main
    from dolc_gym.warmup import compile_kernels

    caplog.set_level(logging.INFO)
    assert main(["--methods", "fb_dob", "--scenarios", "nominal", "--seeds", "1", "--trials", "1", "--frame-skip", "10",
                 "--no-plots", "--workers", "1", "--results-dir", str(tmp_path)]) == 0
    _announce({"slices": [{"arms": [0, 1], "env": {"sim_dt": 1e-3}}], "trials": 2, "configs": [0, 1], "workers": 1,
               "backend": "process"}, math.nan)
    compile_kernels(threaded=False, processes=1)
    names = {(r.name, r.getMessage().split(" ")[0]) for r in caplog.records}
    assert {("bench.cli", "1"), ("bench._cli", "[1/1"), ("bench.cli", "writing"), ("bench.atlas.cli", "2"),
            ("dolc_gym.warmup", "compiling"), ("dolc_gym.warmup", "simulation")} <= names, names
    assert all(r.levelno == logging.INFO for r in caplog.records if r.name.split(".")[0] in ("bench", "dolc_gym"))
    err = capsys.readouterr().err  # the tool's own stderr, while it ran
    assert "dolc-bench: 1 of 1 units to run" in err and "dolc-atlas" not in err and "simulation kernels" not in err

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

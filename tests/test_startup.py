"""Start-up phases say what they do (issue 23, item 1): a kernel's first call that takes longer than
``ANNOUNCE_AFTER_S`` (numba compiling it) is announced while it runs, and its end: INFO records of
the ``dolc_gym.sim`` logger (issue 23, item 8), on stderr by default, in a tool (``dolc_gym: ...``)
as in a user's own script, and not under a tool's ``--quiet``."""

from __future__ import annotations

import logging
import subprocess
import sys
import time
import types

import pytest

from dolc_gym import sim

COMPILING = "compiling the fake_kernel kernel (its first use on this machine; numba caches it for later runs) ..."


class _K:
    def __init__(self, seconds: float, compiled: bool) -> None:
        self.signatures = ["sig"] if compiled else []
        self.py_func = types.SimpleNamespace(__name__="fake_kernel")
        self.seconds, self.calls = seconds, 0

    def __call__(self, *args) -> None:
        self.calls += 1
        time.sleep(self.seconds)


def test_a_slow_first_call_is_announced_while_it_runs(monkeypatch, caplog):
    monkeypatch.setattr(sim, "ANNOUNCE_AFTER_S", 0.05)
    caplog.set_level(logging.INFO, logger="dolc_gym")
    k = _K(0.4, compiled=False)
    sim._call_kernel(k, (), None)
    assert k.calls == 1
    assert [(r.name, r.levelno, r.getMessage()) for r in caplog.records] == [
        ("dolc_gym.sim", logging.INFO, COMPILING), ("dolc_gym.sim", logging.INFO, "fake_kernel kernel ready in 0 s")]
    assert caplog.records[1].created - caplog.records[0].created > 0.25  # said while it ran, not after


def test_a_quick_or_a_later_call_says_nothing(monkeypatch, capsys, caplog):
    monkeypatch.setattr(sim, "ANNOUNCE_AFTER_S", 0.3)
    caplog.set_level(logging.DEBUG)
    sim._call_kernel(_K(0.0, compiled=False), (), None)  # loaded from the cache: quick
    sim._call_kernel(_K(0.5, compiled=True), (), None)  # compiled already in this process
    time.sleep(0.4)  # (a timer left running would say it now)
    assert capsys.readouterr().err == "" and not [r for r in caplog.records if r.name.startswith("dolc_gym")]


_SCRIPT = """
import logging, sys, time, types
{before}
from dolc_gym import sim

class K:
    signatures = []
    py_func = types.SimpleNamespace(__name__="fake_kernel")
    def __call__(self, *args):
        time.sleep(0.3)

sim.ANNOUNCE_AFTER_S = 0.05
sim._call_kernel(K(), (), None)
{after}
"""


@pytest.mark.parametrize("before, after, expected", [
    ("", "", [f"dolc_gym: {COMPILING}", "dolc_gym: fake_kernel kernel ready in 0 s"]),
    # an application that configures logging decides: here warnings only
    ("logging.basicConfig(level=logging.WARNING)", "", []),
    # ... also when it does so after a first announcement: the next one once, in its format, not twice
    ("", "logging.basicConfig(level=logging.INFO, format='%(name)s %(message)s'); sim._call_kernel(K(), (), None)",
     [f"dolc_gym: {COMPILING}", "dolc_gym: fake_kernel kernel ready in 0 s", f"dolc_gym.sim {COMPILING}",
      "dolc_gym.sim fake_kernel kernel ready in 0 s"]),
], ids=["no-logging-configured", "application-warnings-only", "application-configures-later"])
def test_a_users_own_script_sees_the_compile_by_default(before, after, expected):
    """A fresh interpreter using the library without a tool (as a script calling ``gym.make`` does)."""
    proc = subprocess.run([sys.executable, "-c", _SCRIPT.format(before=before, after=after)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == expected, proc.stderr


_BENCH = ("import sys; sys.argv = ['dolc-bench', *{args!r}]\n"
          "import dolc_gym.sim as s; s.ANNOUNCE_AFTER_S = 0.0  # every kernel's first call (a cache load) announced\n"
          "from bench.cli import main; sys.exit(main())")


@pytest.mark.parametrize("quiet", [False, True], ids=["default", "quiet"])
def test_dolc_bench_announces_the_compile_unless_quiet(tmp_path, quiet):
    """A fresh ``dolc-bench`` (its entry point, one unit on one worker): the kernel lines and the run's
    own status lines on stderr, none of them with ``--quiet``; the table on stdout either way."""
    args = ["--methods", "fb_dob", "--scenarios", "nominal", "--seeds", "1", "--trials", "1", "--frame-skip", "10",
            "--no-plots", "--workers", "1", "--results-dir", str(tmp_path), *(["--quiet"] if quiet else [])]
    proc = subprocess.run([sys.executable, "-c", _BENCH.format(args=args)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "units run in" in proc.stdout
    err = proc.stderr.splitlines()
    if quiet:
        assert err == [], proc.stderr
        return
    kernel = [ln for ln in err if " kernel" in ln]
    assert kernel and kernel[0].startswith("dolc_gym: compiling the ") and kernel[0].endswith(
        "kernel (its first use on this machine; numba caches it for later runs) ..."), proc.stderr
    assert any(ln.startswith("dolc_gym: ") and " kernel ready in " in ln for ln in kernel), proc.stderr
    assert err[0].startswith("dolc-bench: 1 of 1 units to run (1 methods x 1 scenario x 1 seed;"), proc.stderr
    assert any(ln.startswith("dolc-bench: [1/1 units, ") and "] fb_dob@100Hz / nominal / seed 0: done in " in ln
               for ln in err), proc.stderr
    assert err[-1] == "dolc-bench: writing the report (tables) ...", proc.stderr
    assert all(ln.startswith(("dolc-bench: ", "dolc_gym: ")) for ln in err), proc.stderr

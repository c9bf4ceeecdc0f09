"""Start-up phases say what they do (issue 23, item 1): a kernel's first call that takes longer than
``ANNOUNCE_AFTER_S`` (numba compiling it) is announced on stderr while it runs, and its end."""

from __future__ import annotations

import time
import types

from dolc_gym import sim


class _K:
    def __init__(self, seconds: float, compiled: bool) -> None:
        self.signatures = ["sig"] if compiled else []
        self.py_func = types.SimpleNamespace(__name__="fake_kernel")
        self.seconds, self.calls = seconds, 0

    def __call__(self, *args) -> None:
        self.calls += 1
        time.sleep(self.seconds)


def test_a_slow_first_call_is_announced_while_it_runs(monkeypatch, capsys):
    monkeypatch.setattr(sim, "ANNOUNCE_AFTER_S", 0.05)
    k = _K(0.4, compiled=False)
    sim._call_kernel(k, (), None)
    err = capsys.readouterr().err.splitlines()
    assert k.calls == 1
    assert err[0].startswith("dolc_gym: compiling the fake_kernel kernel") and "caches it" in err[0]
    assert err[1] == "dolc_gym: fake_kernel kernel ready in 0 s"


def test_a_quick_or_a_later_call_says_nothing(monkeypatch, capsys):
    monkeypatch.setattr(sim, "ANNOUNCE_AFTER_S", 0.3)
    sim._call_kernel(_K(0.0, compiled=False), (), None)  # loaded from the cache: quick
    sim._call_kernel(_K(0.5, compiled=True), (), None)  # compiled already in this process
    time.sleep(0.4)  # (a timer left running would print now)
    assert capsys.readouterr().err == ""

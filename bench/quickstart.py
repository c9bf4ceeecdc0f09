"""Time the README's quick start from a fresh clone of the committed code: ``make install``, ``make bench``,
``make test`` (``make quickstart``).

Usage::

    python -m bench.quickstart                  # quiet: docs/measurements/quickstart-quiet.json
    python -m bench.quickstart --busy           # beside `python -c "while True: pass"`: quickstart-busy.json
    python -m bench.quickstart --steps install,test

The figures must be of committed code, so the tool refuses a work tree with uncommitted changes to tracked
files (``--allow-dirty`` measures HEAD anyway and records the changed files). It clones HEAD into a new
temporary folder (``git clone -q``), runs the steps there in order (``make`` with the caller's environment
less ``PYTHONPATH``, ``NUMBA_CACHE_DIR``, ``VIRTUAL_ENV`` and a parent make's flags, so nothing of this
checkout leaks in), times each one (wall seconds, ``time.perf_counter``) and writes one JSON record per
condition (:func:`measure`'s fields) to ``docs/measurements/quickstart-<quiet|busy>.json``, through
:func:`dolc_gym.io.write_json_atomic`. ``python -m bench.docs_tables`` renders the ``<!-- figures:quickstart
-->`` blocks of README.md and docs/install.md from those files.

A failed step is recorded with its exit code and no seconds, and stops the later steps (recorded as not
run); the tool then exits 1. ``--busy`` starts one busy process before the first step and always kills it at
the end (also on an error or Ctrl-C). The clone, which the tool created, is always deleted at the end. An
interrupted run writes nothing.
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

__all__ = ["STEPS", "BUSY_CODE", "Refused", "parse_pytest_summary", "measure", "main"]

ROOT = Path(__file__).resolve().parent.parent
#: Where the records go (committed; ``bench.docs_tables`` reads them).
MEASUREMENTS = ROOT / "docs" / "measurements"
#: The quick start's make targets, in the order they run.
STEPS = ("install", "bench", "test")
#: The busy process of ``--busy`` (one core's worth of pure-Python spinning).
BUSY_CODE = "while True: pass"
#: Variables not passed on to the steps: they would point the clone at this checkout's code, caches or make.
_DROPPED_ENV = ("PYTHONPATH", "NUMBA_CACHE_DIR", "VIRTUAL_ENV", "MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES")
#: A pytest summary line: ``1204 passed, 12 deselected, 3 warnings in 471.12s (0:07:51)`` (``=`` rulers allowed).
_SUMMARY = re.compile(r"^=*\s*(?P<counts>\d+ \w+(?:, \d+ \w+)*) in [0-9.]+s(?: \([0-9:.]+\))?\s*=*$")
#: Outcomes that are tests run (``deselected``, ``warnings`` and ``errors`` are not).
_RUN = ("passed", "failed", "skipped", "xfailed", "xpassed")


class Refused(Exception):
    """The measurement was not started (a dirty work tree) or not trusted (HEAD moved): nothing is written."""


def parse_pytest_summary(lines: list[str]) -> dict[str, int] | None:
    """The counts of the last pytest summary line among ``lines`` (``{"passed": 3, ..., "tests": 3}``; ``tests``
    is the number run: passed, failed, skipped, xfailed and xpassed); ``None`` if no line is one."""
    for line in reversed(lines):
        m = _SUMMARY.match(line.strip())
        if m:
            counts: dict[str, int] = {}
            for part in m.group("counts").split(", "):
                n, word = part.split(" ")
                word = {"error": "errors", "warning": "warnings"}.get(word, word)
                counts[word] = counts.get(word, 0) + int(n)
            counts["tests"] = sum(counts.get(k, 0) for k in _RUN)
            return counts
    return None


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, check=True).stdout


def changed_files(repo: Path) -> list[str]:
    """Tracked files of ``repo`` with uncommitted changes (``git status --porcelain --untracked-files=no``)."""
    return [ln[3:] for ln in _git(repo, "status", "--porcelain", "--untracked-files=no").splitlines() if ln.strip()]


def _child_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in _DROPPED_ENV}


def _stop(proc: subprocess.Popen, group: bool) -> None:
    """End ``proc`` (a process this tool started; with ``group``, its own process group) and reap it."""
    if proc.poll() is not None:
        return
    try:
        if group:
            os.killpg(proc.pid, signal.SIGTERM)
        else:
            proc.kill()
        proc.wait(timeout=10)
    except ProcessLookupError:
        pass
    except subprocess.TimeoutExpired:
        if group:
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.kill()
    proc.wait()


def run_step(step: str, clone: Path, env: dict[str, str]) -> tuple[int, float, list[str]]:
    """Run ``make <step>`` in ``clone``, echoing its output; return (exit code, wall seconds, last lines).

    The step runs in a process group of its own, ended with everything in it if this function is left early
    (an interrupt): a step never outlives the tool."""
    tail: collections.deque[str] = collections.deque(maxlen=40)
    t0 = time.perf_counter()
    proc = subprocess.Popen(["make", step], cwd=clone, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, errors="replace", bufsize=1, start_new_session=True)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            sys.stdout.write(line)
            sys.stdout.flush()
            tail.append(line.rstrip("\n"))
        code = proc.wait()
        seconds = time.perf_counter() - t0
    finally:
        _stop(proc, group=True)
    return code, seconds, list(tail)


def measure(repo: Path, steps: tuple[str, ...] = STEPS, busy: bool = False, allow_dirty: bool = False
            ) -> dict[str, Any]:
    """Clone ``repo``'s HEAD, run and time ``steps`` there, return the record (what :func:`main` writes).

    Fields: ``condition`` (quiet/busy), ``commit`` (full hash), ``date`` (UTC ISO, the start) and ``finished``,
    ``cpu`` (:func:`dolc_gym.results.provenance.cpu`: model, LLVM name, compile target, vector features),
    ``cpus`` (usable), ``load_average_start`` (1, 5, 15 min, before the clone and the busy process),
    ``platform``, ``python3`` (the interpreter ``make`` creates ``.venv`` with, and its version), ``work_tree_dirty`` (changed
    tracked files of ``repo``: empty unless ``allow_dirty``), ``busy`` (``None``, or its command, pid and exit
    status once killed) and ``steps``: per step ``step``, ``command``, ``status`` (ok / failed / not run),
    ``exit_code``, ``seconds`` (``None`` unless ok), for ``test`` the pytest counts (``tests``: how many ran)
    and, for a failed step, its last output line. Raises :class:`Refused` on a dirty work tree."""
    from dolc_gym.results.provenance import cpu, usable_cpus

    repo = Path(repo).resolve()
    dirty = changed_files(repo)
    if dirty and not allow_dirty:
        raise Refused(f"quickstart: {repo} has uncommitted changes to tracked files ({', '.join(dirty[:8])}"
                         f"{', ...' if len(dirty) > 8 else ''}); the figures must be of committed code and the clone "
                         "would measure HEAD without them: commit them, or pass --allow-dirty to measure HEAD anyway "
                         "(the changed files are then recorded)")
    commit = _git(repo, "rev-parse", "HEAD").strip()
    env = _child_env()
    python3 = shutil.which("python3", path=env.get("PATH"))
    if python3 is not None:
        try:
            version = subprocess.run([python3, "-c", "import platform; print(platform.python_version())"], env=env,
                                     capture_output=True, text=True, timeout=60).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            version = ""
        python3 = f"{python3} ({version or 'version unknown'})"
    record: dict[str, Any] = {
        "tool": "bench.quickstart", "condition": "busy" if busy else "quiet", "commit": commit,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "finished": None,
        "cpu": cpu(), "cpus": usable_cpus(), "load_average_start": [round(x, 2) for x in os.getloadavg()],
        "platform": platform.platform(), "python3": python3, "work_tree_dirty": dirty, "busy": None, "steps": []}
    tmp = Path(tempfile.mkdtemp(prefix="dolc-quickstart-"))
    spinner: subprocess.Popen | None = None
    try:
        clone = tmp / "clone"
        subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
        cloned = _git(clone, "rev-parse", "HEAD").strip()
        if cloned != commit:  # (HEAD moved between the two reads)
            raise Refused(f"quickstart: the clone is at {cloned}, {repo}'s HEAD was {commit}; run again")
        if busy:
            spinner = subprocess.Popen([sys.executable, "-c", BUSY_CODE], stdin=subprocess.DEVNULL,
                                       start_new_session=True)  # (a Ctrl-C reaches the tool, which kills it)
            record["busy"] = {"command": f'python -c "{BUSY_CODE}"', "pid": spinner.pid, "exit_status": None}
        failed: str | None = None
        for step in steps:
            entry: dict[str, Any] = {"step": step, "command": f"make {step}", "status": "not run", "exit_code": None,
                                     "seconds": None}
            if failed is None:
                print(f"== quickstart ({record['condition']}, {commit[:7]}): make {step} in {clone}", flush=True)
                code, seconds, tail = run_step(step, clone, env)
                entry["exit_code"] = code
                if code == 0:
                    entry.update(status="ok", seconds=round(seconds, 2))
                    if step == "test":
                        entry["pytest"] = parse_pytest_summary(tail)
                else:
                    entry.update(status="failed", last_line=tail[-1] if tail else None)
                    failed = step
                print(f"== quickstart: make {step}: {entry['status']} (exit {code}, {seconds:.1f} s)", flush=True)
            else:
                entry["why"] = f"make {failed} failed"
            record["steps"].append(entry)
    finally:
        if spinner is not None:
            _stop(spinner, group=False)
            record["busy"]["exit_status"] = spinner.returncode
        shutil.rmtree(tmp, ignore_errors=True)
    record["finished"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    return record


def _steps(text: str) -> tuple[str, ...]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in STEPS]
    if unknown or not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"a comma-separated subset of {','.join(STEPS)} (got {text!r})")
    chosen = tuple(s for s in STEPS if s in names)
    if chosen[0] != "install":
        raise argparse.ArgumentTypeError("in a fresh clone make bench and make test would include make install: "
                                         "add install to --steps")
    return chosen


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point (module docstring); returns the exit status (1: a step failed, 2: refused, 130: interrupted)."""
    from dolc_gym.io import write_json_atomic

    ap = argparse.ArgumentParser(prog="python -m bench.quickstart", description=__doc__.split("\n\n")[0])
    ap.add_argument("--busy", action="store_true", help=f'run beside one `python -c "{BUSY_CODE}"` (killed at the end)')
    ap.add_argument("--steps", type=_steps, default=STEPS, help="comma-separated, run in the order "
                    f"{','.join(STEPS)} (default: all; install is required)")
    ap.add_argument("--repo", default=str(ROOT), help="the checkout whose HEAD is cloned (default: this one)")
    ap.add_argument("--out", default=None, help=f"folder of the JSON records (default: {MEASUREMENTS})")
    ap.add_argument("--allow-dirty", action="store_true",
                    help="measure HEAD although the work tree has uncommitted changes (recorded)")
    args = ap.parse_args(argv)
    try:
        record = measure(Path(args.repo), args.steps, busy=args.busy, allow_dirty=args.allow_dirty)
    except Refused as exc:
        print(exc, file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("quickstart: interrupted; nothing written", file=sys.stderr)
        return 130
    out = Path(args.out) if args.out is not None else MEASUREMENTS
    out.mkdir(parents=True, exist_ok=True)
    path = write_json_atomic(out / f"quickstart-{record['condition']}.json", record)
    for s in record["steps"]:
        print(f"{s['command']}: {s['status']}" + (f", {s['seconds']} s" if s["seconds"] is not None else ""))
    print(f"wrote {path}; `python -m bench.docs_tables quickstart` renders it into README.md and docs/install.md")
    return 0 if all(s["status"] == "ok" for s in record["steps"]) else 1


if __name__ == "__main__":
    sys.exit(main())

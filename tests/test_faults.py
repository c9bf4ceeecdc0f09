"""dolc-bench under faults, end to end: killed and interrupted runs, killed workers, corrupt or foreign
unit files, code changes, concurrent runs, foreign folders, failing units, unsafe pretrained runs.

Signals go to real processes (``python -m bench`` in a subprocess); the rest runs
:func:`bench.cli.main` in this process. To know *when* a worker is inside a unit (and which one),
some tests put a ``sitecustomize.py`` on the ``PYTHONPATH`` of the run: in the spawned worker
processes (and, if asked, in the main process) it wraps :func:`bench.methods.run_unit` to

* write ``started.<pid>.<label>`` into ``$DOLC_TEST_HOOK`` as a unit starts,
* SIGKILL its own process for the labels in ``$DOLC_TEST_DIE`` (a worker that always dies),
* sleep 120 s at the first attempt of the label in ``$DOLC_TEST_HOLD_ONCE`` (to be killed there),
* sleep ``S`` s at every attempt of the labels in ``$DOLC_TEST_HOLD`` (``label:S,...``).

Everything else is the real command: real units, real pools, real signals.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import bench.cli
from bench.cli import main
from bench.units import MARKER, FolderLock, unit_record

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--methods", "fb_dob,rlc", "--scenarios", "nominal", "--seeds", "2", "--trials", "2", "--frame-skip", "10",
        "--quiet", "--no-plots"]
#: Two real units of a few seconds each (frame_skip 1: the agent acts at every millisecond).
LONG = ["--methods", "fb_dob,rlc", "--scenarios", "nominal", "--seeds", "2", "--trials", "150", "--frame-skip", "1",
        "--quiet", "--no-plots"]
UNITS = ("fb_dob_at_100Hz__nominal__seed0.json", "fb_dob_at_100Hz__nominal__seed1.json",
         "rlc_at_100Hz__nominal__seed0.json", "rlc_at_100Hz__nominal__seed1.json")

HOOK = r'''
import os, sys, time
if os.environ.get("DOLC_TEST_HOOK") and ("--multiprocessing-fork" in sys.argv
                                         or (os.environ.get("DOLC_TEST_HOOK_MAIN") and sys.argv[:1] == ["-m"])):
    import bench.methods as _methods

    _run_unit = _methods.run_unit

    def run_unit(run, scenario, seeds, *args, **kwargs):
        d = os.environ["DOLC_TEST_HOOK"]
        with open(os.path.join(d, f".started.{os.getpid()}.{run.label}"), "w"):
            pass
        os.replace(os.path.join(d, f".started.{os.getpid()}.{run.label}"),
                   os.path.join(d, f"started.{os.getpid()}.{run.label}"))
        if run.label in os.environ.get("DOLC_TEST_DIE", "").split(","):
            os.kill(os.getpid(), 9)
        once = os.path.join(d, "held." + run.label)
        if run.label == os.environ.get("DOLC_TEST_HOLD_ONCE") and not os.path.exists(once):
            open(once, "w").close()
            time.sleep(120)
        for spec in filter(None, os.environ.get("DOLC_TEST_HOLD", "").split(",")):
            label, seconds = spec.rsplit(":", 1)
            if label == run.label:
                time.sleep(float(seconds))
        return _run_unit(run, scenario, seeds, *args, **kwargs)

    _methods.run_unit = run_unit
'''


# -- helpers ----------------------------------------------------------------------------------------
def _procs() -> dict[int, tuple[str, int, str]]:
    """``{pid: (state, ppid, command line)}`` of every process (from /proc)."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        out[int(d)] = (fields[0], int(fields[1]), cmd)
    return out


def children(pid: int) -> dict[int, str]:
    """Live child processes of ``pid``: ``{pid: command line}``."""
    return {p: cmd for p, (state, ppid, cmd) in _procs().items() if ppid == pid and state != "Z"}


def still_alive(pids, timeout: float = 10.0) -> list[int]:
    """The processes of ``pids`` still alive (not gone, not zombies) after up to ``timeout`` s."""
    t0 = time.monotonic()
    while True:
        table = _procs()
        alive = [p for p in pids if p in table and table[p][0] != "Z"]
        if not alive or time.monotonic() - t0 > timeout:
            return alive
        time.sleep(0.05)


def wait_for(cond, timeout: float = 90.0, what: str = "condition", proc=None, err: Path | None = None):
    """Poll ``cond()`` until it returns something truthy; fail after ``timeout`` s or if ``proc`` ends (showing
    the end of its stderr file ``err``)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        got = cond()
        if got:
            return got
        if proc is not None and proc.poll() is not None:
            tail = err.read_text()[-3000:] if err is not None and err.exists() else ""
            pytest.fail(f"the run ended (status {proc.returncode}) before {what}; its stderr ends:\n{tail}")
        time.sleep(0.02)
    pytest.fail(f"timed out waiting for {what}")


def started(hook: Path, label: str = "") -> list[tuple[int, str]]:
    """``(pid, label)`` of every unit the hooked workers started (of ``label`` only, if given)."""
    out = []
    for f in hook.glob("started.*"):
        _, pid, lab = f.name.split(".", 2)
        if not label or lab == label:
            out.append((int(pid), lab))
    return out


@pytest.fixture
def hook(tmp_path):
    """A folder with the worker hook's ``sitecustomize.py``; ``hook.env(**vars)`` is the environment of a run."""
    d = tmp_path / "hook"
    d.mkdir()
    (d / "sitecustomize.py").write_text(HOOK)

    class Hook:
        path = d

        @staticmethod
        def env(**extra):
            pp = os.pathsep.join([str(d), str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
            return {**os.environ, "PYTHONPATH": pp, "DOLC_TEST_HOOK": str(d), **extra}

    return Hook


def _default_sigint():
    """In the child before exec: SIGINT at its default (a shell may start the tests with it ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def spawn_bench(args, out_dir: Path, name: str, env: dict | None = None,
                new_session: bool = False) -> tuple[subprocess.Popen, Path]:
    """Start ``python -m bench`` in a subprocess (leading its own process group if ``new_session``); its
    stderr goes to ``<out_dir>/<name>.stderr``."""
    err = out_dir / f"{name}.stderr"
    env = env or {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "bench", *args, "--results-dir", str(out_dir), "--name", name],
                                cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=fh,
                                preexec_fn=_default_sigint, start_new_session=new_session)
    _SPAWNED.append(proc)
    return proc, err


_SPAWNED: list[subprocess.Popen] = []


@pytest.fixture(autouse=True)
def _no_run_outlives_its_test():
    """A failed test must not leave its run behind: SIGKILL it (its workers follow it)."""
    yield
    while _SPAWNED:
        proc = _SPAWNED.pop()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def run(tmp_path, name, *extra, base=TINY, workers=1):
    """:func:`bench.cli.main` in this process; returns its exit status."""
    return main([*base, "--workers", str(workers), *extra, "--results-dir", str(tmp_path), "--name", name])


@pytest.fixture(scope="module", autouse=True)
def steady_versions():
    """Others edit the working tree and install packages while the tests run: pin the code hash and the
    provenance the CLI records in this process, so that a resume within these tests is not refused because
    a source file or a library changed meanwhile."""
    import copy

    h, prov = bench.cli.code_hash(), bench.cli.provenance()
    mp = pytest.MonkeyPatch()
    mp.setattr(bench.cli, "code_hash", lambda: h)
    mp.setattr(bench.cli, "provenance", lambda: copy.deepcopy(prov))
    yield h
    mp.undo()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted TINY run (one worker): the folder every recovered run must reproduce."""
    d = tmp_path_factory.mktemp("ref")
    assert run(d, "ref") == 0
    return d / "ref"


# -- (a) SIGKILL of the main process ------------------------------------------------------------------
def test_sigkill_of_the_main_process_leaves_no_worker_alive(tmp_path, hook):
    """SIGKILL of the main process while both workers compute a unit: the workers (and multiprocessing's
    resource tracker) end by themselves within seconds (PR_SET_PDEATHSIG / watchdog), and the folder lock is
    released (a later run can take it)."""
    proc, err = spawn_bench([*LONG, "--workers", "2"], tmp_path, "killed", env=hook.env())
    wait_for(lambda: len(started(hook.path)) >= 2, what="both workers inside a unit", proc=proc, err=err)
    kids = children(proc.pid)
    workers = {p for p, _ in started(hook.path)}
    assert workers <= set(kids), (workers, kids)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    assert still_alive(kids) == [], f"left alive after the main process was killed: {kids}"
    FolderLock(tmp_path / "killed").acquire().release()


# -- (b) SIGKILL of a worker ------------------------------------------------------------------------
def test_sigkill_of_a_worker_retries_its_unit_and_the_run_finishes(tmp_path, hook, reference):
    """A worker SIGKILLed in the middle of a unit: the run retries the unit, finishes with status 0 and
    writes the whole table; the results equal an uninterrupted run's."""
    proc, err = spawn_bench([*TINY, "--workers", "2"], tmp_path, "wk", env=hook.env(DOLC_TEST_HOLD_ONCE="rlc@100Hz"))
    victim = wait_for(lambda: started(hook.path, "rlc@100Hz"), what="the rlc unit to start", proc=proc, err=err)[0][0]
    wait_for(lambda: (hook.path / "held.rlc@100Hz").exists(), what="the rlc unit to hold", proc=proc, err=err)
    os.kill(victim, signal.SIGKILL)
    assert proc.wait(timeout=90) == 0, err.read_text()
    assert len(started(hook.path, "rlc@100Hz")) == 2  # killed once, retried once
    out = tmp_path / "wk"
    assert not (out / "failures").exists()
    table = (out / "table.md").read_text()
    assert "| fb_dob@100Hz " in table and "| rlc@100Hz " in table
    assert (out / "per_trial.csv").read_bytes() == (reference / "per_trial.csv").read_bytes()


def test_a_unit_whose_worker_always_dies_fails_alone(tmp_path, hook, monkeypatch, capsys):
    """A unit that kills its worker at every attempt (e.g. out of memory) is tried twice, then recorded under
    failures/ (exit status 1); the unit that was running beside it when the pool broke is not blamed: its
    rows are in the table."""
    for k, v in hook.env(DOLC_TEST_DIE="rlc@100Hz", DOLC_TEST_HOLD="fb_dob@100Hz:2.5").items():
        monkeypatch.setenv(k, v)
    assert run(tmp_path, "dies", workers=2) == 1
    out = tmp_path / "dies"
    assert len(started(hook.path, "rlc@100Hz")) == 2
    failed = sorted(p.name for p in (out / "failures").iterdir())
    assert failed == ["rlc_at_100Hz__nominal__seed0.txt", "rlc_at_100Hz__nominal__seed1.txt"], \
        (out / "failures" / failed[0]).read_text()
    assert "worker process died" in (out / "failures" / failed[0]).read_text()
    table = (out / "table.md").read_text()
    assert "| fb_dob@100Hz " in table and "| rlc@100Hz " not in table
    assert "rlc@100Hz / nominal / seed 0" in table
    assert sorted(p.name for p in (out / "units").glob("*.json")) == list(UNITS[:2])
    assert "FAILED" in capsys.readouterr().err


# -- (c) SIGINT / SIGTERM to the main process alone -----------------------------------------------
@pytest.mark.parametrize("sig, group, status, word", [
    (signal.SIGINT, False, 130, "interrupted"), (signal.SIGTERM, False, 143, "terminated"),
    (signal.SIGINT, True, 130, "interrupted"), (signal.SIGTERM, True, 143, "terminated")],
    ids=["SIGINT-main", "SIGTERM-main", "SIGINT-group", "SIGTERM-group"])
def test_sigint_and_sigterm_stop_the_workers_and_exit(tmp_path, hook, sig, group, status, word):
    """SIGINT or SIGTERM sent to the main process alone (``kill PID``), or to its whole process group (Ctrl-C
    in a terminal, ``kill -- -PGID``), while both workers compute: the main process stops the workers and
    exits 130 / 143 within seconds, saying how to resume; no worker is left."""
    proc, err = spawn_bench([*LONG, "--workers", "2"], tmp_path, "sig", env=hook.env(), new_session=group)
    wait_for(lambda: len(started(hook.path)) >= 2, what="both workers inside a unit", proc=proc, err=err)
    kids = children(proc.pid)
    assert {p for p, _ in started(hook.path)} <= set(kids)
    t0 = time.monotonic()
    if group:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    assert proc.wait(timeout=15) == status, err.read_text()
    assert time.monotonic() - t0 < 10
    assert still_alive(kids, timeout=5) == [], f"left alive: {kids}"
    text = err.read_text()
    assert word in text and "--resume" in text and "Traceback" not in text


def test_stopping_a_pool_ends_its_manager_thread():
    """After ``_stop_pool`` the pool's manager thread has ended and closed its wake-up pipe, so the exit hook
    of ``concurrent.futures`` cannot race it (the EBADF traceback a CI run once printed after SIGINT)."""
    import concurrent.futures as cf
    import multiprocessing as mp

    from bench.executor import _stop_pool

    pool = cf.ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("spawn"))
    futures = [pool.submit(time.sleep, 60) for _ in range(2)]
    time.sleep(0.5)
    manager = pool._executor_manager_thread
    exits = _stop_pool(pool)
    assert len(exits) == 2 and all(code is not None for code in exits.values())
    assert not manager.is_alive()
    assert all(f.done() for f in futures)


# -- (d) invalid unit files on --resume -----------------------------------------------------------
def _rewrite(path: Path, fn) -> None:
    """Apply ``fn`` to a unit's record and store it with a fresh (valid) checksum."""
    rec = json.loads(path.read_text())
    fn(rec)
    path.write_text(json.dumps(unit_record(rec["identity"], rec["trials"], rec["wall_s"])))


def test_invalid_units_are_named_rerun_and_the_results_are_exact(tmp_path, reference, capsys):
    """Corrupt (truncated JSON), foreign (another method's or seed's unit under this name), edited (a number
    changed: checksum) and short (fewer trials, even with a valid checksum) unit files are each detected on
    --resume, named on stderr with the reason, re-run; the valid unit is kept as it is; per_trial.csv then
    equals an uninterrupted run's byte for byte."""
    base = [*TINY[:5], "3", *TINY[6:]]  # seeds 0-2: six units
    assert run(tmp_path, "r", base=base) == 0
    units = tmp_path / "r" / "units"
    fb = [units / f"fb_dob_at_100Hz__nominal__seed{s}.json" for s in range(3)]
    rl = [units / f"rlc_at_100Hz__nominal__seed{s}.json" for s in range(3)]
    fb[0].write_bytes(fb[0].read_bytes()[: fb[0].stat().st_size // 2])  # truncated: a crash mid-write
    shutil.copy(rl[1], fb[1])  # another method's unit
    _rewrite(fb[2], lambda rec: rec.__setitem__("trials", rec["trials"][:1]))  # short, checksum recomputed
    text = rl[0].read_text()
    key = '"cartesian_rms_m": '
    i = text.index(key) + len(key)
    rl[0].write_text(text[:i] + "1" + text[i:])  # one digit more in one number
    shutil.copy(rl[1], rl[2])  # another seed's unit (rlc then re-runs seeds 0 and 2: not a contiguous batch)
    kept = rl[1].read_bytes()
    capsys.readouterr()
    assert run(tmp_path, "r", "--resume", base=[a for a in base if a != "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "re-running 5 invalid unit(s)" in err and "5 of 6 units to run" in err
    why = {line.split(":", 1)[0].strip(): line.split(":", 1)[1] for line in err.splitlines() if ".json:" in line}
    assert set(why) == {p.name for p in (fb[0], fb[1], fb[2], rl[0], rl[2])}
    assert "unreadable" in why[fb[0].name]
    assert "method is 'rlc@100Hz', expected 'fb_dob@100Hz'" in why[fb[1].name]
    assert "holds 1 trials" in why[fb[2].name]
    assert "checksum" in why[rl[0].name]
    assert "seed is 1, expected 2" in why[rl[2].name]
    assert rl[1].read_bytes() == kept  # the valid unit was not recomputed
    full = tmp_path / "full"
    assert run(tmp_path, "full", base=base) == 0
    assert (tmp_path / "r" / "per_trial.csv").read_bytes() == (full / "per_trial.csv").read_bytes()
    # and now every unit is valid: nothing to do
    capsys.readouterr()
    assert run(tmp_path, "r", "--resume", base=[a for a in base if a != "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "invalid" not in err and "0 of 6 units to run" in err


def test_a_unit_of_another_run_or_trial_count_is_rerun(tmp_path, reference, capsys):
    """A unit copied from a run with other settings (another trial count, another time law) under the same
    name is foreign: re-run, and the results equal the reference."""
    shutil.copytree(reference, tmp_path / "r")
    assert run(tmp_path, "three", "--trials", "3") == 0
    assert run(tmp_path, "const", "--time-law", "constant") == 0
    units = tmp_path / "r" / "units"
    shutil.copy(tmp_path / "three" / "units" / UNITS[0], units / UNITS[0])
    shutil.copy(tmp_path / "const" / "units" / UNITS[3], units / UNITS[3])
    capsys.readouterr()
    assert run(tmp_path, "r", "--resume", base=[a for a in TINY if a != "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"{UNITS[0]}: n_trials is 3, expected 2" in err and f"{UNITS[3]}: settings is" in err
    assert (tmp_path / "r" / "per_trial.csv").read_bytes() == (reference / "per_trial.csv").read_bytes()


# -- (e) another code version ---------------------------------------------------------------------
def _as_if_old_code(out: Path, old: str = "0123456789abcdef") -> None:
    """Make the folder look computed by another version of the code (config.json and every unit's identity)."""
    cfg = json.loads((out / "config.json").read_text())
    cfg["code_hash"] = old
    (out / "config.json").write_text(json.dumps(cfg))
    for f in (out / "units").glob("*.json"):
        _rewrite(f, lambda rec: rec["identity"].__setitem__("code", old))


def test_resume_across_a_code_change_needs_allow_version_change(tmp_path, reference, capsys):
    """A folder computed by other code is not resumed (exit 2, naming --allow-version-change) and is left as
    it was; with --allow-version-change its units are accepted as they are (nothing re-run)."""
    shutil.copytree(reference, tmp_path / "r")
    out = tmp_path / "r"
    _as_if_old_code(out)
    before = {f.name: f.read_bytes() for f in (out / "units").iterdir()}
    capsys.readouterr()
    assert run(tmp_path, "r", "--resume") == 2
    err = capsys.readouterr().err
    assert "other code or library versions" in err and "--allow-version-change" in err
    assert {f.name: f.read_bytes() for f in (out / "units").iterdir()} == before
    assert json.loads((out / "config.json").read_text())["code_hash"] == "0123456789abcdef"
    assert run(tmp_path, "r", "--resume", "--allow-version-change", base=[a for a in TINY if a != "--quiet"]) == 0
    assert "0 of 4 units to run" in capsys.readouterr().err
    assert {f.name: f.read_bytes() for f in (out / "units").iterdir()} == before
    assert (out / "per_trial.csv").read_bytes() == (reference / "per_trial.csv").read_bytes()


def test_resume_across_a_library_change_needs_allow_version_change(tmp_path, reference, capsys):
    """The same for library versions recorded in config.json (here numpy's)."""
    shutil.copytree(reference, tmp_path / "r")
    cfg_path = tmp_path / "r" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["provenance"]["versions"]["numpy"] = "0.0.1"
    cfg_path.write_text(json.dumps(cfg))
    assert run(tmp_path, "r", "--resume") == 2
    err = capsys.readouterr().err
    assert "--allow-version-change" in err and "numpy 0.0.1 ->" in err


def test_code_hash_change_in_process_refuses_resume(tmp_path, reference, monkeypatch, capsys):
    """Monkeypatching the code hash the CLI computes (as a code edit would change it) refuses the resume."""
    shutil.copytree(reference, tmp_path / "r")
    monkeypatch.setattr(bench.cli, "code_hash", lambda: "fedcba9876543210")
    assert run(tmp_path, "r", "--resume") == 2
    assert "--allow-version-change" in capsys.readouterr().err


def test_units_of_other_code_in_a_current_folder_are_rerun(tmp_path, reference, capsys):
    """A unit whose identity names other code (config.json current) is invalid and re-run, never mixed in."""
    shutil.copytree(reference, tmp_path / "r")
    f = tmp_path / "r" / "units" / UNITS[2]
    _rewrite(f, lambda rec: rec["identity"].__setitem__("code", "0123456789abcdef"))
    capsys.readouterr()
    assert run(tmp_path, "r", "--resume", base=[a for a in TINY if a != "--quiet"]) == 0
    assert f"{UNITS[2]}: code is '0123456789abcdef'" in capsys.readouterr().err
    assert json.loads(f.read_text())["identity"]["code"] == bench.cli.code_hash()
    assert (tmp_path / "r" / "per_trial.csv").read_bytes() == (reference / "per_trial.csv").read_bytes()


def test_units_of_other_library_versions_in_a_current_folder_are_rerun(tmp_path, reference, capsys):
    """Issue 25 item 8: a unit whose own identity names other library versions (its checksum recomputed;
    config.json current) is invalid and re-run: versions are compared per unit."""
    shutil.copytree(reference, tmp_path / "r")
    f = tmp_path / "r" / "units" / UNITS[1]
    _rewrite(f, lambda rec: rec["identity"]["versions"].__setitem__("numpy", "0.0.1"))
    capsys.readouterr()
    assert run(tmp_path, "r", "--resume", base=[a for a in TINY if a != "--quiet"]) == 0
    assert f"{UNITS[1]}: versions is" in capsys.readouterr().err
    assert json.loads(f.read_text())["identity"]["versions"]["numpy"] != "0.0.1"
    assert (tmp_path / "r" / "per_trial.csv").read_bytes() == (reference / "per_trial.csv").read_bytes()


# -- (f) two runs into one folder -----------------------------------------------------------------
def test_a_second_run_into_a_folder_in_use_is_refused(tmp_path, hook, capsys):
    """While a run works in a folder (it holds the lock), a second run into it, with --resume or with
    --overwrite, exits 2 saying the folder is in use and touches nothing; the first run finishes normally."""
    env = hook.env(DOLC_TEST_HOOK_MAIN="1", DOLC_TEST_HOLD="fb_dob@100Hz:3")
    proc, err = spawn_bench([*TINY, "--workers", "1"], tmp_path, "busy", env=env)
    lock = FolderLock(tmp_path / "busy").path  # the sibling .busy.dolc-bench.lock
    wait_for(lambda: lock.exists() and lock.read_text().strip() == str(proc.pid), what="the lock", proc=proc, err=err)
    wait_for(lambda: started(hook.path, "fb_dob@100Hz"), what="the first unit", proc=proc, err=err)
    (tmp_path / "link").symlink_to(tmp_path / "busy")  # the same folder under another name (issue 25 item 5)
    for name, flag in [(n, f) for n in ("busy", "link") for f in ("--resume", "--overwrite")]:
        capsys.readouterr()
        assert run(tmp_path, name, flag) == 2
        msg = capsys.readouterr().err
        assert "in use" in msg and len(msg.strip().splitlines()) == 1
        assert (tmp_path / "busy" / MARKER).exists() and proc.poll() is None
    assert proc.wait(timeout=90) == 0, err.read_text()
    out = tmp_path / "busy"
    assert sorted(p.name for p in (out / "units").iterdir()) == list(UNITS)
    assert "| rlc@100Hz " in (out / "table.md").read_text()
    assert "error" not in err.read_text()


def test_overwrite_through_a_symlink_replaces_the_folder_it_names(tmp_path, capsys):
    """--overwrite of results/link -> results/real: the run replaces real (it carries the marker), the link
    stays and names the new results; no raw OSError (issue 25 item 5)."""
    assert run(tmp_path, "real") == 0
    (tmp_path / "link").symlink_to(tmp_path / "real")
    capsys.readouterr()
    assert run(tmp_path, "link", "--overwrite") == 0, capsys.readouterr().err
    assert (tmp_path / "link").is_symlink() and (tmp_path / "link" / "per_trial.csv").is_file()
    assert (tmp_path / "real" / MARKER).is_file()


# -- (g) folders dolc-bench did not make; names that are paths ----------------------------------------
def test_overwrite_never_deletes_a_folder_dolc_bench_did_not_make(tmp_path, capsys):
    """--overwrite (or --resume) of a folder without the marker is refused (exit 2); folder and file remain."""
    d = tmp_path / "mine"
    d.mkdir()
    (d / "thesis.tex").write_text("precious")
    for flag in ("--overwrite", "--resume"):
        assert run(tmp_path, "mine", flag) == 2
        assert "not made by dolc-bench" in capsys.readouterr().err
        assert (d / "thesis.tex").read_text() == "precious" and sorted(os.listdir(d)) == ["thesis.tex"]


def test_overwrite_replaces_a_folder_dolc_bench_made(tmp_path, reference):
    """--overwrite of a dolc-bench folder replaces it: a stray file in it is gone, the results are fresh."""
    shutil.copytree(reference, tmp_path / "r")
    (tmp_path / "r" / "stray.txt").write_text("x")
    assert run(tmp_path, "r", "--overwrite") == 0
    assert not (tmp_path / "r" / "stray.txt").exists() and (tmp_path / "r" / MARKER).exists()
    assert (tmp_path / "r" / "per_trial.csv").read_bytes() == (reference / "per_trial.csv").read_bytes()


def test_a_results_dir_that_is_a_file_is_refused(tmp_path, capsys):
    """--results-dir naming a file: exit 2 with one line (no traceback); the file is untouched."""
    f = tmp_path / "notes.txt"
    f.write_text("keep")
    assert main([*TINY, "--results-dir", str(f), "--name", "x"]) == 2
    err = capsys.readouterr().err
    assert "cannot make the results folder" in err and len(err.strip().splitlines()) == 1
    assert f.read_text() == "keep"


@pytest.mark.parametrize("name", ["../x", "/tmp/x", "a/b", "..", ".", ".hidden", "x\ny", "x\n"])
def test_a_name_that_is_a_path_is_refused(tmp_path, capsys, name):
    """--name is one plain folder name: paths (relative, absolute, nested), '.', '..', empty are refused
    with exit 2 before anything is written."""
    sub = tmp_path / "sub"
    sub.mkdir()
    assert main([*TINY, "--results-dir", str(sub), "--name", name, "--overwrite"]) == 2
    assert "plain folder name" in capsys.readouterr().err
    assert os.listdir(sub) == [] and sorted(os.listdir(tmp_path)) == ["sub"]


# -- (h) a failing unit ---------------------------------------------------------------------------
def test_a_failing_unit_is_recorded_and_the_others_are_reported(tmp_path, monkeypatch, capsys):
    """A unit that raises is recorded under failures/ with its traceback; the other methods' rows are in the
    table, whose legend lists the failure; exit status 1. A later --resume re-runs only it and clears it."""
    import bench.methods

    real = bench.methods.run_unit

    def flaky(run_, scenario, seeds, *a, **kw):
        if run_.name == "rlc":
            raise FloatingPointError("learning memory exploded (injected)")
        return real(run_, scenario, seeds, *a, **kw)

    monkeypatch.setattr(bench.methods, "run_unit", flaky)
    capsys.readouterr()
    assert run(tmp_path, "fail") == 1
    cap = capsys.readouterr()
    out = tmp_path / "fail"
    failed = sorted(p.name for p in (out / "failures").iterdir())
    assert failed == ["rlc_at_100Hz__nominal__seed0.txt", "rlc_at_100Hz__nominal__seed1.txt"]
    tb = (out / "failures" / failed[0]).read_text()
    assert tb.startswith("Traceback") and "in flaky" in tb and "FloatingPointError: learning memory exploded" in tb
    table = (out / "table.md").read_text()
    assert "| fb_dob@100Hz " in table and "| rlc@100Hz " not in table
    assert "Failed units" in table and "rlc@100Hz / nominal / seed 1: FloatingPointError" in table
    assert "FAILED" in cap.err and "| fb_dob@100Hz " in cap.out
    summary = json.loads((out / "summary.json").read_text())
    assert {r["method"] for r in summary["records"]} == {"fb_dob@100Hz"}
    monkeypatch.setattr(bench.methods, "run_unit", real)
    capsys.readouterr()
    assert run(tmp_path, "fail", "--resume", base=[a for a in TINY if a != "--quiet"]) == 0
    assert "2 of 4 units to run" in capsys.readouterr().err
    assert list((out / "failures").iterdir()) == [] and "Failed units" not in (out / "table.md").read_text()


def test_every_unit_failing_is_status_1_without_a_crash(tmp_path, monkeypatch, capsys):
    """If every unit fails there is no table to write: still status 1, every unit under failures/."""
    import bench.methods

    def broken(*a, **kw):
        raise RuntimeError("injected")

    monkeypatch.setattr(bench.methods, "run_unit", broken)
    assert run(tmp_path, "allfail") == 1
    assert len(list((tmp_path / "allfail" / "failures").iterdir())) == 4
    assert "4 unit(s) FAILED" in capsys.readouterr().err


# -- (i) --pretrained --------------------------------------------------------------------------------
def test_a_missing_pretrained_run_is_refused_up_front(tmp_path, capsys):
    """--pretrained /nonexistent: exit 2 with one line, before any folder is made or unit run."""
    assert main(["--methods", "pretrained,rlc", "--pretrained", "/nonexistent", "--results-dir", str(tmp_path),
                 "--name", "p", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "/nonexistent" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p").exists()
    assert main(["--methods", "pretrained", "--results-dir", str(tmp_path), "--name", "p", "--quiet"]) == 2
    assert "--pretrained" in capsys.readouterr().err and not (tmp_path / "p").exists()


def test_a_crafted_model_zip_is_never_unpickled(tmp_path, capsys):
    """A run directory whose policy is only a crafted SB3 model.zip (its pickle creates a marker file when
    loaded): the pretrained unit is refused and recorded as failed (exit 1) and the payload never runs."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("yaml")
    import base64
    import pickle
    import zipfile

    marker = tmp_path / "pwned"
    payload = base64.b64encode(pickle.dumps(_Touch(marker))).decode()
    d = tmp_path / "evil_run"
    d.mkdir()
    (d / "config.yaml").write_text("algo: ppo\nbase: feedback\nenv_kwargs:\n  frame_skip: 10\n  scenario: nominal\n"
                                   "control_dt_s: 0.01\nsteps_per_trial: 200\n")
    (d / "agent.json").write_text(json.dumps({"algo": "ppo", "base": "feedback", "residual_scale_nm": [20.0, 20.0],
                                              "include_reference": True, "normalize_obs": True}))
    with zipfile.ZipFile(d / "model.zip", "w") as z:
        z.writestr("data", json.dumps({"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload}}))
        z.writestr("_stable_baselines3_version", "2.9.2")
    status = main(["--methods", "pretrained", "--pretrained", str(d), "--scenarios", "nominal", "--seeds", "1",
                   "--trials", "1", "--workers", "1", "--quiet", "--no-plots", "--results-dir", str(tmp_path),
                   "--name", "evil"])
    assert status == 1
    assert not marker.exists(), "the model.zip payload ran"
    fails = list((tmp_path / "evil" / "failures").iterdir())
    assert [f.name for f in fails] == ["pretrained_at_100Hz__nominal__seed0.txt"]
    assert "UnsafeCheckpointError" in fails[0].read_text() and "trust_pickle" in fails[0].read_text()
    assert not list((tmp_path / "evil" / "units").iterdir())


class _Touch:
    """Pickles to ``Path.touch(marker)``: un-pickling it creates the marker file."""

    def __init__(self, marker):
        self.marker = Path(marker)

    def __reduce__(self):
        return Path.touch, (self.marker,)


# -- the Ray backend under SIGTERM (issue 25 item 6) -------------------------------------------------------
@pytest.mark.slow  # a local Ray and the kernel load: about 25 s with a warm numba cache, minutes without
def test_sigterm_with_the_ray_backend_exits_143_saying_how_to_resume(tmp_path, ray_run):
    """``kill PID`` of a run on a local Ray once its tasks compute: exit 143 with the resume line, not Ray's
    handler (exit 134 and a stack dump), and no process of that Ray is left."""
    env, tag = ray_run
    proc, err = spawn_bench([*LONG, "--workers", "2", "--backend", "ray"], tmp_path, "ray", env=env)
    wait_for(lambda: len(_ray_tasks_running(tag)) >= 2, timeout=180, what="two Ray tasks running", proc=proc, err=err)
    os.kill(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=60) == 143, err.read_text()
    text = err.read_text()
    assert "terminated" in text and "--resume" in text and "Traceback" not in text
    assert still_alive(_ray_session(tag), timeout=10) == []


def test_a_unit_that_cannot_be_stored_is_recorded_and_the_others_finish(tmp_path, capsys):
    """Issue 25 item 9: a folder where one unit's file goes (as a full disk or a read-only file would) fails
    that unit alone: recorded under failures/, named in the table's run, exit 1; the other units are stored."""
    out = tmp_path / "r"
    (out / "units" / UNITS[0]).mkdir(parents=True)
    (out / MARKER).write_text("{}")
    capsys.readouterr()
    assert run(tmp_path, "r", "--resume") == 1
    err = capsys.readouterr().err
    assert "1 unit(s) FAILED" in err and "Traceback" not in err
    stored = sorted(p.name for p in (out / "units").iterdir() if p.is_file())
    assert stored == sorted(UNITS[1:])
    (fail,) = (out / "failures").iterdir()
    assert "cannot store the unit" in fail.read_text()


# -- a signal while the kernels compile / load (issue 25 item 6) ----------------------------------------
#: ``sitecustomize.py`` of the main process: before the real kernel compile, a C function (libc's qsort)
#: calls back into Python, as numba's cache load does; the callback writes ``in_callback`` and sleeps, and a
#: signal that lands there raises inside the callback, where ctypes prints and drops the exception.
COMPILE_HOOK = r'''
import os, sys
if os.environ.get("DOLC_TEST_CALLBACK") and sys.argv[:1] == ["-m"]:
    import ctypes, time
    import dolc_gym.warmup as _warmup

    _compile = _warmup.compile_kernels

    def compile_kernels(*args, **kwargs):
        flag = os.path.join(os.environ["DOLC_TEST_CALLBACK"], "in_callback")

        def compare(a, b):
            if not os.path.exists(flag):
                open(flag, "w").close()
                time.sleep(5)
            return 0

        arr = (ctypes.c_int * 2)(2, 1)
        ctypes.CDLL(None).qsort(arr, 2, ctypes.sizeof(ctypes.c_int),
                                ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p)(compare))
        return _compile(*args, **kwargs)

    _warmup.compile_kernels = compile_kernels
'''


@pytest.mark.parametrize("sig, status, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")],
                         ids=["SIGTERM", "SIGINT"])
def test_a_signal_during_the_kernel_compile_still_ends_the_run(tmp_path, sig, status, word):
    """Issue 25 item 6: a SIGTERM / SIGINT that lands in a ctypes callback of the kernel compile (numba's cache
    load), where the handler's exception is swallowed, still ends the run with 143 / 130 and the resume line,
    before any unit runs; nothing of the swallowed exception is printed."""
    d = tmp_path / "hook"
    d.mkdir()
    (d / "sitecustomize.py").write_text(COMPILE_HOOK)
    env = {**os.environ, "DOLC_TEST_CALLBACK": str(d),
           "PYTHONPATH": os.pathsep.join([str(d), str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    proc, err = spawn_bench([*LONG, "--workers", "2"], tmp_path, "cb", env=env)
    wait_for(lambda: (d / "in_callback").exists(), what="the compile's callback", proc=proc, err=err)
    os.kill(proc.pid, sig)
    assert proc.wait(timeout=60) == status, err.read_text()
    text = err.read_text()
    assert word in text and "--resume" in text and "Traceback" not in text and "Exception ignored" not in text
    assert not list((tmp_path / "cb" / "units").glob("*.json"))


# -- the Ray backend: nothing of a killed driver's local Ray lives on (issue 25 item 6) -----------------------
def _ray_session(tag: str) -> dict[int, str]:
    """Live processes whose environment has ``DOLC_TEST_RAY=<tag>`` (the run, and its local Ray)."""
    mark = f"DOLC_TEST_RAY={tag}".encode()
    out = {}
    for pid, (state, _, cmd) in _procs().items():
        if state == "Z" or pid == os.getpid():
            continue
        try:
            if mark in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0"):
                out[pid] = cmd
        except OSError:
            continue
    return out


@pytest.fixture
def ray_run(tmp_path):
    """``(env, tag)`` of a dolc-bench run whose every process (its local Ray's too) carries a unique tag; after
    the test, any process of that run still alive is SIGKILLed (only those: they carry the tag)."""
    pytest.importorskip("ray")
    if not Path("/proc/self/environ").exists():
        pytest.skip("needs /proc")
    import uuid

    tag = uuid.uuid4().hex
    env = {**os.environ, "DOLC_TEST_RAY": tag,
           "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    yield env, tag
    for pid in _ray_session(tag):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


def _ray_tasks_running(tag: str) -> list[int]:
    return [p for p, cmd in _ray_session(tag).items() if cmd.startswith("ray::_task")]


@pytest.mark.slow  # a local Ray and the kernel load: about 25 s with a warm numba cache, minutes without
def test_sigkill_of_a_ray_driver_leaves_no_ray_process_alive(tmp_path, ray_run):
    """SIGKILL of a run on a local Ray while its tasks compute: within 10 s no process of that Ray is left
    (raylet, GCS, dashboard and runtime-env agents, the busy workers); they used to live on for about a
    minute (the workers until their unit ended)."""
    env, tag = ray_run
    proc, err = spawn_bench([*LONG, "--workers", "2", "--backend", "ray"], tmp_path, "rk", env=env)
    wait_for(lambda: len(_ray_tasks_running(tag)) >= 2, timeout=180, what="two Ray tasks running", proc=proc, err=err)
    session = _ray_session(tag)
    assert len(session) >= 4, session  # the driver, the raylet, the GCS, the tasks' workers, ...
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    assert still_alive(session, timeout=10) == [], {p: session[p] for p in still_alive(session, timeout=0)}
    assert _ray_session(tag) == {}, _ray_session(tag)  # nor anything started meanwhile


# -- a full disk while the report is written (issue 25 item 9) ------------------------------------------------
REPORT = ("per_trial.csv", "summary.json", "table.md", "report.html")


@pytest.mark.parametrize("victim", ["per_trial.csv", "summary.json", "report.html"])
def test_a_full_disk_while_writing_the_report_is_one_line_and_resume_finishes_it(tmp_path, reference, monkeypatch,
                                                                                 capsys, victim):
    """The report file ``victim`` cannot be written (its temporary file is /dev/full: a real ENOSPC from the
    kernel): one line naming the file and the error, exit 1, no traceback, no stray temporary file, the units
    kept as they were; a --resume once there is room writes the whole report, as an uninterrupted run's."""
    import types

    import dolc_gym.io

    shutil.copytree(reference, tmp_path / "r")
    out = tmp_path / "r"
    for name in REPORT:
        (out / name).unlink(missing_ok=True)
    units = {f.name: f.read_bytes() for f in (out / "units").iterdir()}
    monkeypatch.setattr(dolc_gym.io, "uuid", types.SimpleNamespace(uuid4=lambda: types.SimpleNamespace(hex="0" * 32)))
    (out / f".{victim}.{os.getpid()}.{'0' * 12}.tmp").symlink_to("/dev/full")
    capsys.readouterr()
    assert main([*TINY, "--workers", "1", "--resume", "--results-dir", str(tmp_path), "--name", "r"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert str(out / victim) in err and "No space left on device" in err and "--resume" in err
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    assert {f.name: f.read_bytes() for f in (out / "units").iterdir()} == units
    monkeypatch.undo()
    assert run(tmp_path, "r", "--resume") == 0
    assert (out / "per_trial.csv").read_bytes() == (reference / "per_trial.csv").read_bytes()
    assert all((out / name).is_file() for name in REPORT)


def _permissions_enforced(tmp_path: Path) -> bool:
    """Whether this process is refused a write into a folder of mode 0o555 (not as root, which ignores it)."""
    d = tmp_path / "ro-probe"
    d.mkdir()
    d.chmod(0o555)
    try:
        (d / "x").write_text("x")
    except PermissionError:
        return True
    finally:
        d.chmod(0o755)
    return False


def test_a_read_only_units_folder_fails_each_unit_alone_and_keeps_the_report(tmp_path, reference, capsys):
    """Issue 25 item 9: a read-only ``units/`` (mode 0o555) on --resume with two units to compute: each of them
    fails alone (recorded under failures/ with one line naming the unit file and the error), the stored units
    stay, the report is written from them, exit 1, no traceback and no stray temporary file."""
    if not _permissions_enforced(tmp_path):  # root (os.geteuid() == 0) with CAP_DAC_OVERRIDE ignores them
        pytest.skip(f"file permissions are not enforced for this user (euid {os.geteuid()})")
    shutil.copytree(reference, tmp_path / "r")
    out = tmp_path / "r"
    units = out / "units"
    for name in UNITS[2:]:  # rlc's two units: to compute again
        (units / name).unlink()
    kept = {f.name: f.read_bytes() for f in units.iterdir()}
    units.chmod(0o555)
    try:
        capsys.readouterr()
        assert run(tmp_path, "r", "--resume") == 1
        err = capsys.readouterr().err
    finally:
        units.chmod(0o755)
    assert "2 unit(s) FAILED" in err and "Traceback" not in err, err
    assert {f.name: f.read_bytes() for f in units.iterdir()} == kept
    fails = sorted((out / "failures").iterdir())
    assert [f.name for f in fails] == [Path(n).with_suffix(".txt").name for n in UNITS[2:]]
    for f, name in zip(fails, UNITS[2:]):
        text = f.read_text().strip()
        assert len(text.splitlines()) == 1 and str(units / name) in text and "Permission denied" in text, text
        assert ".tmp" not in text, text  # the unit file is named, not the temporary file it never became
    table = (out / "table.md").read_text()
    assert "| fb_dob@100Hz " in table and "| rlc@100Hz " not in table and "Failed units" in table
    assert not [p for p in out.rglob("*.tmp")]

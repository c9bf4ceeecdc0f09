"""bench/quickstart.py end to end on a tiny fake repository (a Makefile whose targets take a fraction of a second):
the clone of HEAD, the timings, pytest's count, a failed step, the busy process and its end, the refusals."""

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from bench import quickstart
from bench.quickstart import BUSY_CODE, main, parse_pytest_summary

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads /proc (Linux)")

MAKEFILE = """\
QUICKSTART_PROBE ?= /dev/null
install:
\ttrue
bench:
\tsleep 0.1
\t-grep -al 'while True: pas[s]' /proc/[0-9]*/cmdline > $(QUICKSTART_PROBE) 2>/dev/null
test:
\t@echo "3 passed in 0.1s"
"""


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a running process (a zombie left to a non-reaping init counts as ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _gone(pid: int, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while _alive(pid):
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def _repo(path: Path, makefile: str = MAKEFILE) -> Path:
    path.mkdir()
    (path / "Makefile").write_text(makefile)
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@example.invalid", "-c", "commit.gpgsign=false"]
    subprocess.run([*git, "init", "-q"], cwd=path, check=True)
    subprocess.run([*git, "add", "Makefile"], cwd=path, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "fake"], cwd=path, check=True)
    return path


@pytest.fixture
def tmpdir_of_clones(tmp_path, monkeypatch):
    """The folder the tool's temporary clone goes into (to see that it is deleted)."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def _head(repo: Path) -> str:
    return subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True).stdout.strip()


def test_parse_pytest_summary():
    assert parse_pytest_summary(["x", "3 passed in 0.1s"]) == {"passed": 3, "tests": 3}
    assert parse_pytest_summary(["1204 passed, 12 deselected, 3 warnings in 471.12s (0:07:51)", "make: done"]) == {
        "passed": 1204, "deselected": 12, "warnings": 3, "tests": 1204}
    assert parse_pytest_summary(["==== 2 failed, 5 passed, 1 skipped, 1 error in 3.00s ===="]) == {
        "failed": 2, "passed": 5, "skipped": 1, "errors": 1, "tests": 8}
    assert parse_pytest_summary(["no summary here", "passed in 3s"]) is None


def test_quiet_run_of_a_fake_repo(tmp_path, tmpdir_of_clones):
    """Each step of a clean repository's HEAD is timed and exits 0; make test's count is pytest's; the clone is deleted."""
    repo = _repo(tmp_path / "repo")
    out = tmp_path / "out"
    assert main(["--repo", str(repo), "--out", str(out)]) == 0
    rec = json.loads((out / "quickstart-quiet.json").read_text())
    assert not (out / "quickstart-busy.json").exists()
    assert rec["condition"] == "quiet" and rec["busy"] is None and rec["commit"] == _head(repo)
    assert rec["date"].endswith("+00:00") and rec["cpus"] >= 1 and len(rec["load_average_start"]) == 3
    assert set(rec["cpu"]) >= {"model", "features"} and rec["work_tree_dirty"] == []
    steps = {s["step"]: s for s in rec["steps"]}
    assert list(steps) == ["install", "bench", "test"]
    assert all(s["status"] == "ok" and s["exit_code"] == 0 for s in steps.values())
    assert 0.1 <= steps["bench"]["seconds"] < 30 and 0 <= steps["install"]["seconds"] < 30
    assert steps["test"]["pytest"] == {"passed": 3, "tests": 3}
    assert list(tmpdir_of_clones.iterdir()) == []


def test_busy_run_kills_its_busy_process(tmp_path, tmpdir_of_clones, monkeypatch):
    """--busy: the busy process runs beside the steps (the fake bench step sees it) and is gone afterwards."""
    repo = _repo(tmp_path / "repo")
    probe = tmp_path / "probe.txt"
    monkeypatch.setenv("QUICKSTART_PROBE", str(probe))
    out = tmp_path / "out"
    assert main(["--busy", "--repo", str(repo), "--out", str(out)]) == 0
    rec = json.loads((out / "quickstart-busy.json").read_text())
    pid = rec["busy"]["pid"]
    assert rec["condition"] == "busy" and rec["busy"]["command"] == f'python -c "{BUSY_CODE}"'
    assert f"/proc/{pid}/cmdline" in probe.read_text().split()  # it was running during make bench
    assert rec["busy"]["exit_status"] is not None and _gone(pid, timeout=0)
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert [s["status"] for s in rec["steps"]] == ["ok", "ok", "ok"]
    assert list(tmpdir_of_clones.iterdir()) == []


def test_a_failed_step_has_no_figure_and_stops_the_later_ones(tmp_path, tmpdir_of_clones):
    repo = _repo(tmp_path / "repo", MAKEFILE.replace("\tsleep 0.1\n", "\techo broken; exit 3\n"))
    out = tmp_path / "out"
    assert main(["--busy", "--repo", str(repo), "--out", str(out)]) == 1
    rec = json.loads((out / "quickstart-busy.json").read_text())
    install, bench, test = rec["steps"]
    assert install["status"] == "ok" and install["seconds"] is not None
    assert bench["status"] == "failed" and bench["exit_code"] == 2 and bench["seconds"] is None  # make's status
    assert "pytest" not in bench and bench["last_line"]
    assert test == {"step": "test", "command": "make test", "status": "not run", "exit_code": None, "seconds": None,
                    "why": "make bench failed"}
    assert _gone(rec["busy"]["pid"], timeout=0)
    assert list(tmpdir_of_clones.iterdir()) == []


def test_some_steps_only(tmp_path, tmpdir_of_clones):
    repo = _repo(tmp_path / "repo")
    out = tmp_path / "out"
    assert main(["--steps", "test,install", "--repo", str(repo), "--out", str(out)]) == 0
    rec = json.loads((out / "quickstart-quiet.json").read_text())
    assert [s["step"] for s in rec["steps"]] == ["install", "test"]
    for bad in ("bench", "install,nope", "install,install"):
        with pytest.raises(SystemExit):
            main(["--steps", bad, "--repo", str(repo), "--out", str(out)])


def test_a_dirty_work_tree_is_refused(tmp_path, tmpdir_of_clones, capsys):
    """Uncommitted changes to a tracked file: nothing measured, nothing written, unless --allow-dirty (recorded)."""
    repo = _repo(tmp_path / "repo")
    (repo / "Makefile").write_text(MAKEFILE + "# edited\n")
    out = tmp_path / "out"
    assert main(["--repo", str(repo), "--out", str(out)]) == 2
    assert "uncommitted changes" in capsys.readouterr().err and not out.exists()
    assert list(tmpdir_of_clones.iterdir()) == []
    assert main(["--steps", "install", "--allow-dirty", "--repo", str(repo), "--out", str(out)]) == 0
    rec = json.loads((out / "quickstart-quiet.json").read_text())
    assert rec["work_tree_dirty"] == ["Makefile"] and rec["commit"] == _head(repo)


def test_an_interrupt_ends_the_step_and_the_busy_process_and_writes_nothing(tmp_path, tmpdir_of_clones, monkeypatch):
    """A Ctrl-C during a step (here the step itself sends SIGINT to the tool): the step's processes, the busy process
    and the clone are gone, no record is written, and the tool exits 130."""
    pidfile = tmp_path / "step.pid"
    makefile = MAKEFILE.replace("\tsleep 0.1\n", f"\techo $$$$ > {pidfile}; kill -INT {os.getpid()}; exec sleep 60\n")
    repo = _repo(tmp_path / "repo", makefile)
    spinners = []
    real_run_step = quickstart.run_step

    def run_step(step, clone, env):
        spinners.extend(int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit() and _is_spinner(p))
        return real_run_step(step, clone, env)

    monkeypatch.setattr(quickstart, "run_step", run_step)
    out = tmp_path / "out"
    assert main(["--busy", "--repo", str(repo), "--out", str(out)]) == 130
    assert not out.exists() and list(tmpdir_of_clones.iterdir()) == []
    assert len(spinners) >= 1 and all(_gone(pid) for pid in spinners)
    assert _gone(int(pidfile.read_text()))  # the step's `sleep 60`


def _is_spinner(proc: Path) -> bool:
    try:
        cmdline = (proc / "cmdline").read_bytes().split(b"\0")
        ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return False
    return BUSY_CODE.encode() in cmdline and ppid == os.getpid()

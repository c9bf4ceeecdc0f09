"""Ergonomics of train.residual / train.evaluate: one-line CLI errors (exit 2), TensorBoard per-trial RMS,
SB3's progress bar, and the train/README.md snippet (executed with a tiny budget)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")
pytest.importorskip("yaml")

from train.residual import TrainArgs, train_run

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("argv, names", [
    (["train.residual", "--override", "learning_rat=3e-4"], "learning_rat"),
    (["train.residual", "--scenario", "payload+bogus"], "bogus"),
    (["train.residual", "--variant", "nope"], "nope"),
    (["train.residual", "--override", "base={agent: os.system}"], "os.system"),
    (["train.evaluate", "runs/does_not_exist"], "runs/does_not_exist"),
])
def test_cli_errors_are_one_line_exit_2(argv, names):
    out = run_cli(*argv)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    assert names in lines[0] and "error" in lines[0]


def test_unknown_hyperparameter_suggests_the_valid_one():
    out = run_cli("train.residual", "--algo", "tqc", "--override", "learning_rat=3e-4")
    assert "did you mean 'learning_rate'" in out.stderr


def test_tensorboard_gets_per_trial_rms_online_and_greedy(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    res = train_run(TrainArgs(algo="ppo", trials=2, seed=0, runs_dir=str(tmp_path), progress=False,
                              override=["n_steps=200", "batch_size=50", "n_epochs=1", "policy_kwargs.net_arch=[8]"]))
    events = list((res.run_dir / "tb").rglob("events.out.tfevents.*"))
    assert events
    acc = EventAccumulator(str(events[0].parent))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert {"trial/cartesian_rms_mm", "trial/greedy_cartesian_rms_mm"} <= set(tags)
    online = [e.value for e in acc.Scalars("trial/cartesian_rms_mm")]
    assert online == pytest.approx([1e3 * m["cartesian_rms_m"] for m in res.log.metrics], rel=1e-6)


def test_sb3_progress_bar_works(tmp_path):
    pytest.importorskip("rich")
    res = train_run(TrainArgs(algo="ppo", trials=1, seed=0, runs_dir=str(tmp_path), progress=False, progress_bar=True,
                              override=["n_steps=200", "batch_size=50", "n_epochs=1", "policy_kwargs.net_arch=[8]"]))
    assert len(res.log.metrics) == 1


def test_readme_snippet_runs(tmp_path, monkeypatch):
    """The python block of train/README.md, executed as written except for a tiny budget."""
    text = (ROOT / "train" / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "train/README.md should hold one python snippet"
    code = blocks[0]
    assert re.search(r"^TRIALS = \d+", code, flags=re.M), "the snippet's budget line TRIALS = ..."
    code = re.sub(r"^TRIALS = \d+", "TRIALS = 1", code, flags=re.M)
    code = re.sub(r"^EVAL_TRIALS = \d+", "EVAL_TRIALS = 1", code, flags=re.M)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "train/README.md", "exec"), {"__name__": "__readme__"})
    assert list((tmp_path / "runs").iterdir())

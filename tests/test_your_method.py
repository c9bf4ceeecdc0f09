"""Bring your own (issue 20, item 3): a throw-away package, pip-installed into a temporary folder, adds a
controller through the entry-point group ``dolc_gym.methods`` and another through ``--methods
module:attr``; both land in ``per_trial.csv`` under their own names, under the same protocol, seeds and
ledger as the built-in methods; editing the package's source changes its units' identity; and an SB3
class path trains with ``dolc-train --algo``. Also: the example of ``docs/your_method.md`` learns."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = '''
"""A throw-away plugin of dolc_gym."""
import numpy as np
from baselines import Agent


class Gentle(Agent):
    key = "gentle_ilc"
    label = "a gentle P-type ILC on de (test plugin)"
    learns = True
    GAIN = 10.0

    def begin_trial(self, info):
        super().begin_trial(info)
        n = self.timing.steps_per_trial
        self.u = getattr(self, "u", None)
        self.u = np.zeros((n, 2)) if self.u is None else self.u
        self.de = np.zeros((n, 2))

    def act(self, obs, info):
        self.de[self.step_index] = obs[2:4]
        self.step_index += 1
        return self.u[self.step_index - 1]

    def end_trial(self, obs, info):
        self.u = self.u + self.GAIN * self.de
        super().end_trial(obs, info)


def make():
    """feedback + DOB through a factory (test plugin)"""
    from baselines import ZeroFeedforward
    return ZeroFeedforward()
'''
PYPROJECT = '''
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"
[project]
name = "dolc-demo-plugin"
version = "0.0.1"
[project.entry-points."dolc_gym.methods"]
plugin_ff = "dolc_demo_plugin:make"
[tool.setuptools]
packages = ["dolc_demo_plugin"]
'''


@pytest.fixture(scope="module")
def plugin(tmp_path_factory):
    src = tmp_path_factory.mktemp("src")
    (src / "dolc_demo_plugin").mkdir()
    (src / "dolc_demo_plugin" / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    (src / "pyproject.toml").write_text(textwrap.dedent(PYPROJECT))
    target = tmp_path_factory.mktemp("site")
    p = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                        "--no-index", "--target", str(target), str(src)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return target


def _run(plugin_dir, *args, cwd=None):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), str(ROOT)])}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=600, env=env,
                          cwd=cwd or ROOT)


def test_a_plugin_and_a_module_path_run_in_the_benchmark(plugin, tmp_path):
    script = ("import sys\nfrom bench.methods import METHODS\nassert 'plugin_ff' in METHODS, list(METHODS)\n"
              "from bench.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    argv = ["--methods", "plugin_ff,dolc_demo_plugin:Gentle,fb_dob", "--scenarios", "nominal", "--seeds", "2",
            "--trials", "3", "--workers", "1", "--quiet", "--no-plots", "--results-dir", str(tmp_path), "--name", "p"]
    p = _run(plugin, "-c", script, *argv)
    assert p.returncode == 0, p.stderr + p.stdout
    df = pd.read_csv(tmp_path / "p" / "per_trial.csv")
    assert sorted(df["method"].unique()) == ["fb_dob@1kHz", "gentle_ilc@1kHz", "plugin_ff@1kHz"]
    assert set(df["protocol"]) == {"hardware"} and len(df) == 3 * 2 * 3
    by = {m: g.sort_values(["seed", "trial"]) for m, g in df.groupby("method")}
    # the factory's feedback + DOB is the built-in one, number for number; the learner learns
    assert by["plugin_ff@1kHz"]["cartesian_rms_m"].tolist() == by["fb_dob@1kHz"]["cartesian_rms_m"].tolist()
    g = by["gentle_ilc@1kHz"].query("seed == 0")["cartesian_rms_m"].tolist()
    assert g[2] < g[0]
    assert (by["gentle_ilc@1kHz"]["executions"] == by["gentle_ilc@1kHz"]["trial"]).all()  # the same ledger

    # editing the plugin's source changes the identity of its units: a resume recomputes them
    init = plugin / "dolc_demo_plugin" / "__init__.py"
    init.write_text(init.read_text().replace("GAIN = 10.0", "GAIN = 20.0"))
    p = _run(plugin, "-c", script, *argv, "--resume")
    assert p.returncode == 0, p.stderr + p.stdout
    again = pd.read_csv(tmp_path / "p" / "per_trial.csv")
    new = again[again["method"] == "gentle_ilc@1kHz"].sort_values(["seed", "trial"])["cartesian_rms_m"].tolist()
    assert new[1:] != by["gentle_ilc@1kHz"]["cartesian_rms_m"].tolist()[1:]  # recomputed with the new gain
    kept = again[again["method"] == "fb_dob@1kHz"].sort_values(["seed", "trial"])["cartesian_rms_m"].tolist()
    assert kept == by["fb_dob@1kHz"]["cartesian_rms_m"].tolist()


def test_bad_method_paths_are_refused_naming_them():
    from bench.methods import resolve_method

    for spec, match in [("no_such_pkg_xyz:thing", "cannot import no_such_pkg_xyz"),
                        ("collections:OrderedDict", "not a baselines.Agent subclass"),
                        ("math:pi", "neither an Agent subclass nor a callable"),
                        ("rlc@", "nothing after '@'")]:
        with pytest.raises(ValueError, match=match):
            resolve_method(spec)


def test_an_sb3_class_path_trains_with_dolc_train(plugin, tmp_path):
    (plugin / "my_algos.py").write_text("from stable_baselines3 import SAC\n\n\nclass MySAC(SAC):\n    pass\n")
    p = _run(plugin, "-m", "train.residual", "--algo", "my_algos:MySAC", "--trials", "1", "--seed", "0",
             "--runs-dir", str(tmp_path), "--override", "policy_kwargs.net_arch=[16,16]", "learning_starts=50",
             "batch_size=32", "--no-progress")
    assert p.returncode == 0, p.stderr + p.stdout
    (run_dir,) = tmp_path.iterdir()
    assert "__my_algos.MySAC__fb_dob__0__" in run_dir.name
    # the run directory loads without importing the user's code (its policy is the built-in SACPolicy)
    from train.agents import ResidualPolicyAgent

    agent = ResidualPolicyAgent.load(run_dir)
    assert agent.algo == "my_algos:MySAC" and type(agent.policy).__name__ == "SACPolicy"
    assert "my_algos" not in sys.modules


def test_the_documented_example_learns():
    import gymnasium as gym

    import dolc_gym
    from baselines import run_trials

    sys.path.insert(0, str(ROOT))
    try:
        from examples.my_controller import LeadILC
    finally:
        sys.path.remove(str(ROOT))
    assert len((ROOT / "examples" / "my_controller.py").read_text().splitlines()) < 40
    rms = [m["cartesian_rms_m"] for m in run_trials(gym.make(dolc_gym.ENV_ID), LeadILC(), 5, seed=0).metrics]
    assert all(b < a for a, b in zip(rms, rms[1:])) and rms[-1] < 0.3 * rms[0]

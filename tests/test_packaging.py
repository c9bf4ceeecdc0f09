"""Packaging and Gymnasium conventions: registration, TimeLimit, entry points, metadata files."""

import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeAwareObservation

import dolc_gym
from dolc_gym.envs import TwoLinkDOBEnv, TwoLinkDOBVectorEnv
from dolc_gym.registration import DEFAULT_MAX_EPISODE_STEPS, make_vector_env, trial_steps

ROOT = Path(__file__).resolve().parents[1]
ZERO = np.zeros(2)


def episode_lengths(env, n_episodes, seed=0):
    """Step ``env`` with zero torque for ``n_episodes``; return (steps, last info, truncated) per episode."""
    out = []
    env.reset(seed=seed)
    for _ in range(n_episodes):
        k = 0
        while True:
            _, _, terminated, truncated, info = env.step(ZERO)
            k += 1
            if terminated or truncated:
                out.append((k, info, truncated))
                break
        env.reset()
    return out


def run(*args, **kw):
    """Run a command in a subprocess from the repository root; return the completed process."""
    return subprocess.run(list(args), cwd=ROOT, capture_output=True, text=True, timeout=300, **kw)


# ---------------------------------------------------------------- registration and TimeLimit
def test_the_made_env_is_limited_to_its_own_trial():
    """The registration names no limit; gym.make's env carries a TimeLimit of its own trial (2000 steps
    by default), which is env.spec.max_episode_steps."""
    assert gym.spec(dolc_gym.ENV_ID).max_episode_steps is None
    assert TwoLinkDOBEnv().steps_per_trial == 2000 == trial_steps() == DEFAULT_MAX_EPISODE_STEPS
    env = gym.make(dolc_gym.ENV_ID)
    assert env.spec.max_episode_steps == 2000
    limits = [w for w in _wrappers(env) if isinstance(w, gym.wrappers.TimeLimit)]
    assert len(limits) == 1 and limits[0]._max_episode_steps == 2000


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


@pytest.mark.parametrize("normalize_time", [False, True])
def test_time_aware_observation_on_gym_make(normalize_time):
    env = TimeAwareObservation(gym.make(dolc_gym.ENV_ID), normalize_time=normalize_time)
    assert env.observation_space.shape == (15,)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (15,) and obs[-1] == 0
    k = 0
    while True:
        obs, _, terminated, truncated, info = env.step(ZERO)
        k += 1
        if terminated or truncated:
            break
    assert (k, truncated, terminated) == (2000, True, False)
    assert "trial_metrics" in info
    assert obs[-1] == (1.0 if normalize_time else 2000)


def test_frame_skip_10_runs_exactly_200_steps_per_episode_through_gym_make():
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10)
    for k, info, truncated in episode_lengths(env, 3):
        # the env ends the trial itself (trial_metrics); the registered TimeLimit (2000) never fires
        assert (k, truncated) == (200, True) and "trial_metrics" in info


def test_make_env_fits_the_time_limit_to_the_trial():
    env = dolc_gym.make_env(frame_skip=10)
    assert env.spec.max_episode_steps == 200 == trial_steps(frame_skip=10)
    assert [k for k, _, _ in episode_lengths(env, 2)] == [200, 200]
    tenv = TimeAwareObservation(dolc_gym.make_env(frame_skip=10), normalize_time=True)
    tenv.reset(seed=0)
    times = [tenv.step(ZERO)[0][-1] for _ in range(200)]
    assert times[-1] == 1.0 and times[99] == pytest.approx(0.5)
    # the spec recreates the same env and limit
    again = gym.make(env.spec)
    assert again.spec.max_episode_steps == 200 and again.unwrapped.frame_skip == 10
    # an explicit limit wins
    assert dolc_gym.make_env(max_episode_steps=50, frame_skip=10).spec.max_episode_steps == 50


def test_longer_trials_are_limited_to_their_own_length():
    """gym.make fits the TimeLimit to the trial the kwargs describe; an explicit max_episode_steps wins."""
    kw = dict(period_s=4.0, frame_skip=2)  # 2000 agent steps
    assert [k for k, _, _ in episode_lengths(gym.make(dolc_gym.ENV_ID, **kw), 1)] == [2000]
    kw = dict(period_s=4.0)  # 4000 agent steps
    env = gym.make(dolc_gym.ENV_ID, **kw)
    assert env.spec.max_episode_steps == 4000
    (k, info, truncated), = episode_lengths(env, 1)
    assert (k, truncated) == (4000, True) and "trial_metrics" in info
    assert dolc_gym.make_env(**kw).spec.max_episode_steps == 4000
    (k, info, truncated), = episode_lengths(gym.make(dolc_gym.ENV_ID, max_episode_steps=1500, **kw), 1)
    assert (k, truncated) == (1500, True) and "trial_metrics" not in info  # the user's shorter limit cuts it


def test_vector_entry_point_accepts_the_registered_limit():
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", frame_skip=10)
    assert isinstance(venv.unwrapped, TwoLinkDOBVectorEnv)
    venv.reset(seed=0)
    for k in range(200):
        _, _, terminated, truncated, _ = venv.step(np.zeros((2, 2)))
        assert not terminated.any() and truncated.all() == (k == 199)
    venv.close()
    for ok in (None, -1, DEFAULT_MAX_EPISODE_STEPS, 200, 10_000):
        make_vector_env(num_envs=1, frame_skip=10, max_episode_steps=ok).close()
    with pytest.raises(ValueError, match="cannot truncate"):
        gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", frame_skip=10,
                     max_episode_steps=100)
    sync = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="sync", frame_skip=10)
    sync.reset(seed=0)
    ends = [sync.step(np.zeros((2, 2)))[3].all() for _ in range(200)]
    assert ends.index(True) == 199
    sync.close()


def test_string_form_registers_without_import_in_a_fresh_interpreter():
    code = (
        "import sys, gymnasium as gym, numpy as np\n"
        "assert 'dolc_gym' not in sys.modules\n"
        "env = gym.make('dolc_gym:dolc_gym/TwoLinkDOB-v0', frame_skip=100)\n"
        "assert 'dolc_gym' in sys.modules and env.spec.max_episode_steps == 20\n"
        "env.reset(seed=0)\n"
        "n = 0\n"
        "while not any(env.step(np.zeros(2))[2:4]):\n"
        "    n += 1\n"
        "print('steps', n + 1)\n"
    )
    p = run(sys.executable, "-c", code)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["steps", "20"]


# ---------------------------------------------------------------- entry points
def test_python_m_dolc_gym_checks_the_env_alone():
    p = run(sys.executable, "-m", "dolc_gym", "--help")
    assert p.returncode == 0, p.stderr
    assert "--seed" in p.stdout and "--version" in p.stdout
    p = run(sys.executable, "-m", "dolc_gym", "--version")
    assert (p.returncode, p.stdout.strip()) == (0, f"python -m dolc_gym {dolc_gym.__version__}")


#: what the env package must work without (the `report` and `rl` extras, plotting)
_EXTRAS_ONLY = ("pandas", "torch", "tabulate", "tqdm", "threadpoolctl", "matplotlib",
                "stable_baselines3", "yaml", "ray")


def test_core_dependencies_are_the_env_alone():
    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    names = {re.split(r"[<>=!~ \[]", d, maxsplit=1)[0].lower() for d in deps}
    assert names == {"gymnasium", "numpy", "scipy", "numba", "pillow"}


def test_env_and_learners_run_with_no_extra_importable():
    """With every extra's package made unimportable, the env steps, the vector env runs and a learner
    learns: the env package and baselines import nothing of the results layer or RL stack."""
    code = (
        "import sys, importlib.abc\n"
        f"BLOCK = {_EXTRAS_ONLY!r}\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in BLOCK:\n"
        "            raise ModuleNotFoundError(f'blocked: {name}')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import gymnasium as gym, numpy as np, dolc_gym\n"
        "from baselines import RepetitiveLearningController, run_trials\n"
        "env = gym.make(dolc_gym.ENV_ID)\n"
        "log = run_trials(env, RepetitiveLearningController(), 2, seed=0)\n"
        "venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode='vector_entry_point')\n"
        "venv.reset(seed=0); venv.step(np.zeros((2, 2)))\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in BLOCK or m.startswith('dolc_gym.results'))\n"
        "print('rms', *[round(1e3 * m['cartesian_rms_m'], 1) for m in log.metrics], 'loaded', bad)\n"
    )
    p = run(sys.executable, "-c", code)
    assert p.returncode == 0, p.stderr
    words = p.stdout.split()
    assert words[0] == "rms" and float(words[2]) < float(words[1]), p.stdout  # the learner learnt
    assert p.stdout.strip().endswith("loaded []"), p.stdout


def test_dolc_demo_version(capsys):
    from bench.demo import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"dolc-demo {dolc_gym.__version__}"
    script = Path(sys.executable).with_name("dolc-demo")
    if not os.access(script, os.X_OK):
        pytest.skip("the dolc-demo console script is not installed next to this interpreter")
    p = run(str(script), "--version")
    assert (p.returncode, p.stdout.strip()) == (0, f"dolc-demo {dolc_gym.__version__}")


# ---------------------------------------------------------------- metadata and wheel contents
def test_license_and_citation():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "Copyright (c) 2026 The dolc_gym authors" in text
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert {"cff-version", "title", "preferred-citation", "authors", "message"} <= set(cff)
    assert cff["cff-version"] == "1.2.0" and cff["version"] == dolc_gym.__version__
    pref = cff["preferred-citation"]
    assert {"type", "title", "authors"} <= set(pref)
    assert pref["title"].startswith("Repetitive Learning Method for Trajectory Control")


def test_changelog_and_py_typed():
    text = (ROOT / "CHANGELOG.md").read_text()
    assert "## [Unreleased]" in text and f"## [{dolc_gym.__version__}]" in text
    assert (Path(dolc_gym.__file__).parent / "py.typed").is_file()


def test_wheel_packages_are_exactly_the_project_packages():
    tomllib = pytest.importorskip("tomllib")
    setuptools = pytest.importorskip("setuptools")
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    find = cfg["packages"]["find"]
    assert find.get("namespaces") is False
    found = setuptools.find_packages(str(ROOT), include=find["include"])
    assert {p.split(".")[0] for p in found} == {"dolc_gym", "baselines", "train", "bench"}
    assert "dolc_gym.envs" in found and "benchmarks" not in found and "tests" not in found
    assert "py.typed" in cfg["package-data"]["dolc_gym"]


@pytest.mark.parametrize("module, prog", [("bench", "dolc-bench"), ("bench.atlas", "dolc-atlas"),
                                          ("bench.reproduce", "dolc-reproduce"), ("train.residual", "dolc-train"),
                                          ("train.evaluate", "dolc-evaluate")])
def test_every_command_has_version(module, prog):
    """Every console script answers --version with its name and the package version."""
    import subprocess
    import sys

    import dolc_gym

    out = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == f"{prog} {dolc_gym.__version__}"


@pytest.mark.slow
def test_pip_install_without_extras_is_the_env_alone(tmp_path):
    """A fresh venv, ``pip install .``: the env imports and steps; pandas, matplotlib, torch are absent."""
    venv = tmp_path / "venv"
    assert subprocess.run([sys.executable, "-m", "venv", str(venv)], timeout=300).returncode == 0
    py = venv / "bin" / "python"
    p = subprocess.run([str(py), "-m", "pip", "install", "-q", str(ROOT)], capture_output=True, text=True,
                       timeout=1800, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    code = ("import importlib.util as u, numpy as np, gymnasium as gym, dolc_gym\n"
            "print('absent', *[m for m in ('pandas', 'matplotlib', 'torch') if u.find_spec(m) is None])\n"
            "env = gym.make(dolc_gym.ENV_ID); env.reset(seed=0)\n"
            "print('reward', env.step(np.zeros(2))[1] < 0)\n")
    p = subprocess.run([str(py), "-c", code], capture_output=True, text=True, timeout=1800, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split("\n")[:2] == ["absent pandas matplotlib torch", "reward True"], p.stdout

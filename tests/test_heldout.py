"""Issue 21 item 3: the SB3 methods on every task and under ``reference_shift``, and held-out tasks.

A residual trained on one task is evaluated (``dolc-bench --methods pretrained``) on the benchmark
track's task, not on its own; the run directory records the task(s) it was trained on, and the
``pretrained`` rows carry them (``trained_on``).
"""

import math

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import yaml

pytest.importorskip("stable_baselines3")

import dolc_gym  # noqa: E402
from baselines import run_trials  # noqa: E402
from baselines.simple import ZeroFeedforward  # noqa: E402
from bench.methods import resolve_method, run_unit  # noqa: E402
from bench.rl import trained_on  # noqa: E402
from train.residual import TrainArgs, make_training_env, parse_args, resolve_config, train_run  # noqa: E402
from train.wrappers import zoo_residual_wrapper  # noqa: E402

#: A tiny PPO: one update per trial of the circle, small nets.
TINY = ["policy_kwargs.net_arch=[16,16]", "n_steps=100", "batch_size=50", "n_epochs=1"]


def _train(tmp_path, trials=1, **kw):
    return train_run(TrainArgs(algo="ppo", trials=trials, seed=0, runs_dir=str(tmp_path / "runs"), progress=False,
                               greedy=False, override=list(TINY), **kw))


def _reference_sequence(n, **env_kw):
    """Task label and samples of the first ``n`` trials of seed 0 in a plain env."""
    env = dolc_gym.make_env(frame_skip=10, **env_kw)
    out = []
    for k in range(n):
        _, info = env.reset(seed=0) if k == 0 else env.reset()
        out.append((info["task"], info["steps_per_trial"] * 10))
    env.close()
    return out


def test_the_training_env_plays_the_named_task_and_zero_residual_is_feedback_dob_there():
    """env.task reaches the residual env: figure8's 3 s trial (300 agent steps), and a zero residual
    over it is feedback + DOB on figure8 bit for bit."""
    args = TrainArgs(algo="ppo", env={"task": "figure8"})
    vec = make_training_env(args, resolve_config(args))
    assert vec.get_attr("steps_per_trial") == [300]
    vec.seed(0)
    vec.reset()
    for _ in range(300):
        _, _, dones, infos = vec.step(np.zeros((1, 2), np.float32))
    assert dones[0] and "trial_metrics" in infos[0]
    got = infos[0]["trial_metrics"]
    vec.close()
    env = dolc_gym.make_env(task="figure8", frame_skip=10)
    want = run_trials(env, ZeroFeedforward(), 1, seed=0).metrics[0]
    assert got["n_samples"] == want["n_samples"] == 3000
    assert got["cartesian_rms_m"] == want["cartesian_rms_m"]


def test_bench_sb3_methods_train_on_the_track_task():
    """The bench passed no task to training (figure8 and pick_place gave the circle's numbers): now an SB3
    method's trials are the track's task's (pick_place's period, not the circle's 2 s)."""
    task = {"task": "pick_place", "task_kwargs": {}}
    res = run_unit(resolve_method("ppo_residual"), "nominal", [0], 1, task, {})
    period = dolc_gym.make_env(frame_skip=10, **task).unwrapped.settings.task.period_s
    assert period != 2.0
    assert res[0][0]["n_samples"] == round(period / 1e-3)


def test_run_dir_records_the_training_task_and_pretrained_plays_the_track_task(tmp_path):
    """config.yaml and summary.json name the task trained on; ``pretrained`` evaluates on the track's task
    (the circle where the track names none, rose on a rose track), each row saying what it was trained on."""
    run = _train(tmp_path, env={"task": "figure8"})
    cfg = yaml.safe_load((run.run_dir / "config.yaml").read_text())
    assert cfg["tasks"] == ["figure8"] and cfg["env_kwargs"]["task"] == "figure8"
    assert trained_on(cfg) == "figure8|nominal"
    assert '"tasks": [\n  "figure8"\n ]' in (run.run_dir / "summary.json").read_text()
    opts = {"pretrained": str(run.run_dir)}
    circle = run_unit(resolve_method("pretrained"), "nominal", [0], 1, {}, opts)[0][0]
    rose = run_unit(resolve_method("pretrained"), "nominal", [0], 1, {"task": "rose", "task_kwargs": {}}, opts)[0][0]
    assert circle["n_samples"] == 2000 and rose["n_samples"] == 5000
    assert circle["trained_on"] == rose["trained_on"] == "figure8|nominal"
    assert all(math.isfinite(m["cartesian_rms_m"]) for m in (circle, rose))
    # a run directory from before tasks had names: the task comes from its env settings
    del cfg["tasks"]
    assert trained_on(cfg) == "figure8|nominal"
    cfg["env_kwargs"] = {"frame_skip": 10, "scenario": "reference_shift"}
    assert trained_on({**cfg, "scenario": "reference_shift"}) == "circle|reference_shift"


def test_dolc_train_task_flags_set_the_env_task():
    args = parse_args(["--algo", "ppo", "--task", "rose", "--task-kwargs", '{"petals": 5}'])
    assert args.env == {"task": "rose", "task_kwargs": {"petals": 5}}
    assert resolve_config(args)["env"]["task_kwargs"] == {"petals": 5}
    from dolc_gym.cli import UsageError

    with pytest.raises(UsageError, match="a JSON object"):
        parse_args(["--task-kwargs", "[1, 2]"])


def test_parallel_envs_under_reference_shift_play_the_shared_reference_sequence(tmp_path):
    """n_envs = 2 (separate envs, each its own reference) under reference_shift: trial k of the run is trial k
    of the seeded sequence, with that trial's reference and length."""
    args = TrainArgs(algo="ppo", trials=4, seed=0, runs_dir=str(tmp_path / "runs"), progress=False, greedy=False,
                     scenario="reference_shift", override=[*TINY, "n_envs=2"])
    run = train_run(args)
    seq = _reference_sequence(4, scenario="reference_shift")
    assert len({label for label, _ in seq}) == 4  # four different references
    assert [m["n_samples"] for m in run.log.metrics] == [n for _, n in seq]
    assert len(set(n for _, n in seq)) > 1  # ... of different lengths


def test_native_arms_under_reference_shift_is_refused_naming_the_setting(tmp_path):
    with pytest.raises(ValueError, match=r"native_arms=4 with scenario 'reference_shift'.*n_envs"):
        train_run(TrainArgs(algo="ppo", trials=4, scenario="reference_shift", native_arms=4, progress=False,
                            runs_dir=str(tmp_path)))
    assert not (tmp_path).joinpath("runs").exists() and not any(tmp_path.iterdir())


def test_zoo_wrapper_refuses_a_time_limit_that_cuts_the_trial():
    """A zoo config with a 2000-step TimeLimit (max_episode_steps: 2000 in its env_kwargs) would cut rose at 1 kHz
    (5000 steps) at 2 s; the wrapper says which setting fixes it, and accepts it; without one the env's own trial
    limit fits."""
    env = gym.make(dolc_gym.ENV_ID, task="rose", max_episode_steps=2000, disable_env_checker=True)
    with pytest.raises(ValueError, match="max_episode_steps: 5000"):
        zoo_residual_wrapper(env)
    ok = zoo_residual_wrapper(gym.make(dolc_gym.ENV_ID, task="rose", max_episode_steps=5000,
                                       disable_env_checker=True))
    assert ok.unwrapped.steps_per_trial == 5000
    zoo_residual_wrapper(gym.make(dolc_gym.ENV_ID, task="rose", frame_skip=10, disable_env_checker=True))
    assert zoo_residual_wrapper(gym.make(dolc_gym.ENV_ID, task="rose", disable_env_checker=True)).unwrapped.steps_per_trial == 5000


@pytest.mark.slow
def test_a_residual_trained_on_the_circle_is_evaluated_on_held_out_tasks(tmp_path):
    """Train a tiny residual on the circle (a few hundred steps), evaluate it with dolc-bench's pretrained
    method on figure8 and joint_multisine: the rows carry the held-out task, finite errors, and trained_on."""
    from bench.cli import main

    run = _train(tmp_path, trials=2)
    assert main(["--methods", "pretrained,fb_dob", "--pretrained", str(run.run_dir), "--tasks",
                 "figure8,joint_multisine", "--scenarios", "nominal", "--seeds", "1", "--trials", "2", "--workers",
                 "1", "--quiet", "--no-plots", "--results-dir", str(tmp_path), "--name", "heldout"]) == 0
    df = pd.read_csv(tmp_path / "heldout" / "per_trial.csv")
    pre = df[df["method"].str.startswith("pretrained")]
    assert sorted(pre["task"].unique()) == ["figure8", "joint_multisine"]
    assert len(pre) == 4 and np.isfinite(pre["cartesian_rms_m"]).all() and (pre["cartesian_rms_m"] < 0.2).all()
    assert (pre["trained_on"] == "circle|nominal").all()
    assert df.loc[~df.index.isin(pre.index), "trained_on"].isna().all()
    assert "was trained on: circle|nominal" in (tmp_path / "heldout" / "table.md").read_text()
    # frozen and deterministic on a repeating task: every trial the same
    for _, g in pre.groupby("task"):
        assert g["cartesian_rms_m"].nunique() == 1


def test_zoo_wrapper_pins_torch_to_one_thread(monkeypatch, caplog):
    """The zoo's process gets dolc-train's thread setting (torch on 1 thread) from the wrapper, said once
    (train.wrappers' logger: on stderr unless the application configured logging), unless OMP_NUM_THREADS is set."""
    import logging

    import torch

    import train.wrappers as W

    caplog.set_level(logging.INFO, logger="train")
    before = torch.get_num_threads()
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(W, "_ZOO_PINNED", False)
    torch.set_num_threads(2)
    try:
        zoo_residual_wrapper(gym.make(dolc_gym.ENV_ID, disable_env_checker=True))
        assert torch.get_num_threads() == 1
        zoo_residual_wrapper(gym.make(dolc_gym.ENV_ID, disable_env_checker=True))
        assert [r.name for r in caplog.records if "torch pinned to 1 thread" in r.getMessage()] == ["train.wrappers"]
        monkeypatch.setattr(W, "_ZOO_PINNED", False)
        monkeypatch.setenv("OMP_NUM_THREADS", "2")
        torch.set_num_threads(2)
        zoo_residual_wrapper(gym.make(dolc_gym.ENV_ID, disable_env_checker=True))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)

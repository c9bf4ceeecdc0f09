"""The task suite in the env and the benchmark (issue 21): tasks chosen by setting, references that
change between trials, learners that follow them, and the suite's aggregate view."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import dolc_gym
from baselines import controller
from baselines.agent import resample_memory
from baselines.runner import run_trials, run_trials_vector
from bench.cli import main as bench_main
from dolc_gym.physics import forward_kinematics
from dolc_gym.sim import SimSettings
from dolc_gym.task import TASKS, make_task

FIXED_TASKS = list(TASKS)


@pytest.mark.parametrize("name", FIXED_TASKS)
def test_a_task_by_name_sets_the_reference_and_the_trial_length(name):
    env = dolc_gym.make_env(task=name, record=True)
    task = make_task(name)
    _, info = env.reset(seed=0)
    n = round(task.period_s / 1e-3)
    assert info["steps_per_trial"] == n == env.spec.max_episode_steps
    assert info["period_s"] == task.period_s and info["task"] == task.label
    ref = env.unwrapped.reference
    # the env's reference is the task's, sample for sample, and its tip path is FK of its joint path
    q, dq, _ = task.joint(dolc_gym.ArmParams(), np.arange(n + 1) * 1e-3)
    np.testing.assert_array_equal(ref["q_d"], q)
    np.testing.assert_array_equal(ref["dq_d"], dq)
    np.testing.assert_allclose(forward_kinematics(dolc_gym.ArmParams(), ref["q_d"]), ref["x_d"], atol=1e-12)
    # the settings round-trip through their JSON form
    st = env.unwrapped.settings
    assert SimSettings.build(**json.loads(json.dumps(st.to_dict()))).task == st.task


def test_the_circle_keywords_belong_to_the_circle():
    with pytest.raises(ValueError, match="radius_m"):
        SimSettings.build(task="pick_place", radius_m=0.3)
    with pytest.raises(ValueError, match="petals"):
        SimSettings.build(task="rose", task_kwargs={"petals": 1})
    with pytest.raises(ValueError, match="unknown task"):
        SimSettings.build(task="spiral")
    with pytest.raises(TypeError, match="task_kwargs"):
        SimSettings.build(task="rose", task_kwargs=[("petals", 3)])
    # the flat keywords still set the circle, and a period given other than the circle's reaches figure8
    assert SimSettings.build(radius_m=0.2).task.radius_m == 0.2
    assert SimSettings.build(task="figure8", period_s=4.0).task.period_s == 4.0


@pytest.mark.parametrize("name", FIXED_TASKS)
def test_the_papers_law_improves_over_trials_on_every_task(name):
    """Eq. (16) with the paper's gains Kl = 20 and the default DOB, six trials of each fixed task."""
    env = dolc_gym.make_env(task=name)
    rms = [m["cartesian_rms_m"] for m in run_trials(env, controller("rlc").build(env), 6, seed=0).metrics]
    assert all(b < a for a, b in zip(rms, rms[1:])), rms
    assert rms[-1] < 0.5 * rms[0], rms


def _shift_sequence(agent_name, seed, n=5, frame_skip=1):
    env = dolc_gym.make_env(scenario="reference_shift", frame_skip=frame_skip)
    agent = controller(agent_name).build(env)
    draws = []
    obs, info = env.reset(seed=seed)
    for k in range(n):
        if k:
            obs, info = env.reset()
        draws.append((info["drawn"]["reference_shift"], info["steps_per_trial"] * frame_skip, info["period_s"]))
        agent.begin_trial(info)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(agent.act(obs, info))
            done = term or trunc
        agent.end_trial(obs, info)
    return draws


def test_reference_shift_gives_every_method_the_same_references():
    a = _shift_sequence("fb_dob", 3)
    b = _shift_sequence("rlc", 3)
    assert a == b
    assert _shift_sequence("fb_dob", 4) != a
    base = make_task("circle")
    for drawn, steps, period in a:
        assert steps == round(period / 1e-3)  # the trial length follows the period
        assert 0.8 * base.period_s - 1e-3 <= period <= 1.2 * base.period_s + 1e-3
        assert 0.8 * base.radius_m <= drawn["radius_m"] <= 1.2 * base.radius_m
        assert all(abs(c - c0) <= 0.05 for c, c0 in zip(drawn["centre_m"], base.centre_m))
    assert len({s for _, s, _ in a}) > 1  # the length does change
    # the same references at the RL rate (periods in whole 10 ms steps)
    assert _shift_sequence("fb_dob", 3, frame_skip=10) == a
    with pytest.raises(ValueError, match="period_step_s"):
        SimSettings.build(scenario="reference_shift", frame_skip=20)


def test_resample_memory_interpolates_a_periodic_memory_over_the_phase():
    m, n = 200, 260
    phase = np.arange(m) / m
    mem = np.stack([np.sin(2 * np.pi * phase), np.cos(4 * np.pi * phase)], axis=-1)
    out = resample_memory(mem, n)
    s = np.arange(n) / n
    # linear interpolation of a smooth signal: error below h^2 max|f''| / 8 with h = 1/m
    np.testing.assert_allclose(out[:, 0], np.sin(2 * np.pi * s), atol=(2 * np.pi) ** 2 / (8 * m * m) + 1e-12)
    np.testing.assert_allclose(out[:, 1], np.cos(4 * np.pi * s), atol=(4 * np.pi) ** 2 / (8 * m * m) + 1e-12)
    assert resample_memory(np.stack([mem, 2 * mem]), n).shape == (2, n, 2)
    assert resample_memory(mem, m) is mem


@pytest.mark.parametrize("name", ["rlc", "ilc_pd_q", "ilc_norm_opt"])
def test_learners_resample_their_memory_when_the_reference_changes(name):
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=1, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", scenario="reference_shift")
    agent = controller(name).build(venv)
    logs = run_trials_vector(venv, agent, 4, seed=0)
    assert agent.memory.shape == (1, agent.timing.steps_per_trial, 2)
    rms = [m["cartesian_rms_m"] for m in logs[0].metrics]
    assert np.all(np.isfinite(rms)) and rms[-1] < rms[0]


@pytest.mark.parametrize("name", ["nominal_ff", "oracle"])
def test_a_reference_built_in_refuses_a_changed_one(name):
    env = dolc_gym.make_env(scenario="reference_shift", protocol="sim")
    with pytest.raises(ValueError, match="cannot follow a changed one"):
        run_trials(env, controller(name).build(env), 3, seed=0)


def test_a_checkpoint_from_one_task_is_refused_on_another(tmp_path):
    env = dolc_gym.make_env()
    agent = controller("rlc").build(env)
    run_trials(env, agent, 1, seed=0)
    path = agent.save(tmp_path / "rlc.npz")
    loaded = type(agent).load(path)
    other = dolc_gym.make_env(task="figure8")
    with pytest.raises(ValueError, match="steps_per_trial|period_s|task"):
        run_trials(other, loaded, 1, seed=0)


def test_the_vector_env_refuses_a_changing_reference_for_several_arms():
    with pytest.raises(ValueError, match="num_envs=1"):
        gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", scenario="reference_shift")


def test_bench_runs_tasks_as_tracks_with_a_suite_view(tmp_path, capsys):
    argv = ["--methods", "fb_dob,rlc", "--tasks", "circle,figure8", "--scenarios", "nominal,reference_shift",
            "--seeds", "2", "--trials", "2", "--no-plots", "--quiet", "--workers", "1", "--results-dir", str(tmp_path),
            "--name", "s"]
    assert bench_main(argv) == 0
    out = tmp_path / "s"
    df = pd.read_csv(out / "per_trial.csv")
    assert set(zip(df["task"], df["scenario"])) == {("circle", "nominal"), ("circle", "reference_shift"),
                                                    ("figure8", "nominal"), ("figure8", "reference_shift")}
    assert len(df) == 2 * 4 * 2 * 2
    # units of the paper's circle keep the names they had before tasks; the others carry the task
    names = sorted(p.name for p in (out / "units").iterdir())
    assert "fb_dob_at_1kHz__nominal__seed0.json" in names
    assert any(n.startswith("fb_dob_at_1kHz__figure8_nominal__seed0") for n in names), names
    # under reference_shift every method met the same trials: fb_dob (no memory) differs across trials
    shift = df[(df["scenario"] == "reference_shift") & (df["method"].str.startswith("fb_dob"))]
    assert shift.groupby(["task", "seed"])["cartesian_rms_m"].nunique().min() == 2
    suite = json.loads((out / "suite.json").read_text())
    assert suite["baseline"] == "fb_dob@1kHz" and set(suite["score"]) == {"rlc@1kHz"}
    assert "Task suite" in (out / "report.html").read_text() and (out / "suite.md").is_file()
    # a resume recomputes nothing
    assert bench_main(argv + ["--resume"]) == 0


@pytest.mark.parametrize("argv, message", [
    (["--tasks", "spiral"], "unknown task"),
    (["--tasks", "circle", "--task-kwargs", '{"rose": {"petals": 4}}'], "does not list"),
    (["--tasks", "rose", "--task-kwargs", '{"rose": {"petals": 1}}'], "petals"),
    (["--tasks", "circle", "--task-kwargs", '{"circle": {"radius_m": 0.9}}'], "radius_m"),
    (["--tasks", "rose", "--task-kwargs", "[1]"], "JSON object"),
])
def test_bench_refuses_bad_tasks_naming_them(argv, message, capsys, tmp_path):
    assert bench_main(argv + ["--results-dir", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_bench_list_prints_every_task_with_its_torque_peaks(capsys):
    assert bench_main(["--list"]) == 0
    out = capsys.readouterr().out
    for name in TASKS:
        line = next(ln for ln in out.splitlines() if ln.startswith(f"- `{name}`"))
        assert "peak |tau|" in line and "N m" in line


def _frame(rms, clipped=()):
    """Per-trial rows of trial 1 from ``{(method, task, seed): rms_m}``; ``clipped`` keys had a clipped step."""
    rows = [{"method": m, "task": t, "scenario": "nominal", "seed": s, "trial": 1, "executions": 1,
             "cartesian_rms_m": v, "ff_saturated_steps": int((m, t, s) in clipped)} for (m, t, s), v in rms.items()]
    from dolc_gym.results.report import per_trial_frame

    return per_trial_frame(rows)


def test_suite_scores_profiles_and_improvement_by_hand():
    from dolc_gym.results.suite import suite_summary

    rms = {}
    for t in ("circle", "rose"):
        for s in range(4):
            rms["fb_dob@1kHz", t, s] = 10e-3
            rms["a@1kHz", t, s] = 5e-3  # removes half the baseline's error: score 0.5
            rms["b@1kHz", t, s] = 2e-3 if t == "circle" else 0.5e-3  # 0.8 on circle, 0.95 on rose
    out = suite_summary(_frame(rms, clipped={("a@1kHz", "rose", 2)}))
    assert out["limited_seeds"]["a@1kHz"] == [0, 1] and out["limited_seeds"]["b@1kHz"] == [0, 0]
    from dolc_gym.results.suite import suite_parts

    per_track = suite_parts(out)[0][1]
    assert per_track[1]["a@1kHz"].endswith(" †") and not per_track[0]["a@1kHz"].endswith("†")
    assert out["baseline"] == "fb_dob@1kHz" and out["trial"] == 1
    assert out["score"]["a@1kHz"]["iqm"] == pytest.approx(0.5)
    assert out["score"]["a@1kHz"]["ci_low"] == pytest.approx(0.5)
    # IQM of four 0.8s and four 0.95s: the middle half is two of each
    assert out["score"]["b@1kHz"]["iqm"] == pytest.approx(0.875)
    assert out["p_improvement"]["b@1kHz"]["a@1kHz"] == pytest.approx(1.0)
    assert out["p_improvement"]["a@1kHz"]["b@1kHz"] == pytest.approx(0.0)
    prof = out["profile"]["b@1kHz"]
    th = np.asarray(prof["thresholds_m"])
    frac = np.asarray(prof["fraction"])
    # half the runs (rose) at 0.5 mm, the other half (circle) at 2 mm
    assert np.all(frac[th < 0.5e-3] == 0) and np.all(frac[(th > 0.5e-3) & (th < 2e-3)] == 0.5)
    assert np.all(frac[th > 2e-3] == 1)

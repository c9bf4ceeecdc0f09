"""dolc-atlas (bench.atlas) and the convergence prediction (baselines.convergence)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import dolc_gym
from baselines import RepetitiveLearningController
from baselines.convergence import (
    frozen_loops,
    memory_filter_gain,
    predict_rlc,
    sampled_loop,
    theorem1_margin,
    trial_frequencies,
)
from baselines.runner import run_trials_vector
from bench import atlas
from dolc_gym.control import DOBConfig, FeedbackGains
from dolc_gym.physics import ArmParams
from dolc_gym.sim import PAPER_LITERAL_LIMITS
from dolc_gym.task import CircleTask

ATLAS_COLUMNS = {
    "config", "learner", "kl", "dob_cutoff_hz", "memory_filter_hz", "payload_kg", "sensor_noise", "sim_dt",
    "reset_mode", "time_law", "rms_first_mm", "rms_final_mm", "best_mm", "best_trial", "first_diverging_trial",
    "first_terminated_trial", "growth", "growth_window", "n_terminated", "n_memory_restored", "ff_saturated_steps",
    "observed", "pred_growth", "pred_growth_mean", "pred_peak_hz", "pred_loop_radius", "predicted", "agree",
    "decidable", "dominant_hz", "pred_growth_at_dominant",
}


def _vec(num, **kw):
    return gym.make_vec(dolc_gym.ENV_ID, num_envs=num, vectorization_mode="vector_entry_point",
                        autoreset_mode="disabled", **PAPER_LITERAL_LIMITS, **kw)


def test_tiny_preset_writes_the_atlas(tmp_path):
    out = tmp_path / "tiny"
    assert atlas.main(["--preset", "tiny", "--out", str(out), "--quiet"]) == 0
    for name in ("atlas.csv", "per_trial.csv", "heatmap_rlc.png", "growth.png", "summary.md", "config.json"):
        assert (out / name).is_file(), name
    df = pd.read_csv(out / "atlas.csv")
    assert len(df) == 4 and ATLAS_COLUMNS <= set(df.columns)
    assert sorted(zip(df["kl"], df["dob_cutoff_hz"])) == [(20, 50), (20, 100), (500, 50), (500, 100)]
    assert (df["trials"] == 5).all() and (df["ff_saturated_steps"] == 0).all()
    assert len(pd.read_csv(out / "per_trial.csv")) == 4 * 5
    big = df[(df["kl"] == 500) & (df["dob_cutoff_hz"] == 100)].iloc[0]  # the loop with Kl r: unstable in a trial
    assert big["pred_loop_radius"] > 1 and big["observed"] == "diverges" and big["n_terminated"] > 0
    assert df["agree"].all()
    summary = (out / "summary.md").read_text()
    assert "agreement of the prediction with the simulation" in summary and "wall time" in summary
    assert "precision" in summary and "recall" in summary and "measured / predicted" in summary
    meta = json.loads((out / "config.json").read_text())
    assert meta["tool"] == "dolc-atlas" and meta["trials"] == 5 and meta["configurations"] == 4
    calls = meta["divergence_call"]["pred_growth"]  # every configuration agrees: no false alarm, no miss
    assert calls["fp"] == calls["fn"] == 0 and calls["tp"] == int((df["observed"] == "diverges").sum())
    assert sum(b["n"] for b in meta["growth_by_prediction"]) == 4
    assert "versions" in meta["provenance"] and meta["grid"]["blocks"][0]["kl"] == [20.0, 500.0]
    # a second run may replace an atlas folder, but not a foreign one
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    assert atlas.main(["--preset", "tiny", "--out", str(tmp_path / "other"), "--quiet"]) == 2


def test_an_interrupted_atlas_leaves_the_earlier_one_whole(tmp_path, monkeypatch, capsys):
    """Issue 25 item 4: the new atlas is written into a temporary sibling and swapped in at the end; an
    interrupt while it computes leaves the earlier atlas as it was (and no temporary folder)."""
    import bench.atlas.cli as atlas_cli

    out = tmp_path / "a"
    assert atlas.main(["--preset", "tiny", "--out", str(out), "--quiet", "--no-plots"]) == 0
    (out / "notes.txt").write_text("mine")
    before = {f.name: f.read_bytes() for f in out.iterdir()}

    def interrupted(run, args):
        (run["out"] / "failed_slice_0.txt").write_text("half-written")
        raise KeyboardInterrupt

    monkeypatch.setattr(atlas_cli, "simulate", interrupted)
    assert atlas.main(["--preset", "tiny", "--out", str(out), "--quiet", "--no-plots"]) == 130
    assert "keeps what it held before" in capsys.readouterr().err
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]
    monkeypatch.undo()
    assert atlas.main(["--preset", "tiny", "--out", str(out), "--quiet", "--no-plots", "--trials", "3"]) == 0
    assert (out / "notes.txt").read_text() == "mine"  # not an output: kept
    assert json.loads((out / "config.json").read_text())["trials"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]


def test_prediction_agrees_with_simulation(tmp_path):
    """The paper's law with a 20 Hz memory filter converges; Kl = 100 and 200 diverge (paper-literal)."""
    grid = tmp_path / "g.yml"
    grid.write_text("trials: 100\nblocks:\n  - kl: [20]\n    memory_filter_hz: [20]\n  - kl: [100, 200]\n")
    out = tmp_path / "run"
    assert atlas.main(["--grid", str(grid), "--out", str(out), "--workers", "1", "--no-plots", "--no-estimate",
                       "--quiet"]) == 0
    df = pd.read_csv(out / "atlas.csv").set_index("kl")
    conv, div100, div200 = df.loc[20], df.loc[100], df.loc[200]
    assert conv["predicted"] == conv["observed"] == "converges" and conv["pred_growth"] < 1.0
    assert conv["rms_final_mm"] < 0.01 and np.isnan(conv["first_diverging_trial"])
    for row in (div100, div200):
        assert row["predicted"] == row["observed"] == "diverges" and row["agree"]
        assert row["growth"] > 1.1 and np.isfinite(row["first_diverging_trial"])
    assert div200["first_terminated_trial"] <= 100 and div200["n_memory_restored"] == div200["n_terminated"]
    # the growth rate of the dominant (~30 Hz) component is predicted within 15 %
    assert abs(np.log(div100["growth"]) / np.log(div100["pred_growth_at_dominant"]) - 1.0) < 0.15


@pytest.mark.parametrize("noise", [False, True])
def test_sampled_loop_matches_finite_differences(noise):
    """The model's impulse response u -> (e, de) equals a perturbed simulation: sign, one-sample delay, DOB,
    velocity estimator."""
    kw = {"scenario": "sensor_noise", "scenario_params": {"sensor_noise": {"q_std_rad": 0.0}}} if noise else {}
    venv = _vec(3, **kw)
    i0, eps = 500, 1e-3
    obs, _ = venv.reset(seed=0)
    rec = []
    for i in range(i0 + 41):
        a = np.zeros((3, 2))
        if i == i0:
            a[1, 0] = a[2, 1] = eps
        obs, *_ = venv.step(a)
        rec.append(obs[:, 0:4].copy())
    rec = np.array(rec)  # rec[i]: sample i + 1
    sim = (rec[:, 1:] - rec[:, :1]) / eps  # (steps, input joint, e1 e2 de1 de2)
    q, dq, ddq = CircleTask().joint(ArmParams(), np.array([i0 * 1e-3]))
    lm = sampled_loop(ArmParams(), DOBConfig(), FeedbackGains(), 1e-3, q[0], dq[0], ddq[0],
                      velocity_cutoff_hz=200.0 if noise else None)
    h = lm.impulse_response(41)  # (m, outputs, inputs)
    assert np.all(h[0] == 0) and np.all(sim[i0 - 1] == 0)  # u(i) first shows at sample i + 1
    assert h[1, 2, 0] < 0 and h[1, 3, 1] < 0  # more torque, less velocity error
    for m in range(1, 41):
        model, measured = h[m].T, sim[i0 + m - 1]
        assert np.allclose(measured, model, rtol=0.03, atol=0.02 * np.abs(model).max())


def test_theorem1_and_the_sampled_loop():
    w = np.logspace(-2, 4, 400)
    assert np.all(theorem1_margin(1.0, 300.0, 20.0, 20.0, w) > 1.0)  # continuous, ideal DOB: contraction
    loops = frozen_loops(ArmParams(), n_points=12)
    f = trial_frequencies(2.0, 1e-3)
    p = predict_rlc(loops, 20.0, None, f)
    assert p.diverges and 1.03 < p.growth < 1.08 and 15.0 <= p.peak_hz <= 25.0  # measured: 1.053 at ~20 Hz
    assert not predict_rlc(loops, 20.0, 20.0, f).diverges
    assert memory_filter_gain(20.0, 1e-3, [0.0, 20.0])[1] == pytest.approx(0.5, rel=1e-6)


def test_trial_statistics():
    k = np.arange(120)
    rms = np.where(k < 40, 10.0 * 0.8 ** k, 10.0 * 0.8 ** 39 * 1.05 ** (k - 39))
    st = atlas.trial_statistics(rms, np.zeros(120, bool))
    assert st["best_trial"] == 40 and st["growth"] == pytest.approx(1.05, rel=1e-6) and st["observed_diverges"]
    assert st["first_diverging_trial"] == 39 + int(np.ceil(np.log(10) / np.log(1.05))) + 1  # 1-based
    flat = atlas.trial_statistics(np.r_[10.0 * 0.8 ** k[:40], np.full(80, 0.01)], np.zeros(120, bool))
    assert not flat["observed_diverges"] and flat["growth"] == pytest.approx(1.0)
    term = np.zeros(120, bool)
    term[60:] = True
    st = atlas.trial_statistics(rms, term)
    assert st["first_terminated_trial"] == 61 and st["first_diverging_trial"] <= 61 and st["observed_diverges"]


@pytest.mark.parametrize("text, names", [
    ("kll: [20]\n", "'kll'"),
    ("kl: [-1]\n", "kl[0]"),
    ("blocks:\n  - kl: [20]\n  - memory_filter_hz: [fast]\n", "blocks[1]: memory_filter_hz[0]"),
    ("sensor_noise: [2]\n", "sensor_noise"),
    ("learner: [ppo]\n", "learner"),
    ("sim_dt: [0.0003]\n", "sim_dt"),
    ("dob_cutoff_hz: [600]\n", "dob_cutoff_hz"),
    ("kl: [20, 20]\n", "kl lists a value twice"),
    ("trials: 0\nkl: [20]\n", "trials"),
    ("kl: [20\n", "not valid YAML"),
])
def test_bad_grid_file_names_the_key(tmp_path, capsys, text, names):
    grid = tmp_path / "bad.yml"
    grid.write_text(text)
    assert atlas.main(["--grid", str(grid), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert names in err and "bad.yml" in err, err


def test_rlc_per_arm_gains_match_separate_agents():
    kls = np.array([[5.0, 5.0], [30.0, 10.0]])
    venv = _vec(2)
    joint = RepetitiveLearningController(kl=kls, memory_filter_hz=20.0)
    run_trials_vector(venv, joint, 2, seed=0)
    for b in range(2):
        single = RepetitiveLearningController(kl=kls[b], memory_filter_hz=20.0)
        run_trials_vector(_vec(1), single, 2, seed=b)
        assert np.array_equal(single.memory[0], joint.memory[b])
    with pytest.raises(ValueError, match="kl has one pair for each of 2 arms"):
        run_trials_vector(_vec(3), RepetitiveLearningController(kl=kls), 1)


def test_arm_groups_fused_trials_equal_the_step_api_bit_for_bit():
    """The atlas's side-by-side learners (RLC and PD-ILC, with and without memory filter, per-arm
    gains and payloads) give the same numbers in the compiled loop as through venv.step, including
    an arm that diverges (a large Kl) and has its memory rolled back."""
    grid = {"trials": 4, "blocks": [{"learner": ["rlc", "pd_ilc"], "kl": [5.0, 50.0, 3000.0],
                                     "memory_filter_hz": [None, 20.0], "payload_kg": [0.0, 2.0]}]}
    configs = atlas.expand(atlas.validate_grid(grid))
    slc = atlas.plan_slices(configs)[0]
    runs = []
    for fused in (True, False):
        venv, agent = atlas.build_slice(slc, configs)
        logs = run_trials_vector(venv, agent, 4, seed=atlas.SEED, fused=fused)
        assert hasattr(agent, "_plans") == fused  # the compiled loop played the fused run's trials
        runs.append(([[(m["cartesian_rms_m"], m["diverged"], m["memory_restored"]) for m in log.metrics]
                      for log in logs], np.array(agent.dominant_hz),
                     [a.memory.copy() for a, _ in agent.groups]))
    (m1, d1, mem1), (m2, d2, mem2) = runs
    assert m1 == m2 and np.array_equal(d1, d2)
    assert all(np.array_equal(a, b) for a, b in zip(mem1, mem2))
    assert any(any(row[1] for row in arm) for arm in m1)  # the large-gain arms diverge


def _fake_atlas(rows):
    """An atlas frame from ``(predicted, observed, pred_growth, growth)`` rows (the other columns neutral)."""
    df = pd.DataFrame(rows, columns=["predicted", "observed", "pred_growth", "growth"])
    n = len(df)
    df.insert(0, "config", range(n))
    for k, v in {"learner": "rlc", "kl": 20.0, "dob_cutoff_hz": 100.0, "memory_filter_hz": None, "payload_kg": 0.0,
                 "sensor_noise": False, "sim_dt": 1e-3, "reset_mode": "identical", "best_mm": 1.0,
                 "rms_final_mm": 1.0, "pred_peak_hz": 20.0, "decidable": True, "n_terminated": 0,
                 "n_memory_restored": 0, "ff_saturated_steps": 0, "torque_saturated_steps": 0}.items():
        df[k] = [v] * n
    df["pred_growth_mean"] = df["pred_growth"]
    df["pred_growth_at_dominant"] = df["pred_growth"]
    df["predicted_mean"] = df["predicted"]
    df["agree"] = df["predicted"] == df["observed"]
    df["agree_mean"] = df["agree"]
    return df


# a hand-made confusion: 3 hits, 2 false alarms, 1 missed divergence, 4 correct "converges"
CONFUSION = ([("diverges", "diverges")] * 3 + [("diverges", "converges")] * 2 + [("converges", "diverges")]
             + [("converges", "converges")] * 4)


def test_divergence_scores_of_a_hand_made_confusion():
    """precision = 3 / (3 + 2), recall = 3 / (3 + 1), false alarms = 2 / (2 + 4); no predicted
    divergence at all: precision undefined (nan), recall 0."""
    pred, obs = zip(*CONFUSION)
    s = atlas.divergence_scores(list(pred), list(obs))
    assert (s["tp"], s["fp"], s["fn"], s["tn"]) == (3, 2, 1, 4)
    assert s["precision"] == pytest.approx(0.6) and s["recall"] == pytest.approx(0.75)
    assert s["false_alarm_rate"] == pytest.approx(1 / 3)
    none = atlas.divergence_scores(["converges"] * 3, ["diverges", "converges", "converges"])
    assert np.isnan(none["precision"]) and none["recall"] == 0.0 and none["false_alarm_rate"] == 0.0
    with pytest.raises(ValueError, match="length"):
        atlas.divergence_scores(["diverges"], ["diverges", "converges"])


def test_growth_by_prediction_bins_every_configuration():
    """Bins by the predicted factor over all configurations, whatever either verdict: two at 0.98
    (measured 0.97 and 0.98 + no fit), one at 1.005 (measured 1.0), two at 1.05 (measured 1.0, 1.05),
    one unstable within a trial (inf)."""
    df = _fake_atlas([("converges", "converges", 0.98, 0.97), ("converges", "converges", 0.98, float("nan")),
                      ("diverges", "converges", 1.005, 1.0), ("diverges", "converges", 1.05, 1.0),
                      ("diverges", "diverges", 1.05, 1.05), ("diverges", "diverges", float("inf"), 1.2)])
    bins = {b["pred_growth"]: b for b in atlas.growth_by_prediction(df)}
    assert sum(b["n"] for b in bins.values()) == 6
    low, slow, mid, unstable = bins["<= 1"], bins["1.002-1.01"], bins["1.03-1.1"], bins["inf (unstable in a trial)"]
    assert (low["n"], low["n_fit"], low["observed_diverging"]) == (2, 1, 0)
    assert low["ratio_median"] == pytest.approx(0.97 / 0.98) and low["median_growth"] == pytest.approx(0.97)
    assert (slow["n"], slow["observed_diverging"]) == (1, 0) and slow["ratio_median"] == pytest.approx(1 / 1.005)
    assert (mid["n"], mid["observed_diverging"]) == (2, 1)
    assert mid["ratio_median"] == pytest.approx((1.0 / 1.05 + 1.0) / 2)
    assert mid["ratio_q25"] == pytest.approx(1 / 1.05 + 0.25 * (1 - 1 / 1.05))
    assert (unstable["n"], unstable["observed_diverging"]) == (1, 1) and np.isnan(unstable["ratio_median"])


def test_summary_reports_precision_recall_and_estimate_over_all_configurations():
    """The summary's headline scores the divergence call on the hand-made confusion (precision 60 %,
    recall 75 %, false alarms 2 of 6), calls the prediction an estimate and bins measured/predicted
    growth over all ten configurations."""
    rows = [(p, o, 1.05 if p == "diverges" else 0.99, 1.0) for p, o in CONFUSION]
    df = _fake_atlas(rows)
    meta = {"name": "hand", "trials": 300, "slices": [0], "workers": 1, "backend": "process", "wall_s": 1.0,
            "estimate_s": float("nan"), "date": "today"}
    text = atlas.summary_markdown(df, atlas.validate_grid({"kl": [20]}), meta)
    assert "precision 3/5 = 60.0 %" in text and "recall 3/4 = 75.0 %" in text and "false alarms 2/6 = 33.3 %" in text
    assert "agreement of the prediction with the simulation: 7/10 = 70.0 %" in text
    assert "estimate" in text and " bound" not in text.replace("not a bound", "")
    assert "| <= 1 | 5 | 1 | 5 |" in text and "| 1.03-1.1 | 5 | 3 | 5 |" in text


def test_an_unwritable_out_is_one_line(tmp_path, capsys):
    """Issue 25 item 9: dolc-atlas --out on a path that cannot be made: exit 2, one line, before any work."""
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert atlas.main(["--preset", "tiny", "--out", str(blocker / "sub"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "cannot make the folder" in err and len(err.strip().splitlines()) == 1

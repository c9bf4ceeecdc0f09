"""The report pipeline's definitions against hand-computed values: IQM, CI, limits, divergence."""

import json

import pytest

from dolc_gym.results.report import LEARNING_DIVERGENCE, per_trial_frame, rate_label, summarise, write_report


def rows(method, curves, **extra):
    """Per-trial rows from ``curves[seed] = [rms of trial 1, 2, ...]`` (m)."""
    out = []
    for seed, curve in enumerate(curves):
        for t, v in enumerate(curve, start=1):
            out.append({"method": method, "scenario": "nominal", "seed": seed, "trial": t, "cartesian_rms_m": v,
                        "executions": t,
                        "ff_saturated_steps": 0, "torque_saturated_steps": 0, "diverged": False,
                        **{k: (f(seed, t) if callable(f) else f) for k, f in extra.items()}})
    return out


def test_iqm_is_the_mean_of_the_middle_half_and_the_ci_brackets_it():
    """8 seeds 1..8 mm: IQM = mean(3, 4, 5, 6) = 4.5 mm (hand-computed); the 95 % CI contains it."""
    vals = [1e-3 * v for v in (8, 1, 7, 2, 6, 3, 5, 4)]
    rec = summarise(per_trial_frame(rows("m", [[v] for v in vals])))[0]
    cell = rec["trials"]["1"]
    assert cell["iqm"] == pytest.approx(4.5e-3, rel=1e-12)
    assert 1e-3 < cell["ci_low"] < cell["iqm"] < cell["ci_high"] < 8e-3
    assert not rec["one_realisation"] and rec["n_seeds"] == 8
    again = summarise(per_trial_frame(rows("m", [[v] for v in vals])))[0]["trials"]["1"]
    assert again == cell  # fixed bootstrap random state: same numbers


def test_iqm_equals_scipy_trim_mean():
    """The bootstrap's fast IQM is scipy's trim_mean(x, 0.25) (rliable's aggregate_iqm), column by column."""
    import numpy as np
    from scipy.stats import trim_mean

    from dolc_gym.results.report import _iqm_axis0

    x = np.random.default_rng(3).lognormal(size=(10, 7))
    for n in (1, 2, 3, 4, 5, 9, 10):
        assert np.array_equal(_iqm_axis0(x[:n]), trim_mean(x[:n], 0.25, axis=0))


def test_identical_seeds_are_one_realisation():
    rec = summarise(per_trial_frame(rows("m", [[2e-3, 1e-3]] * 5)))[0]
    assert rec["one_realisation"]
    assert rec["trials"]["2"]["ci_low"] == rec["trials"]["2"]["ci_high"] == 1e-3


def test_executed_is_the_headline_and_greedy_an_evaluation_beside_it():
    """Without greedy values a method's greedy curve is its executed curve; with them the table and the cells
    headline the executed trials (what the arm ran) and keep the greedy evaluation beside them."""
    plain = summarise(per_trial_frame(rows("a", [[3e-3, 2e-3]] * 3)))[0]
    assert not plain["stochastic_acting"] and plain["greedy_curve"] is None
    noisy = summarise(per_trial_frame(rows("b", [[3e-3, 2e-3], [4e-3, 2.5e-3], [5e-3, 3e-3]],
                                           greedy_cartesian_rms_m=lambda s, t: 1e-3 * t)))[0]
    # executed trial 2 over seeds: 2, 2.5, 3 mm; the IQM of three values trims none: their mean
    assert noisy["stochastic_acting"] and noisy["trials"]["2"]["iqm"] == pytest.approx(2.5e-3)
    assert noisy["trials"]["2"]["greedy_iqm"] == pytest.approx(2e-3)


def test_executions_are_counted_and_reach_1mm_in_executions():
    """A method using 3 executions per reported trial (a replaying learner) that reaches 1 mm at reported
    trial 2 needs 6 executions; the cells report the median executions over seeds."""
    r = rows("replayer", [[3e-3, 0.9e-3, 0.5e-3]] * 3, executions=lambda s, t: 3 * t)
    rec = summarise(per_trial_frame(r))[0]
    assert rec["trials_to_1mm"] == 2 and rec["executions_to_1mm"] == 6
    assert rec["trials"]["3"]["executions"] == 9
    with pytest.raises(ValueError, match="executions"):
        per_trial_frame([{k: v for k, v in row.items() if k != "executions"} for row in r])


def test_protocol_and_reward_source_reach_the_table(tmp_path):
    r = (rows("hw", [[3e-3, 2e-3]] * 2, protocol="hardware", reward_source="measured")
         + rows("privileged", [[3e-3, 2e-3]] * 2, protocol="sim", reward_source="true"))
    recs, table, _ = write_report(per_trial_frame(r), tmp_path, {}, plots=False)
    assert {(x["method"], x["protocol"], x["reward_source"]) for x in recs} == {("hw", "hardware", "measured"),
                                                                              ("privileged", "sim", "true")}
    line = next(ln for ln in table.splitlines() if ln.startswith("| privileged"))
    assert "sim, true reward" in line


def test_limited_cells_are_flagged():
    """A clip in seed 1's trial 2 marks trial 2 (not trial 1) and counts one limited trial of six."""
    r = rows("m", [[3e-3, 2e-3]] * 3, ff_saturated_steps=lambda s, t: 5 if (s, t) == (1, 2) else 0)
    rec = summarise(per_trial_frame(r))[0]
    assert rec["trials"]["2"]["limited"] and not rec["trials"]["1"]["limited"]
    assert (rec["limited_trials"], rec["total_trials"]) == (1, 6)


@pytest.mark.parametrize("curve, learning", [
    ([16.7e-3, 30e-3, 157e-3], 1),          # blows up above 2x its first trial
    ([10e-3, 2e-6, 3.4e-3], 1),             # converged, then grew 1700x its best
    ([10e-3, 5e-3, 4e-3], 0),               # learns
    ([16.7e-3, 16.7e-3, 16.71e-3], 0),      # does not learn, does not diverge
])
def test_learning_divergence_definition(curve, learning):
    assert LEARNING_DIVERGENCE == {"vs_best": 10.0, "vs_first": 2.0}
    rec = summarise(per_trial_frame(rows("m", [curve])))[0]
    assert rec["diverged"]["learning"] == learning


def test_p_beats_reference_counts_seed_pairs():
    """Method errors (1, 3) mm vs reference (2, 2) mm: 2 of 4 pairs below, none tied -> P = 0.5;
    (1, 1) vs (2, 2): P = 1."""
    df = per_trial_frame(rows("ref", [[2e-3], [2e-3]]) + rows("a", [[1e-3], [3e-3]]) + rows("b", [[1e-3], [1e-3]]))
    recs = {r["method"]: r for r in summarise(df, reference="ref")}
    assert recs["a"]["trials"]["1"]["p_beats_reference"] == pytest.approx(0.5)
    assert recs["b"]["trials"]["1"]["p_beats_reference"] == pytest.approx(1.0)
    assert "p_beats_reference" not in recs["ref"]["trials"]["1"]


def test_write_report_layout(tmp_path):
    df = per_trial_frame(rows("rlc@1kHz", [[3e-3, 1e-3]] * 2) + rows("x@100Hz", [[4e-3, 2e-3], [5e-3, 2e-3]]))
    _, table, files = write_report(df, tmp_path, {"k": 1}, reference="rlc@1kHz", plots=False)
    assert set(files) == {"per_trial.csv", "summary.json", "table.md", "config.json", "report.html"}
    summary = json.loads((tmp_path / "summary.json").read_text())
    for rec in summary["records"]:
        for cell in rec["trials"].values():
            assert {"iqm", "ci_low", "ci_high"} <= set(cell)
    assert "rlc@1kHz" in table and "P(beats rlc@1kHz)@2" in table
    header = (tmp_path / "per_trial.csv").read_text().splitlines()[0]
    assert header.startswith("method,task,scenario,time_law,protocol,reward_source,seed,trial,executions,"
                             "executed_cartesian_rms_m,greedy_cartesian_rms_m")


def test_rate_labels():
    assert (rate_label(1000.0), rate_label(100.0), rate_label(2000.0), rate_label(62.5)) == \
        ("1kHz", "100Hz", "2kHz", "62.5Hz")


def test_curves_are_drawn_against_executions_when_a_method_replays(tmp_path):
    plain = rows("one", [[3e-3, 2e-3]] * 2)
    (tmp_path / "a").mkdir()
    _, _, files = write_report(per_trial_frame(plain), tmp_path / "a", {}, plots=True)
    assert "learning_curves_nominal_vs_executions.png" not in files
    replay = plain + rows("replayer", [[3e-3, 2e-3]] * 2, executions=lambda s, t: 5 * t)
    (tmp_path / "b").mkdir()
    _, _, files = write_report(per_trial_frame(replay), tmp_path / "b", {}, plots=True)
    assert {"learning_curves_nominal.png", "learning_curves_nominal_vs_executions.png"} <= set(files)
    assert (tmp_path / "b" / "learning_curves_nominal_vs_executions.png").stat().st_size > 1000

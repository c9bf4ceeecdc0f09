"""dolc_gym.results.stats: hand-computed cases, and rliable 1.2's numbers to the last bit.

The comparisons with rliable (skipped where it is not installed) run rliable the way the results
layer used to: under ``np.random.seed(seed)`` (its StratifiedBootstrap draws from NumPy's global
generator), against ours on an explicit ``RandomState(seed)``; every interval must be equal, not close.
"""

import importlib
import warnings
from contextlib import contextmanager

import numpy as np
import pytest
from scipy.stats import trim_mean

from dolc_gym.results import stats


@contextmanager
def _global_seed(seed):
    """rliable's resamples reproducible: seed NumPy's global generator, give the caller's back."""
    state = np.random.get_state()
    try:
        np.random.seed(seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # arch: random_state is deprecated
            yield
    finally:
        np.random.set_state(state)


def _rliable(module):
    """rliable's ``module``, or a skip: rliable absent, or its arch 7 failing to import (a TypeError under pandas 3)."""
    pytest.importorskip("rliable")
    try:
        return importlib.import_module(module)
    except Exception as exc:  # any import failure of the reference is a skip, not a failure of ours
        pytest.skip(f"{module} does not import: {type(exc).__name__}: {exc}")


def _datasets(n, seed, max_runs=20, max_tasks=25):
    """Random (runs, tasks) score matrices: log-normal, some rounded (ties), some with a constant column."""
    g = np.random.default_rng(seed)
    for k in range(n):
        runs, tasks = int(g.integers(1 if k % 7 == 0 else 2, max_runs)), int(g.integers(1, max_tasks))
        x = g.lognormal(-7, 2, size=(runs, tasks))
        if k % 4 == 1:
            x = np.round(x, 4)
        if k % 5 == 2:
            x[:, 0] = x[0, 0]
        yield x


# --- hand-computed ---------------------------------------------------------------------------------------------

def test_iqm_of_known_data():
    """1..8: the middle half 3, 4, 5, 6 -> 4.5; 1..4 (trims one each side) -> 2.5; three values trim none."""
    assert stats.iqm(np.array([8.0, 1, 7, 2, 6, 3, 5, 4])) == 4.5
    assert stats.iqm(np.array([[1.0, 2], [3, 4]])) == 2.5  # over all runs and tasks
    assert stats.iqm(np.array([1.0, 2, 30])) == 11.0
    assert stats.iqm_columns(np.array([[1.0, 10], [2, 20], [3, 30], [4, 400]])).tolist() == [2.5, 25.0]


def test_iqm_is_scipy_trim_mean_to_the_last_bit():
    x = np.random.default_rng(3).lognormal(size=(23, 7))
    for n in range(1, 24):
        assert np.array_equal(stats.iqm_columns(x[:n]), trim_mean(x[:n], 0.25, axis=0))
        assert stats.iqm(x[:n]) == trim_mean(x[:n], 0.25, axis=None)
        assert stats.iqm(x[:n, :1]) == trim_mean(x[:n, :1], 0.25, axis=None)
        assert stats.iqm(x[:n].T) == trim_mean(x[:n].T, 0.25, axis=None)  # a non-contiguous view


def test_probability_of_improvement_of_disjoint_tied_and_equal_samples():
    lo, hi = np.array([[1.0], [2.0], [3.0]]), np.array([[4.0], [5.0]])
    assert stats.probability_of_improvement(hi, lo) == 1.0
    assert stats.probability_of_improvement(lo, hi) == 0.0
    assert stats.probability_of_improvement(lo, lo) == 0.5
    # x = 1, 2 against y = 2, 3: of the 4 pairs only (2, 2) counts, one half -> 1/8
    assert stats.probability_of_improvement(np.array([[1.0], [2.0]]), np.array([[2.0], [3.0]])) == 0.125
    # two tasks, 1 and 0.125: their mean
    x = np.array([[4.0, 1.0], [5.0, 2.0]])
    y = np.array([[1.0, 2.0], [2.0, 3.0]])
    assert stats.probability_of_improvement(x, y) == pytest.approx(0.5625, abs=0)
    with pytest.raises(ValueError):
        stats.probability_of_improvement(x, y[:, :1])


def test_performance_profile_of_known_scores():
    """Scores 1, 2, 3, 4: above 0 all, above 1 three quarters, above 2.5 half, above 4 none; with one run
    every resample is the data itself, so the CI is the profile."""
    x = np.array([[1.0, 2.0, 3.0, 4.0]])
    tau = [0.0, 1.0, 2.5, 4.0]
    assert stats.score_fractions(x, tau).tolist() == [1.0, 0.75, 0.5, 0.0]
    prof, ci = stats.performance_profile(x, tau, reps=50, rng=0)
    assert prof.tolist() == [1.0, 0.75, 0.5, 0.0]
    assert ci.tolist() == [prof.tolist(), prof.tolist()]
    prof, ci = stats.performance_profile(np.array([[1.0, 2.0], [3.0, 4.0]]), tau, reps=200, rng=1)
    assert prof.tolist() == [1.0, 0.75, 0.5, 0.0]
    assert np.all(ci[0] <= prof) and np.all(prof <= ci[1]) and ci[0, 0] == ci[1, 0] == 1.0 and ci[1, 3] == 0.0


def test_bootstrap_ci_brackets_the_iqm_and_is_a_point_for_constant_columns():
    x = np.column_stack([1e-3 * np.arange(1.0, 9.0), np.full(8, 2e-3)])
    point, ci = stats.interval_estimate(x, stats.iqm_columns, reps=500, rng=0)
    assert point[0] == pytest.approx(4.5e-3, rel=1e-15) and point[1] == 2e-3
    assert 1e-3 < ci[0, 0] < point[0] < ci[1, 0] < 8e-3
    assert ci[0, 1] == ci[1, 1] == 2e-3


def test_the_draws_come_from_the_given_state_and_never_the_global_one():
    x = np.random.default_rng(0).lognormal(size=(9, 4))
    before = np.random.get_state()
    a = stats.stratified_bootstrap_ci(x, stats.iqm_columns, 300, 7)
    after = np.random.get_state()
    assert all(np.array_equal(u, v) for u, v in zip(before, after))
    rs = np.random.RandomState(7)
    assert np.array_equal(stats.stratified_bootstrap_ci(x, stats.iqm_columns, 300, rs), a)
    # the state advanced by exactly one choice(9, (9, 4)) per replication
    ref = np.random.RandomState(7)
    for _ in range(300):
        ref.choice(9, (9, 4), replace=True)
    assert rs.randint(2**31) == ref.randint(2**31)
    with pytest.raises(TypeError):
        stats.stratified_bootstrap_ci(x, stats.iqm_columns, 10, np.random.default_rng(0))


def test_chunked_draws_equal_one_draw_per_replication(monkeypatch):
    """Many replications' indices in one choice call give the stream of one call per replication."""
    x = np.random.default_rng(5).lognormal(size=(7, 5))
    tau = -np.logspace(-1, 1, 9)
    whole = stats.stratified_bootstrap_ci(x, stats.iqm_columns, 400, 3), stats.performance_profile(-x, tau, 400, 3)
    monkeypatch.setattr(stats, "_CHUNK_INDICES", 1)  # one replication per call
    single = stats.stratified_bootstrap_ci(x, stats.iqm_columns, 400, 3), stats.performance_profile(-x, tau, 400, 3)
    assert np.array_equal(whole[0], single[0])
    assert np.array_equal(whole[1][0], single[1][0]) and np.array_equal(whole[1][1], single[1][1])


# --- against rliable 1.2, to the last bit ----------------------------------------------------------------------

def test_iqm_is_rliables_aggregate_iqm():
    metrics = _rliable("rliable.metrics")
    for x in _datasets(40, 11):
        assert stats.iqm(x) == metrics.aggregate_iqm(x)


@pytest.mark.parametrize("reps, seed, n", [(2000, 0, 4), (150, 0, 40), (150, 4, 20)])
def test_per_column_interval_equals_rliable(reps, seed, n):
    """The report's CI: IQM of each trial's column, get_interval_estimates, percentile, global seed."""
    rly = _rliable("rliable.library")
    for x in _datasets(n, 100 + seed + reps):
        with _global_seed(seed):
            point, ci = rly.get_interval_estimates({"m": x}, stats.iqm_columns, reps=reps,
                                                   random_state=np.random.RandomState(seed))
        mine_point, mine_ci = stats.interval_estimate(x, stats.iqm_columns, reps, np.random.RandomState(seed))
        assert np.array_equal(mine_point, point["m"]) and np.array_equal(mine_ci, ci["m"]), x.shape


@pytest.mark.parametrize("reps, n", [(2000, 1), (100, 12)])
def test_suite_sequence_equals_rliable(reps, n):
    """The suite's numbers: performance profiles of several methods, then IQM-score CIs, all from one
    stream (global seed 0 for rliable, one RandomState(0) here), and the probabilities of improvement."""
    rly = _rliable("rliable.library")
    metrics = _rliable("rliable.metrics")
    g = np.random.default_rng(reps + n)
    tau = -np.logspace(-6, -1, 51)
    for _ in range(n):
        runs, tracks = int(g.integers(1, 12)), int(g.integers(1, 16))
        full = {f"m{k}": g.lognormal(-7, 2, size=(runs, tracks)) for k in range(int(g.integers(2, 5)))}
        scores = {m: 1.0 - x / full["m0"] for m, x in full.items() if m != "m0"}
        with _global_seed(0):
            prof, prof_ci = rly.create_performance_profile({m: -x for m, x in full.items()}, tau, reps=reps)
            point, ci = rly.get_interval_estimates(scores, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps,
                                                   random_state=np.random.RandomState(0))
        rs = np.random.RandomState(0)
        for m, x in full.items():
            p, c = stats.performance_profile(-x, tau, reps, rs)
            assert np.array_equal(p, prof[m]) and np.array_equal(c, prof_ci[m]), (m, x.shape)
        for m, x in scores.items():
            p, c = stats.interval_estimate(x, lambda s: np.array([stats.iqm(s)]), reps, rs)
            assert np.array_equal(p, point[m]) and np.array_equal(c, ci[m]), (m, x.shape)
        for x in scores:
            for y in scores:
                assert stats.probability_of_improvement(scores[x], scores[y]) == \
                    metrics.probability_of_improvement(scores[x], scores[y])


def test_probability_of_improvement_equals_rliable():
    metrics = _rliable("rliable.metrics")
    g = np.random.default_rng(21)
    for x in _datasets(25, 22):
        y = np.round(g.lognormal(-7, 2, size=(int(g.integers(1, 15)), x.shape[1])), 4 if g.random() < 0.5 else 12)
        for a, b in ((x, y), (y, x), (x, x), (-x[:, :1], -y[:, :1])):
            assert stats.probability_of_improvement(a, b) == metrics.probability_of_improvement(a, b)


def test_score_fractions_equal_rliables_score_distributions():
    rly = _rliable("rliable.library")
    tau = -np.logspace(-6, -1, 51)
    for x in _datasets(30, 31):
        assert np.array_equal(stats.score_fractions(-x, tau), rly.score_distributions(-x, tau))


def test_the_results_layer_needs_no_rliable_arch_statsmodels_or_seaborn():
    """With those made unimportable, a report's summary and the suite's numbers are computed."""
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys, importlib.abc\n"
        "BLOCK = ('rliable', 'arch', 'statsmodels', 'seaborn')\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in BLOCK:\n"
        "            raise ModuleNotFoundError(f'blocked: {name}')\n"
        "sys.meta_path.insert(0, Block())\n"
        "from dolc_gym.results.report import per_trial_frame, summarise\n"
        "from dolc_gym.results.suite import suite_summary\n"
        "rows = [{'method': m, 'task': t, 'scenario': 'nominal', 'seed': s, 'trial': 1, 'executions': 1,\n"
        "         'cartesian_rms_m': (1 + s) * (2e-3 if m == 'fb_dob' else 1e-3)}\n"
        "        for m in ('fb_dob', 'rlc') for t in ('circle', 'rose') for s in range(4)]\n"
        "df = per_trial_frame(rows)\n"
        "rec = summarise(df, reference='fb_dob')\n"
        "s = suite_summary(df)\n"
        "print(rec[1]['trials']['1']['p_beats_reference'], s['score']['rlc']['iqm'],\n"
        "      sorted(m for m in sys.modules if m.split('.')[0] in BLOCK))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       cwd=Path(__file__).resolve().parents[1])
    assert p.returncode == 0, p.stderr
    # rlc 1, 2, 3, 4 mm against fb_dob 2, 4, 6, 8 mm: 4 + 3.5 + 3 + 2.5 of 16 pairs; every score 1 - 1/2
    assert p.stdout.split() == ["0.8125", "0.5", "[]"], p.stdout

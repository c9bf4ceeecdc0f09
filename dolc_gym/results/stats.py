"""The statistics of the results layer, on NumPy and SciPy: IQM, stratified-bootstrap CIs, probability
of improvement, performance profiles.

The methods are rliable's (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"),
and so are the numbers: this module reproduces rliable 1.2's resampling draw for draw, so that every
table the project printed with rliable it prints again bit for bit (``tests/test_stats.py`` compares
the two on many random datasets when rliable is installed). Precisely:

* **IQM**: the interquartile (25 %) trimmed mean, :func:`scipy.stats.trim_mean` (rliable's
  ``aggregate_iqm`` over all runs and tasks: :func:`iqm`; of each column: :func:`iqm_columns`; both
  redo its arithmetic without its per-call overhead, equal to it to the last bit).
* **Stratified bootstrap** of a ``(runs, tasks)`` score matrix (rliable's ``StratifiedBootstrap``
  on arch's ``IIDBootstrap.conf_int``): each replication draws, for every task separately, ``runs``
  run indices with replacement: the draws of one ``RandomState.choice(runs, (runs, tasks))`` call per
  replication, in that order (drawn here many replications per call, the same stream); the statistic is evaluated on each resample; the CI is the percentile interval,
  :func:`numpy.percentile` (linear) at ``100 * (1 - size) / 2`` and ``100 * (1 - (1 - size) / 2)``
  of the replications, column by column. rliable draws from NumPy's *global* generator whatever
  ``random_state`` it is given; here the draws come from an explicit :class:`numpy.random.RandomState`
  (``RandomState(seed)`` makes the draws of ``np.random.seed(seed)``), and the global generator is
  never touched. :func:`scipy.stats.bootstrap` resamples differently (other draws, BCa by default),
  which would change every printed interval: it is not used.
* **Probability of improvement** ``P(X > Y)`` of two ``(runs, tasks)`` matrices: per task the
  Mann-Whitney U statistic over ``runs_x * runs_y`` (:func:`scipy.stats.mannwhitneyu`, ties count one
  half; 0.5 where the two columns are equal), averaged over tasks.
* **Performance profile**: the fraction of all runs and tasks whose score is above each threshold,
  with its stratified-bootstrap CI.

Where several estimates share one generator (the task suite's profiles and then its scores), their
order decides the draws each sees, as the order of rliable's calls did.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

__all__ = ["iqm", "iqm_columns", "stratified_bootstrap_ci", "interval_estimate", "probability_of_improvement",
           "performance_profile", "score_fractions", "as_random_state"]

#: Replications drawn per ``RandomState.choice`` call at most (``chunk x runs x tasks`` indices): one
#: call for many replications yields the same stream as one call per replication (``randint`` keeps no
#: state between calls), at a fraction of the cost.
_CHUNK_INDICES = 1 << 21


def as_random_state(rng: np.random.RandomState | int) -> np.random.RandomState:
    """``rng`` itself, or a fresh ``RandomState(rng)`` for an int (the draws of ``np.random.seed(rng)``)."""
    if isinstance(rng, np.random.RandomState):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.RandomState(int(rng))
    raise TypeError(f"a numpy.random.RandomState or an int seed, not {type(rng).__name__}")


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of all of ``scores``: ``scipy.stats.trim_mean(scores, 0.25, axis=None)``.

    Its arithmetic (flatten, partition, the mean of the middle half) without its per-call argument
    handling (array-API dispatch, most of its time on small arrays): the suite's bootstrap calls it
    thousands of times.
    """
    a = np.asarray(scores, dtype=np.float64).reshape(-1)
    lo = int(0.25 * a.shape[0])
    hi = a.shape[0] - lo
    return float(np.mean(np.partition(a, (lo, hi - 1))[lo:hi]))


def iqm_columns(x: np.ndarray) -> np.ndarray:
    """The interquartile mean of each column of ``x (runs, k)``.

    The arithmetic of ``scipy.stats.trim_mean(x, 0.25, axis=0)`` (partition, then the mean of the
    middle half) without its per-call argument handling: the bootstrap calls it thousands of times.
    """
    n = x.shape[0]
    lo = int(0.25 * n)
    hi = n - lo
    return np.mean(np.partition(x, (lo, hi - 1), axis=0)[lo:hi], axis=0)


def _resamples(scores: np.ndarray, reps: int, rng: np.random.RandomState, max_indices: int = _CHUNK_INDICES):
    """The stratified resamples of ``scores (runs, tasks, ...)`` in chunks ``(c, runs, tasks, ...)``: for
    each replication, run indices drawn with replacement for every task (and further index) separately."""
    shape = scores.shape
    n = shape[0]
    strata = np.ogrid[tuple(slice(s) for s in shape[1:])]  # 1 x tasks x 1 ..., 1 x 1 x L ...
    per_rep = max(1, int(np.prod(shape)))
    chunk = max(1, max_indices // per_rep)
    done = 0
    while done < reps:
        c = min(chunk, reps - done)
        idx = rng.choice(n, (c, *shape), replace=True)
        yield scores[(idx, *(s[None] for s in strata))]
        done += c


def _percentile_interval(results: np.ndarray, size: float) -> np.ndarray:
    """``(2, k)``: the percentile interval of each column of ``results (reps, k)`` (arch's arithmetic)."""
    alpha = (1.0 - size) / 2
    q = [100 * alpha, 100 * (1.0 - alpha)]
    k = results.shape[1]
    lower = np.zeros(k)
    upper = np.zeros(k)
    for i in range(k):
        lower[i], upper[i] = np.percentile(results[:, i], q)
    return np.vstack((lower, upper))


def stratified_bootstrap_ci(scores: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray], reps: int,
                            rng: np.random.RandomState | int, size: float = 0.95) -> np.ndarray:
    """The percentile CI ``(2, k)`` (lower row, upper row) of ``statistic`` (a ``(runs, tasks)`` array to a
    length-``k`` vector) over ``reps`` stratified resamples of ``scores`` drawn from ``rng`` (module
    docstring). ``rng`` advances by the draws; an int seeds a fresh ``RandomState``."""
    scores = np.asarray(scores)
    rng = as_random_state(rng)
    base = np.atleast_1d(np.asarray(statistic(scores)))
    results = np.zeros((reps, base.shape[0]))
    r = 0
    for block in _resamples(scores, reps, rng):
        for sample in block:
            results[r] = statistic(sample)
            r += 1
    return _percentile_interval(results, size)


def interval_estimate(scores: np.ndarray, statistic: Callable[[np.ndarray], np.ndarray], reps: int,
                      rng: np.random.RandomState | int, size: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """``(statistic(scores), its CI (2, k))``: rliable's ``get_interval_estimates`` for one score matrix."""
    return statistic(scores), stratified_bootstrap_ci(scores, statistic, reps, rng, size)


def probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """``P(X > Y)`` of ``(runs_x, tasks)`` and ``(runs_y, tasks)`` scores over run pairs, averaged over tasks:
    per task ``(#{x > y} + #{x = y} / 2) / (runs_x * runs_y)`` (the Mann-Whitney U statistic), 0.5 where
    the two columns are equal."""
    from scipy.stats import mannwhitneyu

    x = np.asarray(scores_x)
    y = np.asarray(scores_y)
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"two (runs, tasks) matrices with the same tasks, got shapes {x.shape} and {y.shape}")
    per_task = []
    for task in range(x.shape[1]):
        if np.array_equal(x[:, task], y[:, task]):
            per_task.append(0.5)
        else:
            u, _ = mannwhitneyu(x[:, task], y[:, task], alternative="greater")
            per_task.append(u / (x.shape[0] * y.shape[0]))
    return float(np.mean(per_task))


def score_fractions(scores: np.ndarray, thresholds: Sequence[float] | np.ndarray) -> np.ndarray:
    """For each threshold, the fraction of all of ``scores`` above it (``np.mean(scores > tau)``)."""
    x = np.asarray(scores)
    tau = np.asarray(thresholds, dtype=np.float64)
    return (x.reshape(-1, 1) > tau).sum(axis=0) / x.size


def performance_profile(scores: np.ndarray, thresholds: Sequence[float] | np.ndarray, reps: int,
                        rng: np.random.RandomState | int,
                        size: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """The score distribution of ``scores (runs, tasks)`` at ``thresholds`` (:func:`score_fractions`) and its
    stratified-bootstrap percentile CI ``(2, len(thresholds))`` (rliable's ``create_performance_profile``)."""
    x = np.asarray(scores)
    tau = np.asarray(thresholds, dtype=np.float64)
    rng = as_random_state(rng)
    results = np.zeros((reps, tau.size))
    r = 0
    per_sample = x.size
    for block in _resamples(x, reps, rng, max(1, _CHUNK_INDICES // (8 * max(1, tau.size)))):
        c = block.shape[0]
        results[r:r + c] = (block.reshape(c, -1, 1) > tau).sum(axis=1) / per_sample
        r += c
    return score_fractions(x, tau), _percentile_interval(results, size)

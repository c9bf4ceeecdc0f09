"""The convergence atlas of the learning laws, simulated beside predicted (``dolc-atlas``, issue 12).

A *configuration* is one learner (``rlc``: the paper's eq. 16, :class:`baselines.RepetitiveLearningController`;
``pd_ilc``: :class:`baselines.PDTypeILC`) with one learning gain ``kl``, DOB Q-filter cutoff
(``DOBConfig.cutoff_hz``), memory filter (``memory_filter_hz``: ``null`` or Hz; for ``pd_ilc`` its
Q-filter ``q_cutoff_hz``), tip payload (kg, 0 = the nominal arm), sensor noise (off/on: the
``sensor_noise`` scenario), ``sim_dt``, reset mode and time law. Each configuration runs ``trials``
trials (default 300) from an empty memory, seed 0, under the paper-literal limits
(:data:`dolc_gym.sim.PAPER_LITERAL_LIMITS`: no feed-forward clip, no stops; only a non-finite state
ends a trial early, after which the learner restores its memory).

Beside each simulation the estimate of :mod:`baselines.convergence`: the sampled closed loop's
trial-to-trial map, frozen in time along the reference and for an infinitely long trial, so an
estimate of the growth per trial of a time-varying loop, not a bound (its spectral radius bounds no
norm). The summary scores its divergence call against the simulated outcome (precision, recall,
false alarms among the configurations that converged) and tabulates measured over predicted growth
against the predicted value, over all configurations.

The modules, each importing only those above it: :mod:`~bench.atlas.grid` (the grid language),
:mod:`~bench.atlas.plan` (configurations into slices, one vector env each),
:mod:`~bench.atlas.worker` (one slice simulated and predicted), :mod:`~bench.atlas.stats`,
:mod:`~bench.atlas.plots`, :mod:`~bench.atlas.summary` (the outputs) and :mod:`~bench.atlas.cli`
(the command, on the scaffolding it shares with ``dolc-bench``: :mod:`bench._cli`). The learners of
a slice act side by side through :class:`baselines.composite.ArmGroups`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dolc_gym._lazy import lazy_getattr

from .cli import main
from .grid import DEFAULT_GRID, DEFAULTS, PRESETS, SEED, GridError, expand, load_grid, validate_grid
from .plan import plan_slices

if TYPE_CHECKING:
    from .stats import PRED_GROWTH_BINS, divergence_scores, growth_by_prediction, trial_statistics
    from .summary import summary_markdown
    from .worker import build_slice, run_slice

#: Names whose modules import the learners (numba, SciPy): loaded on first use, so ``dolc-atlas
#: --help`` does not (PEP 562).
_LAZY = {"PRED_GROWTH_BINS": "stats", "divergence_scores": "stats", "growth_by_prediction": "stats",
         "trial_statistics": "stats", "summary_markdown": "summary", "build_slice": "worker", "run_slice": "worker"}


__getattr__ = lazy_getattr(__name__, _LAZY)


__all__ = ["main", "run_slice", "build_slice", "load_grid", "validate_grid", "expand", "plan_slices",
           "trial_statistics", "divergence_scores", "growth_by_prediction", "summary_markdown", "GridError",
           "DEFAULTS", "DEFAULT_GRID", "PRESETS", "PRED_GROWTH_BINS", "SEED"]

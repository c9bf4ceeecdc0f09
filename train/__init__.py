"""Stable-Baselines3 residual policies on the dolc_gym benchmark, on the same trials as the learning controller.

Modules: :mod:`train.wrappers` (``ResidualWrapper``, ``TrialSequenceWrapper``), :mod:`train.config`
(hyperparameter YAML files), :mod:`train.callbacks` (budget in trials), :mod:`train.residual`
(training CLI), :mod:`train.evaluate` (evaluation CLI, comparison with the learning controller),
:mod:`train.agents` (trained policies as baselines agents). See ``train/README.md``.
"""

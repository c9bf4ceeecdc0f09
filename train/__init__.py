"""Stable-Baselines3 residual policies on the dolc_gym benchmark, over any base controller, on the same trials as
the learning controller.

Modules: :mod:`train.wrappers` (``ResidualWrapper``, ``TrialSequenceWrapper``, ``zoo_residual_wrapper``),
:mod:`train.bases` (base agents: allow-list, specs, checkpoints), :mod:`train.warmup` (``ResidualStart``: zero
init, small initial noise, policy warm-up), :mod:`train.config` (rl-baselines3-zoo-format hyperparameter files),
:mod:`train.callbacks` (budget in trials, greedy shadows), :mod:`train.residual` (training CLI, ``dolc-train``),
:mod:`train.evaluate` (evaluation CLI, ``dolc-evaluate``), :mod:`train.agents` (trained policies as baselines
agents), :mod:`train.native_vec` (SB3 ``VecEnv`` over the native vector env), :mod:`train.search` (Optuna).
See ``train/README.md``.
"""

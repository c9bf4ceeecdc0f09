"""The results layer: per-trial rows -> summary (IQM, CIs) -> ``table.md``, ``report.html``, plots.

Not part of the env: :mod:`dolc_gym.envs` never imports it. It needs the ``report`` extra
(``pip install "dolc_gym[report]"``: pandas, tabulate, threadpoolctl, tqdm, matplotlib, filelock);
:mod:`~dolc_gym.results.stats` (IQM, bootstrap CIs, probability of improvement: rliable's methods
and numbers) needs only NumPy and SciPy, :mod:`~dolc_gym.results.provenance` nothing beyond the
standard library.
"""

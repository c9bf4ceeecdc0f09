"""The results layer: per-trial rows -> summary (IQM, CIs) -> ``table.md``, ``report.html``, plots.

Not part of the env: :mod:`dolc_gym.envs` never imports it. It needs the ``report`` extra
(``pip install "dolc_gym[report]"``: pandas, tabulate, rliable, arch, threadpoolctl, plotly, tqdm);
:mod:`~dolc_gym.results.provenance` needs nothing beyond the standard library.
"""

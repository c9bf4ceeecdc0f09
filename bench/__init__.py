"""The benchmark command ``dolc-bench``: every controller on the same trials (see :mod:`bench.cli`)."""

"""Named configurations of ``dolc-bench`` (``--preset NAME``); explicit flags override their entries.

Each preset is a dict of command-line settings: ``methods`` (comma list of NAME or NAME@RATE),
``scenarios``, ``seeds`` (a count), ``trials``, ``name`` (results folder) and a ``doc`` line
that ``dolc-bench --list`` prints.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS"]

PRESETS: dict[str, dict[str, Any]] = {
    "default": {"doc": "the default comparison (the same as no preset)"},
    "long": {"doc": "300 trials of the default methods: long-term stability", "trials": 300, "name": "long"},
}

"""The atlas's grid language: grid keys and their values, validation, expansion into configurations.

A grid file (YAML) is a mapping of grid keys to lists of values (a full factorial), or
``blocks:`` a list of such mappings (their union), optionally with ``trials:``. Keys left out take
the defaults in :data:`DEFAULTS`. Example::

    trials: 200
    blocks:
      - learner: [rlc, pd_ilc]
        kl: [5, 20, 100]
        dob_cutoff_hz: [50, 100]
        memory_filter_hz: [null, 20]
      - kl: [20]
        sensor_noise: [true]

``pd_ilc`` maps the gain to ``Lp = 5 Kl``, ``Ld = Kl`` (``Kl = 20`` is the class default 100, 20)
with a lead of 10 samples. Every configuration runs from an empty memory, seed :data:`SEED`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["GridError", "validate_grid", "load_grid", "expand", "fmt_opt", "fmt_value", "DEFAULTS", "DEFAULT_GRID",
           "PRESETS", "GRID_KEYS", "KEY_ORDER", "ENV_KEYS", "LEARNERS", "PERIOD_S", "SEED", "PD_LP_PER_KL", "PD_LEAD"]

LEARNERS = ("rlc", "pd_ilc")
TIME_LAWS = ("smooth", "constant")
RESET_MODES = ("identical", "continuous")
#: Grid keys and their meaning (used in error messages).
GRID_KEYS = {
    "learner": f"the learning law, one of {list(LEARNERS)}",
    "kl": "learning gain Kl (N m per unit of r; pd_ilc: Lp = 5 Kl, Ld = Kl), a non-negative number",
    "dob_cutoff_hz": "DOB Q-filter cutoff (Hz), a positive number below the Nyquist frequency of sim_dt",
    "memory_filter_hz": "zero-phase memory filter cutoff (Hz) or null for none",
    "payload_kg": "tip payload (kg), a non-negative number (0: the nominal arm)",
    "sensor_noise": "measurement noise on q with a 200 Hz velocity estimator, true or false",
    "sim_dt": "simulation (and control) step (s), a positive number dividing the 2 s period",
    "reset_mode": f"trial reset, one of {list(RESET_MODES)}",
    "time_law": f"reference time law, one of {list(TIME_LAWS)}",
}
#: Values of the keys a grid leaves out.
DEFAULTS: dict[str, Any] = {"learner": "rlc", "kl": 20.0, "dob_cutoff_hz": 100.0, "memory_filter_hz": None,
                            "payload_kg": 0.0, "sensor_noise": False, "sim_dt": 1e-3, "reset_mode": "identical",
                            "time_law": "smooth"}
ENV_KEYS = ("dob_cutoff_hz", "sim_dt", "reset_mode", "sensor_noise", "time_law")
ARM_KEYS = ("learner", "memory_filter_hz", "kl", "payload_kg")
KEY_ORDER = ("learner", "kl", "dob_cutoff_hz", "memory_filter_hz", "payload_kg", "sensor_noise", "sim_dt",
             "reset_mode", "time_law")
PERIOD_S = 2.0
SEED = 0
#: PD-type ILC settings of the atlas: ``Lp = PD_LP_PER_KL * Kl``, ``Ld = Kl``, lead in samples.
PD_LP_PER_KL = 5.0
PD_LEAD = 10
_KL_SET = [2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0]
#: The default atlas: the (learner x Kl x DOB cutoff x memory filter x payload) factorial on the
#: nominal 1 kHz loop, and the env-level variations (sensor noise, continuous operation, 2 ms step)
#: at the default cutoff. 308 configurations in 7 slices; ~4 min on 2 cores.
DEFAULT_GRID: dict[str, Any] = {
    "trials": 300,
    "blocks": [
        {"learner": list(LEARNERS), "kl": _KL_SET, "dob_cutoff_hz": [25.0, 50.0, 100.0, 200.0],
         "memory_filter_hz": [None, 20.0], "payload_kg": [0.0, 2.0]},
        {"learner": list(LEARNERS), "kl": _KL_SET, "memory_filter_hz": [None, 20.0], "sensor_noise": [True]},
        {"learner": list(LEARNERS), "kl": _KL_SET, "memory_filter_hz": [None, 20.0], "reset_mode": ["continuous"]},
        {"learner": list(LEARNERS), "kl": _KL_SET, "memory_filter_hz": [None, 20.0], "sim_dt": [2e-3]},
    ],
}
PRESETS: dict[str, dict[str, Any]] = {
    "default": DEFAULT_GRID,
    "tiny": {"trials": 5, "blocks": [{"kl": [20.0, 500.0], "dob_cutoff_hz": [50.0, 100.0],
                                      "memory_filter_hz": [20.0]}]},
}


class GridError(ValueError):
    """A bad grid (file): the message names the key and value."""


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_value(key: str, v: Any, where: str) -> Any:
    """One grid value, normalised (numbers to float), or :class:`GridError` naming ``where``."""
    bad = GridError(f"{where}: {v!r} is not a valid {key} ({key}: {GRID_KEYS[key]})")
    if key == "learner":
        if v not in LEARNERS:
            raise bad
        return v
    if key in ("reset_mode", "time_law"):
        if v not in (RESET_MODES if key == "reset_mode" else TIME_LAWS):
            raise bad
        return v
    if key == "sensor_noise":
        if not isinstance(v, bool):
            raise bad
        return v
    if key == "memory_filter_hz" and v is None:
        return None
    if not _is_number(v):
        raise bad
    v = float(v)
    if key in ("kl", "payload_kg") and v < 0:
        raise bad
    if key in ("dob_cutoff_hz", "memory_filter_hz", "sim_dt") and v <= 0:
        raise bad
    if key == "sim_dt":
        n = round(PERIOD_S / v)
        if n < 2 or abs(n * v - PERIOD_S) > 1e-9 * PERIOD_S:
            raise GridError(f"{where}: sim_dt {v!r} does not divide the {PERIOD_S:g} s period into whole steps "
                            f"(sim_dt: {GRID_KEYS['sim_dt']})")
    return v


def validate_grid(raw: Any, source: str = "grid") -> dict[str, Any]:
    """Check a grid mapping and return ``{"trials": int | None, "blocks": [{key: [values]}]}``.

    Every key and value is checked; :class:`GridError` names the file, the block, the key and the
    value. A scalar value is read as a one-element list.
    """
    if not isinstance(raw, dict):
        raise GridError(f"{source}: a grid must be a mapping of grid keys to lists of values (or 'blocks:' "
                        f"a list of such mappings), got {type(raw).__name__}")
    top = dict(raw)
    trials = top.pop("trials", None)
    if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int) or trials < 1):
        raise GridError(f"{source}: trials must be a positive integer, got {trials!r}")
    if "blocks" in top:
        blocks = top.pop("blocks")
        if top:
            raise GridError(f"{source}: with 'blocks', grid keys go inside the blocks; unexpected top-level key "
                            f"{sorted(top)[0]!r}")
        if not isinstance(blocks, list) or not blocks:
            raise GridError(f"{source}: blocks must be a non-empty list of mappings, got {blocks!r}")
        named = [(f"{source}: blocks[{i}]", b) for i, b in enumerate(blocks)]
    else:
        named = [(source, top)]
    out = []
    for where, block in named:
        if not isinstance(block, dict):
            raise GridError(f"{where}: a block must be a mapping of grid keys to lists, got {block!r}")
        if not block:
            raise GridError(f"{where}: an empty block; give at least one grid key ({', '.join(GRID_KEYS)})")
        checked: dict[str, list[Any]] = {}
        for key, values in block.items():
            if key not in GRID_KEYS:
                raise GridError(f"{where}: unknown key {key!r}; valid keys: {', '.join(GRID_KEYS)} (and 'trials', "
                                "'blocks' at the top level)")
            vals = values if isinstance(values, list) else [values]
            if not vals:
                raise GridError(f"{where}: {key} has an empty list of values")
            vals = [_check_value(key, v, f"{where}: {key}[{i}]") for i, v in enumerate(vals)]
            if len(set(vals)) != len(vals):
                raise GridError(f"{where}: {key} lists a value twice: {vals!r}")
            checked[key] = vals
        out.append(checked)
    return {"trials": trials, "blocks": out}


def load_grid(path: str | Path) -> dict[str, Any]:
    """Read and validate a YAML grid file (:class:`GridError` naming the file, key and value)."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise GridError(f"cannot read grid file {path}: {exc.strerror or exc}") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise GridError(f"{path}: not valid YAML ({exc})") from None
    return validate_grid(raw, str(path))


def expand(grid: dict[str, Any]) -> list[dict[str, Any]]:
    """Every configuration of the grid (union of the blocks' factorials, first occurrence order)."""
    import itertools

    seen, out = set(), []
    for block in grid["blocks"]:
        axes = [block.get(k, [DEFAULTS[k]]) for k in KEY_ORDER]
        for combo in itertools.product(*axes):
            cfg = dict(zip(KEY_ORDER, combo))
            key = tuple(combo)
            if key not in seen:
                seen.add(key)
                out.append(cfg)
    return out


def fmt_opt(v: Any) -> str:
    """A number or ``None`` (``nan``) as text: ``"20"``, ``"none"``."""
    return "none" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:g}"


def fmt_value(v: Any) -> str:
    """A grid value for titles and tables (bools and strings as they are, numbers by :func:`fmt_opt`)."""
    if isinstance(v, (bool, np.bool_, str)):
        return str(v)
    return fmt_opt(float(v)) if v is not None else "none"

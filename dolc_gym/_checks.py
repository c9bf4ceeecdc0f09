"""Input checks shared by the settings classes: real numbers, pairs, bools and numeric arrays.

Every check raises ``ValueError`` with a message naming the field, what it accepts and what it
got, e.g. ``period_s must be a positive finite number of seconds (float), got True (bool)``. A
value of the wrong *type* raises :class:`SettingTypeError`, which is both a ``ValueError`` and a
``TypeError`` (so callers catching either keep working).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

__all__ = ["SettingTypeError", "is_real", "got", "real", "real_pair", "integer", "boolean", "real_array", "check_choice",
           "FINITE", "POSITIVE", "NON_NEGATIVE", "POSITIVE_OR_INF"]


class SettingTypeError(ValueError, TypeError):
    """A setting of the wrong type (a ``ValueError`` that is also a ``TypeError``)."""


FINITE: Callable[[float], bool] = math.isfinite
POSITIVE: Callable[[float], bool] = lambda x: math.isfinite(x) and x > 0  # noqa: E731
NON_NEGATIVE: Callable[[float], bool] = lambda x: math.isfinite(x) and x >= 0  # noqa: E731
#: Positive, ``inf`` allowed (a bound that may be "none"); NaN refused.
POSITIVE_OR_INF: Callable[[float], bool] = lambda x: x > 0  # noqa: E731


def is_real(value: Any) -> bool:
    """Whether ``value`` is a real number: int, float or a NumPy integer/float scalar, not a bool."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def got(value: Any) -> str:
    """``"True (bool)"``: a value and its type, for error messages."""
    return f"{value!r} ({type(value).__name__})"


def real(value: Any, name: str, accepts: str, ok: Callable[[float], bool] = FINITE) -> float:
    """``value`` as a float if it is a real number with ``ok(value)``; else raise naming ``name``."""
    if not is_real(value):
        raise SettingTypeError(f"{name} must be {accepts}, got {got(value)}")
    x = float(value)
    if not ok(x):
        raise ValueError(f"{name} must be {accepts}, got {value!r}")
    return x


def real_pair(value: Any, name: str, accepts: str, ok: Callable[[float], bool] = FINITE, *,
              scalar: bool = True, of: str = "one per joint") -> tuple[float, float]:
    """A pair of real numbers (``of``: what the two are), each passing ``ok``; with ``scalar`` a
    single real number stands for both.

    The one validator of per-joint pairs (gains, limits, scales, ranges): a real scalar, a list or
    tuple of two reals, or an int/float array of shape ``()``/``(2,)``; bools and strings raise
    :class:`SettingTypeError`. Callers wanting an array wrap it: ``np.array(real_pair(...))``.

    >>> real_pair(2, "kp", "non-negative and finite", NON_NEGATIVE)
    (2.0, 2.0)
    """
    if scalar and is_real(value):
        items: tuple[Any, ...] = (value, value)
    elif isinstance(value, np.ndarray) and value.dtype.kind in "iuf" and value.shape in (((), (2,)) if scalar else ((2,),)):
        items = tuple(np.broadcast_to(value, (2,)).tolist())
    elif isinstance(value, (list, tuple)) and len(value) == 2 and all(is_real(v) for v in value):
        items = tuple(value)
    else:
        form = "a real number or a pair of them" if scalar else "a pair of real numbers"
        raise SettingTypeError(f"{name} must be {accepts}: {form} ({of}), got {got(value)}")
    a, b = float(items[0]), float(items[1])
    if not (ok(a) and ok(b)):
        raise ValueError(f"{name} must be {accepts} ({of}), got {[a, b]}")
    return a, b


def integer(value: Any, name: str, accepts: str, ok: Callable[[int], bool] = lambda n: True) -> int:
    """``value`` as an int if it is an integer (not a bool) with ``ok(value)``; else raise."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise SettingTypeError(f"{name} must be {accepts}, got {got(value)}")
    if not ok(int(value)):
        raise ValueError(f"{name} must be {accepts}, got {value!r}")
    return int(value)


def boolean(value: Any, name: str) -> bool:
    """``value`` as a bool if it is ``True``/``False`` (or a NumPy bool); else raise."""
    if not isinstance(value, (bool, np.bool_)):
        raise SettingTypeError(f"{name} must be True or False (bool), got {got(value)}")
    return bool(value)


def real_array(value: Any, name: str, what: str) -> np.ndarray:
    """``value`` as a float64 array if it is real-valued (int or float dtype); bool, complex,
    string and object data raise ``ValueError`` naming ``name``."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of real numbers ({what}), got {type(value).__name__}: {exc}") from None
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be real numbers ({what}; float or int dtype), got dtype {a.dtype} "
                         f"from {type(value).__name__}")
    return a.astype(np.float64, copy=False)


def check_choice(value: Any, name: str, choices: tuple[str, ...]) -> str:
    """``value`` if it is one of the strings ``choices``; else raise naming ``name`` and the choices."""
    if not isinstance(value, str):
        raise SettingTypeError(f"{name} must be one of {list(choices)} (str), got {got(value)}")
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value

"""Zero-phase filtering of learning memories between trials (robust ILC / repetitive control)."""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

__all__ = ["zero_phase_lowpass"]


def zero_phase_lowpass(x: np.ndarray, cutoff_hz: float, dt_s: float, periodic: bool, order: int = 2,
                       axis: int = 0) -> np.ndarray:
    """Zero-phase Butterworth low-pass of a trial-long memory ``x`` along its time ``axis``.

    ``x`` is sampled every ``dt_s`` s along ``axis`` (e.g. ``(n, 2)`` with ``axis=0`` or a batch
    ``(B, n, 2)`` with ``axis=-2``).

    ``periodic=False`` uses forward-backward filtering (:func:`scipy.signal.filtfilt` with its
    default padding: odd extension by ``3 * max(len(a), len(b))`` samples, 9 for the default order,
    capped at ``n - 1`` for records too short for it) for trials that each start afresh; SciPy's
    standard choice, since no measurement favours a longer one. ``periodic=True`` applies the magnitude squared
    ``|H(f)|^2`` of the same Butterworth filter on the circular spectrum, for continuous repetitive
    operation where sample ``n`` wraps to sample 0. Either way the effective magnitude response is
    ``|H|^2`` (-6 dB at ``cutoff_hz``) with zero phase.
    """
    x = np.moveaxis(np.asarray(x, dtype=np.float64), axis, 0)
    fs = 1.0 / dt_s
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < 0.5 * fs):
        raise ValueError(f"memory filter cutoff must be in (0, {0.5 * fs}) Hz, got {cutoff_hz!r}")
    b, a = signal.butter(order, cutoff_hz, fs=fs)
    n = x.shape[0]
    if periodic:
        f = np.fft.rfftfreq(n, dt_s)
        _, h = signal.freqz(b, a, worN=f, fs=fs)
        gain = (np.abs(h) ** 2).reshape((-1,) + (1,) * (x.ndim - 1))
        y = np.fft.irfft(np.fft.rfft(x, axis=0) * gain, n=n, axis=0)
    else:
        padlen = min(n - 1, 3 * max(len(a), len(b)))  # SciPy's default, which refuses padlen >= n
        y = signal.filtfilt(b, a, x, axis=0, padtype="odd", padlen=padlen)
    return np.moveaxis(y, 0, axis)

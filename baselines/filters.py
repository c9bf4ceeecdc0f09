"""Zero-phase filtering of learning memories between trials (robust ILC / repetitive control)."""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["zero_phase_lowpass"]


def zero_phase_lowpass(x: np.ndarray, cutoff_hz: float, dt_s: float, periodic: bool, order: int = 2,
                       axis: int = 0) -> np.ndarray:
    """Zero-phase Butterworth low-pass of a trial-long memory ``x`` along its time ``axis``.

    ``x`` is sampled every ``dt_s`` s along ``axis`` (e.g. ``(n, 2)`` with ``axis=0`` or a batch
    ``(B, n, 2)`` with ``axis=-2``).

    ``periodic=False``, for trials that each start afresh: forward and backward with Gustafsson's
    initial conditions (:func:`scipy.signal.filtfilt` with ``method="gust"``: no padding, and
    forward-backward equals backward-forward), because odd padding, SciPy's default 9 samples or 90,
    measured worse at the trial edges (docs/convergence.md, "The memory filter's edges").
    ``periodic=True`` applies the magnitude squared ``|H(f)|^2`` of the same Butterworth filter on
    the circular spectrum, for continuous repetitive operation where sample ``n`` wraps to sample 0.
    Either way the effective magnitude response is ``|H|^2`` (-6 dB at ``cutoff_hz``) with zero phase.
    """
    from scipy import signal  # (lazily: scipy.signal costs a second of import time)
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
        y = _filtfilt_gust(b, a, x)
    return np.moveaxis(y, 0, axis)


@functools.lru_cache(maxsize=32)
def _gust_matrices(b: tuple[float, ...], a: tuple[float, ...], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gustafsson's ``pinv(M)`` ``(2 order, n)`` and ``W`` ``(n, 2 order)`` for records of ``n`` samples
    (the matrices of :func:`scipy.signal.filtfilt` with ``method="gust"``, whole impulse response)."""
    from scipy import signal  # (lazily: scipy.signal costs a second of import time)
    order = max(len(b), len(a)) - 1
    obs = np.zeros((n, order))  # the response to a unit initial state, zero input
    zi = np.zeros(order)
    zi[0] = 1.0
    obs[:, 0] = signal.lfilter(b, a, np.zeros(n), zi=zi)[0]
    for k in range(1, order):
        obs[k:, k] = obs[:-k, 0]
    s = signal.lfilter(b, a, obs[::-1], axis=0)
    m = np.hstack((s[::-1] - obs, obs[::-1] - s))
    w = np.hstack((s[::-1], obs[::-1]))
    pinv = np.linalg.pinv(m)
    pinv.flags.writeable = w.flags.writeable = False
    return pinv, w


def _filtfilt_gust(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``scipy.signal.filtfilt(b, a, x, axis=0, method="gust")`` (to rounding), with every column of
    ``x`` computed by the same operations whatever the other columns, so a batch of memories gives the
    bits of each memory filtered alone (SciPy's batched least squares does not)."""
    from scipy import signal  # (lazily: scipy.signal costs a second of import time)
    n = x.shape[0]
    pinv, w = _gust_matrices(tuple(b.tolist()), tuple(a.tolist()), n)
    y = signal.lfilter(b, a, signal.lfilter(b, a, x, axis=0)[::-1], axis=0)[::-1]  # forward-backward
    delta = signal.lfilter(b, a, signal.lfilter(b, a, x[::-1], axis=0)[::-1], axis=0) - y  # bf - fb
    col = (n,) + (1,) * (x.ndim - 1)
    for k in range(w.shape[1]):  # optimal initial states (sequential sums) and their response
        ic = np.add.accumulate(pinv[k].reshape(col) * delta, axis=0)[-1]
        y = y + w[:, k].reshape(col) * ic
    return y

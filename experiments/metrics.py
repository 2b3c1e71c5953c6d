"""Drivability measurements on traces, each with its formula and window.

Signals are sampled uniformly (the trace's output interval). The oscillating part of a signal
is what a zero-phase low-pass leaves out: ``osc(y) = y − filtfilt(butter₂(f_c), y)`` with
f_c = 2 Hz by default, well below the 3-13 Hz shuffle band and above the slow rise of speed
during a tip-in; filtering the whole trace keeps the filter's edge effects out of the windows.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, filtfilt

from plant.trace import Trace

DEFAULT_CUTOFF_HZ = 2.0


def oscillation(time: np.ndarray, values: np.ndarray, cutoff_hz: float = DEFAULT_CUTOFF_HZ):
    """The oscillating part y − lowpass(y): 2nd-order Butterworth run forwards and backwards."""
    dt = float(time[1] - time[0])
    nyquist = 0.5 / dt
    if not 0 < cutoff_hz < nyquist:
        raise ValueError(f"cutoff_hz = {cutoff_hz} must be in (0, {nyquist:g}) Hz")
    b, a = butter(2, cutoff_hz / nyquist)
    pad = min(3 * max(len(a), len(b)) * 50, len(values) - 1)
    return values - filtfilt(b, a, values, padlen=pad)


def _window(time: np.ndarray, t0: float, t1: float) -> np.ndarray:
    sel = (time >= t0) & (time <= t1)
    if np.count_nonzero(sel) < 3:
        raise ValueError(f"window [{t0:g}, {t1:g}] s holds fewer than 3 samples")
    return sel


def dominant_frequency(time: np.ndarray, osc: np.ndarray, t0: float, t1: float) -> float:
    """Frequency [Hz] from the mean spacing of upward zero crossings of ``osc`` in [t0, t1],
    each crossing located by linear interpolation. NaN if fewer than 3 crossings."""
    sel = _window(time, t0, t1)
    t, y = time[sel], osc[sel]
    k = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    if k.size < 3:
        return float("nan")
    tc = t[k] - y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])
    return float(1.0 / np.mean(np.diff(tc)))


def peak_to_peak(time: np.ndarray, values: np.ndarray, t0: float, t1: float) -> float:
    """max − min of ``values`` over [t0, t1]."""
    return float(np.ptp(values[_window(time, t0, t1)]))


def after_last_closure(trace: Trace) -> float | None:
    """Time of the last backlash closure [s], or None when nothing closed."""
    closures = trace.closures()
    return closures[-1].time if closures else None


def shuffle_p2p(trace: Trace, window_s: float = 1.0, cutoff_hz: float = DEFAULT_CUTOFF_HZ):
    """Peak-to-peak of the oscillating part of vehicle acceleration [m/s²] over ``window_s``
    after the last closure (from the start of the trace when nothing closed)."""
    t = trace.time
    t0 = after_last_closure(trace)
    t0 = t[0] if t0 is None else t0
    osc = oscillation(t, trace["vehicle_acceleration"], cutoff_hz)
    return peak_to_peak(t, osc, t0, min(t0 + window_s, t[-1]))

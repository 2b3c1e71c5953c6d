"""Drivability measurements on traces, each with its formula and window.

Signals are sampled uniformly (the trace's output interval). The oscillating part of a signal
is what a zero-phase low-pass leaves out: ``osc(y) = y − filtfilt(butter₂(f_c), y)`` with
f_c = 2 Hz by default, well below the 3-13 Hz shuffle band and above the slow rise of speed
during a tip-in; filtering the whole trace keeps the filter's edge effects out of windows that
end before the trace does (a window that reaches the last sample still sees them).
The same zero-phase Butterworth (:func:`zero_phase_butterworth`) serves every filtered
metric, here and in :mod:`torqueshape.experiments.deviation`.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, filtfilt

from torqueshape.plant.trace import Trace

__all__ = [
    "DEFAULT_CUTOFF_HZ",
    "IMPACT_WINDOW_S",
    "METRIC_NAMES",
    "RESIDUAL_DELAY_S",
    "RESPONSE_FRACTION",
    "SETTLING_FRACTION",
    "SHUFFLE_WINDOW_S",
    "TIMING_NAMES",
    "after_last_closure",
    "dominant_frequency",
    "drivability_metrics",
    "iso2631_wd_filter",
    "oscillation",
    "peak_to_peak",
    "response_time",
    "settling_time",
    "shuffle_p2p",
    "solve_time_summary",
    "vdv",
    "zero_phase_butterworth",
]

DEFAULT_CUTOFF_HZ = 2.0


def zero_phase_butterworth(time: np.ndarray, values: np.ndarray, cutoff_hz: float | tuple,
                           btype: str = "lowpass") -> np.ndarray:
    """A 2nd-order Butterworth at ``cutoff_hz`` [Hz] (a (low, high) pair for ``btype="band"``)
    run forwards and backwards: zero phase, gain abs(H(f))², 0.5 at a cut-off.

    The ends take Gustafsson's initial conditions (SciPy's ``filtfilt(method="gust")``), which
    make the forward-backward and the backward-forward passes agree: no padding length to
    choose, and a trend that runs to the end of the trace is not bent there.
    """
    rate = 1.0 / float(time[1] - time[0])
    nyquist = 0.5 * rate
    for edge in np.atleast_1d(cutoff_hz):
        if not 0.0 < edge < nyquist:
            raise ValueError(f"cutoff_hz = {edge} must be in (0, {nyquist:g}) Hz")
    b, a = butter(2, cutoff_hz, btype=btype, fs=rate)
    return filtfilt(b, a, values, method="gust")


def oscillation(time: np.ndarray, values: np.ndarray, cutoff_hz: float = DEFAULT_CUTOFF_HZ):
    """The oscillating part y − lowpass(y) of ``values``, the low-pass
    :func:`zero_phase_butterworth` at ``cutoff_hz``."""
    return values - zero_phase_butterworth(time, values, cutoff_hz)


def _inside(time: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """The samples in [t0, t1], both ends included: every window here."""
    return (time >= t0) & (time <= t1)


def _window(time: np.ndarray, t0: float, t1: float) -> np.ndarray:
    sel = _inside(time, t0, t1)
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


def _peak_to_peak_or_zero(time: np.ndarray, values: np.ndarray, t0: float, t1: float) -> float:
    """:func:`peak_to_peak` over [t0, t1], or 0 where the window holds fewer than 3 samples (a
    closure at the end of the run leaves no time to ring in)."""
    sel = _inside(time, t0, t1)
    return float(np.ptp(values[sel])) if np.count_nonzero(sel) >= 3 else 0.0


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


# ---- drivability metrics of a run ---------------------------------------------------------

METRIC_NAMES = (
    "clunk_rad_s", "clunk_transmission_rad_s", "clunk_final_drive_rad_s",
    "impact_torque_rate_nm_s", "jerk_peak_m_s3", "jerk_rms_m_s3", "vdv_m_s175",
    "shuffle_p2p_m_s2", "shuffle_residual_p2p_m_s2", "shuffle_settling_s", "response_time_s",
    "traversal_time_s",
    "fallbacks",
)
#: wall-clock figures: kept out of the metrics (which two identical runs reproduce byte for
#: byte), written to their own ``timing.csv``
TIMING_NAMES = ("solve_ms_median", "solve_ms_p99")
IMPACT_WINDOW_S = 0.05
SHUFFLE_WINDOW_S = 1.0
# the residual shuffle leaves out the first 250 ms after the last closure: the acceleration's
# own rise (≈0.1 s for a fast response) passes the 2 Hz high-pass as "oscillation" too
RESIDUAL_DELAY_S = 0.25
SETTLING_FRACTION = 0.1
RESPONSE_FRACTION = 0.9


def iso2631_wd_filter(fs: float) -> np.ndarray:
    """ISO 2631-1 Wd weighting (horizontal whole-body) as second-order sections at ``fs``.

    Band limiting: 2nd-order high-pass at 0.4 Hz and low-pass at 100 Hz (Butterworth, Q=1/√2);
    acceleration-velocity transition H(s) = (1 + s/ω₃)/(1 + s/(Q₄ω₄) + s²/ω₄²) with
    f₃ = f₄ = 2 Hz, Q₄ = 0.63. Bilinear transform of the poles and zeros, with the 100 Hz
    corner pre-warped; sections rather than one polynomial, whose coefficients would lose the
    0.4 Hz poles to round-off at a high ``fs``.
    """
    from scipy.signal import bilinear_zpk, zpk2sos

    w1, w2, w3, w4 = (2 * np.pi * f for f in (0.4, 100.0, 2.0, 2.0))
    q4 = 0.63
    w2 = 2 * fs * np.tan(w2 / (2 * fs))
    q = 1 / np.sqrt(2)
    # H(s) = s²/(s² + w1/q·s + w1²) · w2²/(s² + w2/q·s + w2²) · w4²/w3·(s + w3)/(s² + w4/q4·s + w4²)
    zeros = np.array([0.0, 0.0, -w3])
    poles = np.concatenate([np.roots([1, w1 / q, w1**2]), np.roots([1, w2 / q, w2**2]),
                            np.roots([1, w4 / q4, w4**2])])
    gain = w2**2 * w4**2 / w3
    return zpk2sos(*bilinear_zpk(zeros, poles, gain, fs))


def vdv(time: np.ndarray, acceleration: np.ndarray) -> float:
    """Vibration dose value (∫ a_w⁴ dt)^¼ [m/s^1.75], a_w the Wd-weighted a − a(t₀) (the
    filter starts from rest on the first sample)."""
    from scipy.signal import sosfilt

    dt = float(time[1] - time[0])
    aw = sosfilt(iso2631_wd_filter(1.0 / dt), acceleration - acceleration[0])
    return float((np.sum(aw**4) * dt) ** 0.25)


def response_time(time: np.ndarray, acceleration: np.ndarray, t_change: float,
                  a_start: float, a_final: float) -> float:
    """First time from ``t_change`` on that a has covered 90% of (a_final − a_start), minus
    ``t_change`` [s]; 0 when nothing is to change, NaN if it never does."""
    change = a_final - a_start
    if change == 0:
        return 0.0
    target = a_start + RESPONSE_FRACTION * change
    hit = np.flatnonzero((time >= t_change) & (np.sign(change) * (acceleration - target) >= 0))
    return float(time[hit[0]] - t_change) if hit.size else float("nan")


def settling_time(time: np.ndarray, osc: np.ndarray, t0: float, t_end: float) -> float:
    """Time from t0 until abs(osc) stays below 10% of its peak after t0 [s]."""
    sel = _inside(time, t0, t_end)
    if not np.any(sel):
        return 0.0
    t, y = time[sel], np.abs(osc[sel])
    peak = y.max()
    if peak == 0:
        return 0.0
    above = np.flatnonzero(y > SETTLING_FRACTION * peak)
    return float(t[above[-1]] - t0)


def drivability_metrics(trace: Trace, *, t_change: float, a_final: float, gear_ratio: float,
                        window: tuple[float, float] | None = None,
                        fallbacks: int = 0) -> dict[str, float]:
    """Every metric of METRIC_NAMES for one run (formulas in each helper's docstring).

    Window [t0, t1] (default: request change → end). Clunk: the largest abs(relative speed)
    at a closure inside the window, at the element's output shaft (transmission: its input-side
    relative speed / i_t; final drive: at its output). Impact torque rate: peak abs(dT/dt) of the
    half-shaft torque within 50 ms after each closure. Jerk peak/RMS: the model's jerk over the
    window. Shuffle: peak-to-peak of the oscillating part of acceleration over 1 s after the
    last closure (residual: the same from 250 ms after it, the ringing without the rise),
    settling when it stays below 10% of its peak. Traversal: first gap opening to
    last closure in the window.
    """
    t = trace.time
    t0, t1 = window if window is not None else (t_change, float(t[-1]))
    sel = _inside(t, t0, t1)
    closures = [e for e in trace.closures() if t0 <= e.time <= t1]
    tx = [abs(e.rel_speed) / abs(gear_ratio) for e in closures if e.element == "transmission"]
    fd = [abs(e.rel_speed) for e in closures if e.element == "final_drive"]
    torque = trace["driveshaft_torque"]
    rate = np.abs(np.gradient(torque, t))
    impact = max((float(rate[(t >= e.time) & (t <= e.time + IMPACT_WINDOW_S)].max(initial=0.0))
                  for e in closures), default=0.0)
    jerk = trace["vehicle_jerk"][sel]
    accel = trace["vehicle_acceleration"]
    osc = oscillation(t, accel)
    last = closures[-1].time if closures else t0
    end = min(last + SHUFFLE_WINDOW_S, t1)
    p2p = _peak_to_peak_or_zero(t, osc, last, end)
    residual = _peak_to_peak_or_zero(t, osc, last + RESIDUAL_DELAY_S, end)
    # (an opening after the window's last closure, or after t1, opens no traversal in it)
    openings = [e.time for e in trace.events if e.kind == "opening" and e.time >= t0]
    traversal = max(closures[-1].time - openings[0], 0.0) if closures and openings else 0.0
    a_start = float(np.interp(t_change, t, accel))
    return {
        "clunk_rad_s": max(tx + fd, default=0.0),
        "clunk_transmission_rad_s": max(tx, default=0.0),
        "clunk_final_drive_rad_s": max(fd, default=0.0),
        "impact_torque_rate_nm_s": impact,
        "jerk_peak_m_s3": float(np.max(np.abs(jerk))),
        "jerk_rms_m_s3": float(np.sqrt(np.mean(jerk**2))),
        "vdv_m_s175": vdv(t[sel], accel[sel]),
        "shuffle_p2p_m_s2": p2p,
        "shuffle_residual_p2p_m_s2": residual,
        "shuffle_settling_s": settling_time(t, osc, last, t1),
        "response_time_s": response_time(t, accel, t_change, a_start, a_final),
        "traversal_time_s": float(traversal),
        "fallbacks": float(fallbacks),
    }


def solve_time_summary(solve_ms: list[float] | None) -> dict[str, float]:
    """The controller steps' wall-clock times [ms]: median and 99th percentile (NaN without
    any), the keys of TIMING_NAMES."""
    solve = np.asarray(solve_ms or [], dtype=float)
    return {"solve_ms_median": float(np.median(solve)) if solve.size else float("nan"),
            "solve_ms_p99": float(np.percentile(solve, 99)) if solve.size else float("nan")}

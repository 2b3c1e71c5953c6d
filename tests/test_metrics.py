"""Metrics on signals whose answer is known analytically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torqueshape.experiments.metrics import (
    after_last_closure,
    dominant_frequency,
    drivability_metrics,
    oscillation,
    peak_to_peak,
    response_time,
    settling_time,
    shuffle_p2p,
    vdv,
    zero_phase_butterworth,
)
from torqueshape.plant.trace import BacklashEvent, Trace

T = np.arange(0.0, 4.0 + 1e-12, 1e-3)


def _trace(accel=None, jerk=None, torque=None, events=(), time=T):
    z = np.zeros_like(time)
    sig = {"vehicle_acceleration": z if accel is None else accel,
           "vehicle_jerk": z if jerk is None else jerk,
           "driveshaft_torque": z if torque is None else torque}
    units = {"vehicle_acceleration": "m/s²", "vehicle_jerk": "m/s³", "driveshaft_torque": "N·m"}
    return Trace(time, sig, units, list(events))


def test_shuffle_of_a_pure_sine_is_twice_its_amplitude_at_its_frequency():
    a = 1.0 + 0.3 * np.sin(2 * np.pi * 7.5 * T)  # on top of a constant acceleration
    osc = oscillation(T, a)
    # reference: the sine's exact 7.5 Hz; a 3 s window zero-padded resolves ~1 mHz
    assert dominant_frequency(T, osc, 0.5, 3.5) == pytest.approx(7.5, abs=0.01)
    closure = BacklashEvent(1.0, "final_drive", "closing", "positive", 1.0)
    m = drivability_metrics(_trace(a, events=[closure]), t_change=0.5, a_final=1.0,
                            gear_ratio=1.52)
    # reference: 2·0.3 exactly; the 2 Hz high-pass passes 7.5 Hz at > 0.98 of its amplitude
    assert m["shuffle_p2p_m_s2"] == pytest.approx(0.6, rel=0.02)


def test_response_time_of_a_known_ramp():
    # acceleration ramps from 0 to 2 m/s² between 1.0 and 1.5 s: 90% at 1.45 s
    a = np.clip((T - 1.0) / 0.5, 0, 1) * 2.0
    # reference: the ramp's exact 0.45 s; the crossing is found on the 1 ms grid (±1 sample)
    assert response_time(T, a, 1.0, 0.0, 2.0) == pytest.approx(0.45, abs=1.5e-3)
    # a downward change is measured the same way
    assert response_time(T, -a, 1.0, 0.0, -2.0) == pytest.approx(0.45, abs=1.5e-3)
    assert math.isnan(response_time(T, a, 1.0, 0.0, 5.0))  # never reaches 90% of 5


def test_clunk_is_the_largest_closure_speed_at_the_output_shaft():
    ev = [BacklashEvent(1.1, "transmission", "opening", "negative", 0.1),
          BacklashEvent(1.2, "transmission", "closing", "positive", 6.08),
          BacklashEvent(1.3, "final_drive", "closing", "positive", 2.5),
          BacklashEvent(3.9, "final_drive", "closing", "positive", 9.0)]  # outside the window
    m = drivability_metrics(_trace(np.zeros_like(T), events=ev), t_change=1.0, a_final=0.0,
                            gear_ratio=1.52, window=(1.0, 3.0))
    assert m["clunk_transmission_rad_s"] == pytest.approx(4.0)  # 6.08 / 1.52
    assert m["clunk_final_drive_rad_s"] == pytest.approx(2.5)
    assert m["clunk_rad_s"] == pytest.approx(4.0)
    assert m["traversal_time_s"] == pytest.approx(0.2)  # first opening → last closure


def test_impact_torque_rate_after_a_synthetic_closure():
    torque = np.where(T < 1.2, 0.0, np.minimum((T - 1.2) * 5000.0, 500.0))  # 5 kN·m/s for 0.1 s
    ev = [BacklashEvent(1.2, "final_drive", "closing", "positive", 1.0)]
    m = drivability_metrics(_trace(np.zeros_like(T), torque=torque, events=ev), t_change=1.0,
                            a_final=0.0, gear_ratio=1.0)
    # reference: the ramp's exact 5 kN·m/s; a finite difference of a straight line: round-off
    assert m["impact_torque_rate_nm_s"] == pytest.approx(5000.0, rel=1e-6)


def test_jerk_peak_and_rms_of_a_sine():
    j = 10.0 * np.sin(2 * np.pi * 5 * T)
    m = drivability_metrics(_trace(np.zeros_like(T), jerk=j), t_change=0.0, a_final=0.0,
                            gear_ratio=1.0)
    # reference: amplitude 10 and RMS 10/√2 exactly; on a 1 ms grid a 5 Hz sine's sampled peak is
    # within cos(π·5e-3) − 1 ≈ 1.2e-4 and its RMS over whole periods within round-off
    assert m["jerk_peak_m_s3"] == pytest.approx(10.0, rel=1e-4)
    assert m["jerk_rms_m_s3"] == pytest.approx(10.0 / math.sqrt(2), rel=1e-3)


def test_vdv_scales_linearly_and_ignores_a_constant():
    a = 0.5 * np.sin(2 * np.pi * 2.0 * T)
    v1, v2 = vdv(T, a), vdv(T, 2 * a)
    # reference: VDV is homogeneous of degree 1, exactly; round-off of a 4th-power sum
    assert v2 == pytest.approx(2 * v1, rel=1e-9)
    assert vdv(T, np.full_like(T, 3.0)) == 0.0
    # a steady sine comes out of Wd scaled by |Wd(2 Hz)| (0.890, ISO 8041's weighting), so
    # VDV = |Wd|·(∫a⁴)^¼; the filters' start from rest costs 0.1% over these 4 s: 0.5% bound
    flat = (np.sum(a**4) * 1e-3) ** 0.25
    assert v1 == pytest.approx(_wd_analog(2.0) * flat, rel=5e-3)


def test_settling_time_of_a_decaying_oscillation():
    osc = np.where(T >= 1.0, np.exp(-(T - 1.0) / 0.2) * np.sin(2 * np.pi * 7 * (T - 1.0)), 0.0)
    ts = settling_time(T, osc, 1.0, 4.0)
    assert ts == pytest.approx(0.2 * math.log(10), abs=0.08)  # envelope reaches 10% at τ·ln10


def test_residual_shuffle_leaves_out_the_rise_but_keeps_the_ringing():
    """A clean 0.1 s rise of acceleration after the closure reads as 'shuffle' through the 2 Hz
    high-pass; the residual (from 250 ms on) does not see it, but sees ringing that lasts."""
    closure = [BacklashEvent(1.0, "final_drive", "closing", "positive", 1.0)]
    rise = np.clip((T - 1.0) / 0.1, 0, 1)
    m = drivability_metrics(_trace(rise, events=closure), t_change=0.5, a_final=1.0,
                            gear_ratio=1.52)
    assert m["shuffle_p2p_m_s2"] > 0.3
    assert m["shuffle_residual_p2p_m_s2"] < 0.1 * m["shuffle_p2p_m_s2"]
    ring = rise + 0.2 * np.sin(2 * np.pi * 7.0 * (T - 1.0)) * np.exp(-(T - 1.0) / 2.0) * (T > 1.0)
    m = drivability_metrics(_trace(ring, events=closure), t_change=0.5, a_final=1.0,
                            gear_ratio=1.52)
    # reference: the envelope at 250 ms, 2·0.2·e^(−0.125); a peak-to-peak of a decaying sine
    # reads up to half a period's decay (e^(−0.071/2) ≈ 0.965) and the high-pass's phase: 10%
    assert m["shuffle_residual_p2p_m_s2"] == pytest.approx(2 * 0.2 * math.exp(-0.25 / 2.0),
                                                          rel=0.1)


def test_the_shuffle_window_opens_at_the_last_closure_of_several():
    """A 7.5 Hz ring of 0.3 m/s² amplitude that stops at 1.6 s, with closures at 1.0 s (first)
    and 2.0 s (last): the shuffle window [2.0, 3.0] s holds only the 0.05 m/s² ring after it.
    A window from the first closure would see 0.6 m/s² peak to peak."""
    ring = np.where(T < 1.6, 0.3, 0.05) * np.sin(2 * np.pi * 7.5 * T)
    a = 1.0 + ring
    events = [BacklashEvent(1.0, "transmission", "closing", "positive", 1.0),
              BacklashEvent(1.2, "transmission", "opening", "positive", 0.5),
              BacklashEvent(2.0, "final_drive", "closing", "positive", 1.0)]
    m = drivability_metrics(_trace(a, events=events), t_change=0.5, a_final=1.0,
                            gear_ratio=1.52)
    # the 2 Hz high-pass passes 7.5 Hz at > 0.97 of its amplitude: 2·0.05 within 5%
    assert m["shuffle_p2p_m_s2"] == pytest.approx(0.1, rel=0.05)
    assert m["traversal_time_s"] == pytest.approx(2.0 - 1.2)
    # the reproduction's shuffle (a whole trace, no window): the same from the last closure
    trace = _trace(a, events=events)
    assert after_last_closure(trace) == 2.0
    assert shuffle_p2p(trace) == pytest.approx(0.1, rel=0.05)
    # over a shorter window, and with a cut-off above the ring, which then is no oscillation
    assert shuffle_p2p(trace, window_s=0.2) == pytest.approx(0.1, rel=0.05)
    assert shuffle_p2p(trace, cutoff_hz=30.0) < 0.01


def test_the_reproductions_shuffle_reads_from_the_trace_start_when_nothing_closed():
    """No closure: the window is the trace's first second, [0, 1] s, which holds only the small
    ring (2·0.05 m/s² peak to peak); the big one (2·0.3) comes after 1.6 s."""
    ring = np.where(T < 1.6, 0.05, 0.3) * np.sin(2 * np.pi * 7.5 * T)
    trace = _trace(1.0 + ring)
    assert after_last_closure(trace) is None
    # reference: 2·0.05; the 2 Hz high-pass passes 7.5 Hz at > 0.97, and its start-up at the
    # trace's first sample adds under a tenth of the ring there: 10%
    assert shuffle_p2p(trace) == pytest.approx(0.1, rel=0.1)
    # reference: 2·0.3, the big ring inside a longer window (5%: the high-pass's gain)
    assert shuffle_p2p(trace, window_s=2.5) == pytest.approx(0.6, rel=0.05)


def _wd_analog(f: float) -> float:
    """|Wd(j2πf)| from the ISO 8041 parameters of the weighting (band limiting 0.4 Hz and
    100 Hz, Q = 1/√2; a-v transition f₃ = f₄ = 2 Hz, Q₄ = 0.63; no upward step), evaluated
    directly: an implementation independent of the digital filter's."""
    s = 2j * math.pi * f
    w1, w2, w3, w4 = (2 * math.pi * x for x in (0.4, 100.0, 2.0, 2.0))
    q, q4 = 1 / math.sqrt(2), 0.63
    high = s**2 / (s**2 + w1 / q * s + w1**2)
    low = w2**2 / (s**2 + w2 / q * s + w2**2)
    transition = (1 + s / w3) / (1 + s / (q4 * w4) + s**2 / w4**2)
    return abs(high * low * transition)


@pytest.mark.parametrize("f", [0.5, 1.0, 2.0, 4.0, 7.5, 8.0, 12.5, 20.0])
def test_the_wd_filter_follows_the_iso_8041_weighting(f):
    """At 1 kHz sampling the digital Wd (bilinear) is within 1% of the analog weighting over the
    band the shuffle and jerk live in (the bilinear's warping grows towards the 100 Hz corner)."""
    from scipy.signal import sosfreqz

    from torqueshape.experiments.metrics import iso2631_wd_filter

    fs = 1000.0
    _, h = sosfreqz(iso2631_wd_filter(fs), worN=[2 * math.pi * f / fs])
    assert abs(h[0]) == pytest.approx(_wd_analog(f), rel=0.01)


def test_the_wd_weighting_has_the_standards_value_at_its_reference_frequency():
    """Wd at 100 rad/s (15.915 Hz) is 0.1261, as tabulated for ISO 2631-1 Wd; the analog form
    within 0.1% (the table's four digits), the digital filter within 0.5%."""
    from scipy.signal import sosfreqz

    from torqueshape.experiments.metrics import iso2631_wd_filter

    f = 100.0 / (2 * math.pi)
    assert _wd_analog(f) == pytest.approx(0.1261, rel=1e-3)
    sos = iso2631_wd_filter(1000.0)
    _, h = sosfreqz(sos, worN=[100.0 / 1000.0])
    assert abs(h[0]) == pytest.approx(0.1261, rel=5e-3)


@pytest.mark.parametrize("f", [1.0, 2.0, 4.0])
def test_the_low_pass_is_zero_phase_with_the_butterworths_squared_gain(f):
    """filtfilt of a sine: the same sine times abs(H(f))² = 1/(1 + (f/f_c)⁴), in phase, away
    from the ends. Reference: the analogue 2nd-order Butterworth; the bilinear transform's
    frequency warping at 1 kHz moves the gain by under 1e-4, hence 5e-4."""
    y = np.sin(2 * np.pi * f * T)
    inner = (T > 1.0) & (T < 3.0)
    want = y / (1 + (f / 2.0) ** 4)
    np.testing.assert_allclose(zero_phase_butterworth(T, y, 2.0)[inner], want[inner], atol=5e-4)
    np.testing.assert_allclose(oscillation(T, y)[inner], (y - want)[inner], atol=5e-4)


def test_the_band_pass_passes_its_centre_whole_and_its_edges_at_half():
    """2nd-order band-pass over (5, 11.25) Hz, forwards and backwards: gain 1 at the geometric
    centre 7.5 Hz and abs(H)² = 1/2 at each edge, the −3 dB points, squared by the two passes.
    Reference: the analogue prototype; SciPy's ``butter`` pre-warps the edges to these digital
    frequencies, so what is left is the ends' start-up, decayed after 1 s: 1e-4."""
    inner = (T > 1.0) & (T < 3.0)
    for f, gain in ((7.5, 1.0), (5.0, 0.5), (11.25, 0.5)):
        y = np.sin(2 * np.pi * f * T)
        got = zero_phase_butterworth(T, y, (5.0, 11.25), btype="band")
        np.testing.assert_allclose(got[inner], gain * y[inner], atol=1e-4)


def test_the_oscillation_does_not_depend_on_when_the_trace_starts():
    """The sample rate comes from the spacing of the samples, not from their times: the trace
    shifted by 10 s gives the same oscillation. Reference: the unshifted run; 10.001 − 10.000
    is 1 ms to 6e-16 s, a relative 6e-13 in the cut-off, which moves the result by ~1e-12:
    1e-10."""
    y = 1.0 + 0.3 * np.sin(2 * np.pi * 7.5 * T) + 0.2 * T
    np.testing.assert_allclose(oscillation(T + 10.0, y), oscillation(T, y), atol=1e-10)


@pytest.mark.parametrize("cutoff", [0.0, -1.0, 500.0, 800.0, (0.0, 5.0), (5.0, 500.0)])
def test_a_cutoff_outside_the_open_band_to_nyquist_is_refused_by_name(cutoff):
    btype = "band" if isinstance(cutoff, tuple) else "lowpass"
    with pytest.raises(ValueError, match=r"cutoff_hz = .* must be in \(0, 500\) Hz"):
        zero_phase_butterworth(T, np.sin(T), cutoff, btype=btype)


def test_a_cutoff_below_one_hertz_is_accepted():
    y = np.sin(2 * np.pi * 0.1 * T)
    assert np.all(np.isfinite(oscillation(T, y, cutoff_hz=0.5)))


@pytest.mark.parametrize("f,phase", [(7.5, 0.3), (7.3, 1.0), (5.1, 2.0)])
def test_the_dominant_frequency_locates_each_crossing_by_interpolation(f, phase):
    """A sine whose crossings fall between samples, over a window that is no whole number of
    periods. Reference: its frequency; linear interpolation across a zero of a sine sampled at
    1 ms misplaces a crossing by O((ω·dt)²·dt), under 1e-6 s, hence 1e-5 Hz."""
    y = np.sin(2 * np.pi * f * T + phase)
    assert dominant_frequency(T, y, 0.5, 3.5) == pytest.approx(f, abs=1e-5)


def test_a_sample_exactly_at_zero_is_one_crossing_not_two():
    """A triangle wave through exact zeros (−1, 0, 1 on three samples): each upward crossing is
    counted once, at the zero sample, at 10 Hz (reference: the wave's period, 100 samples)."""
    n = np.arange(T.size)
    y = np.abs((n % 100) - 50.0) - 25.0  # rising through zero at n ≡ 75 (mod 100)
    assert y[75] == 0.0 and y[74] < 0 < y[76]
    assert dominant_frequency(T, y, 0.5, 3.5) == pytest.approx(10.0, abs=1e-9)


def test_three_crossings_give_a_frequency_and_two_give_nan():
    """The mean spacing needs two intervals: three upward crossings of a 1 Hz sine in a window
    of 2.5 s give 1 Hz; two, in a window of 1.5 s, give NaN."""
    y = np.sin(2 * np.pi * 1.0 * T - 0.5)
    assert dominant_frequency(T, y, 0.0, 2.5) == pytest.approx(1.0, abs=1e-5)
    assert math.isnan(dominant_frequency(T, y, 0.0, 1.5))


def test_a_window_needs_three_samples_its_ends_included():
    """[t0, t0 + 2·dt] holds exactly three samples, its ends included, and is accepted; one
    sample shorter is refused with the window named."""
    y = np.arange(T.size, dtype=float)
    assert peak_to_peak(T, y, T[10], T[12]) == 2.0
    with pytest.raises(ValueError, match=r"window \[0\.01, 0\.011\] s holds fewer than 3"):
        peak_to_peak(T, y, T[10], T[11])


# ---- every window's ends, on a trace that starts at 10 s (times of samples, not indices) ----

T10 = 10.0 + np.arange(3001) * 1e-3  # 10 … 13 s
DT = 1e-3


def _trace10(**signals):
    return _trace(time=T10, **signals)


def _close(time, element="final_drive", speed=1.0):
    return BacklashEvent(time, element, "closing", "positive", speed)


def _m(trace, **kw):
    kw.setdefault("t_change", float(T10[1000]))
    return drivability_metrics(trace, a_final=0.0, gear_ratio=2.0, **kw)


def test_the_window_holds_both_its_end_samples_and_nothing_beyond():
    """Jerk at exactly t0 and t1 counts; one sample outside either end does not."""
    i0, i1 = 1000, 2000
    window = (float(T10[i0]), float(T10[i1]))
    for i, seen in ((i0, True), (i1, True), (i0 - 1, False), (i1 + 1, False)):
        jerk = np.zeros_like(T10)
        jerk[i] = 7.0
        m = _m(_trace10(jerk=jerk), window=window)
        assert m["jerk_peak_m_s3"] == (7.0 if seen else 0.0), i


def test_closures_on_the_windows_ends_count_and_outside_do_not():
    i0, i1 = 1000, 2000
    window = (float(T10[i0]), float(T10[i1]))
    for t, seen in ((T10[i0], True), (T10[i1], True), (T10[i0] - DT / 2, False),
                    (T10[i1] + DT / 2, False)):
        m = _m(_trace10(events=[_close(float(t), speed=3.0)]), window=window)
        assert m["clunk_rad_s"] == (3.0 if seen else 0.0), t


def test_the_default_window_runs_from_the_request_change_to_the_last_sample():
    """No window: [t_change, t[-1]]: a closure on the last sample counts, one before the
    change does not; jerk on the last sample counts."""
    last = float(T10[-1])
    m = _m(_trace10(events=[_close(last, speed=2.0), _close(float(T10[999]), speed=5.0)]))
    assert m["clunk_rad_s"] == 2.0
    jerk = np.zeros_like(T10)
    jerk[-1] = 4.0
    assert _m(_trace10(jerk=jerk))["jerk_peak_m_s3"] == 4.0


def _torque_step_between(i):
    """A torque step of 1 N·m between samples i − 1 and i: np.gradient puts 1/(2·dt) at
    samples i − 1 and i, and zero everywhere else (central differences)."""
    return np.where(np.arange(T10.size) >= i, 1.0, 0.0)


def test_the_impact_window_is_the_closure_sample_to_fifty_ms_after_it_inclusive():
    """Reference: the central difference of a unit step, 1/(2·dt) = 500 N·m/s, at the two
    samples beside it (round-off only)."""
    k = 1200
    closure = _close(float(T10[k]))
    # the step's rate on the closure's own sample (and the one before it)
    m = _m(_trace10(torque=_torque_step_between(k), events=[closure]))
    assert m["impact_torque_rate_nm_s"] == pytest.approx(500.0, rel=1e-9)
    # the step's rate on the sample 50 ms after the closure (T10 holds it exactly) and after it
    assert T10[k + 50] == T10[k] + 0.05
    m = _m(_trace10(torque=_torque_step_between(k + 51), events=[closure]))
    assert m["impact_torque_rate_nm_s"] == pytest.approx(500.0, rel=1e-9)
    # one sample later, and rates before the closure, are outside its window
    # (reference: zero; np.gradient weighs the round-off in the times near 10 s: 1e-9)
    for i in (k + 52, k - 1, 500):
        m = _m(_trace10(torque=_torque_step_between(i), events=[closure]))
        assert m["impact_torque_rate_nm_s"] == pytest.approx(0.0, abs=1e-9), i
    # no closure, no impact, whatever the torque does
    assert _m(_trace10(torque=_torque_step_between(k)))["impact_torque_rate_nm_s"] == 0.0


def test_a_shuffle_window_of_fewer_than_three_samples_reads_zero():
    """The shuffle window runs from the last closure for 1 s or to t1, its ends included (the
    residual likewise from 250 ms on): with two samples in it the shuffle reads 0, with three
    their peak to peak."""
    ring = 0.3 * np.sin(2 * np.pi * 7.5 * (T10 - 10.0) + 0.4)
    osc = oscillation(T10, 1.0 + ring)
    t1 = float(T10[2000])
    window = (float(T10[1000]), t1)
    for closure_at, read in ((1999, False), (1998, True)):
        m = _m(_trace10(accel=1.0 + ring, events=[_close(float(T10[closure_at]))]),
               window=window)
        want = float(np.ptp(osc[closure_at:2001])) if read else 0.0
        assert m["shuffle_p2p_m_s2"] == pytest.approx(want, rel=1e-12), closure_at
    # the residual's window opens 250 ms after the closure: a closure at sample i leaves
    # samples from i + 250 (to round-off in the times) to 2000
    for closure_at in (1749, 1748, 1700):
        m = _m(_trace10(accel=1.0 + ring, events=[_close(float(T10[closure_at]))]),
               window=window)
        rest = T10 >= T10[closure_at] + 0.25
        held = rest & (T10 <= t1)
        want = float(np.ptp(osc[held])) if np.count_nonzero(held) >= 3 else 0.0
        assert m["shuffle_residual_p2p_m_s2"] == pytest.approx(want, rel=1e-12), closure_at
        assert (want > 0.0) == (closure_at <= 1748)


def test_traversal_counts_openings_inside_the_window_before_the_last_closure():
    i0 = 1000
    window = (float(T10[i0]), float(T10[2500]))

    def opening(t):
        return BacklashEvent(t, "final_drive", "opening", "positive", 0.5)

    def traversal(events):
        return _m(_trace10(events=events), window=window)["traversal_time_s"]

    t0 = float(T10[i0])
    assert traversal([opening(t0), _close(t0 + 0.3)]) == pytest.approx(0.3)
    assert traversal([opening(t0 - DT / 2), _close(t0 + 0.3)]) == 0.0  # opened before t0
    assert traversal([_close(t0 + 0.3), opening(t0 + 0.4)]) == 0.0  # opened after the closure
    assert traversal([opening(t0 + 0.1)]) == 0.0  # never closed


def test_fallbacks_are_passed_through_and_solve_times_summarised_apart():
    from torqueshape.experiments.metrics import TIMING_NAMES, solve_time_summary

    m = _m(_trace10())
    assert m["fallbacks"] == 0.0
    assert not set(TIMING_NAMES) & set(m)  # wall-clock figures are not metrics
    m = _m(_trace10(), fallbacks=3)
    assert m["fallbacks"] == 3.0
    s = solve_time_summary([])
    assert math.isnan(s["solve_ms_median"]) and math.isnan(s["solve_ms_p99"])
    s = solve_time_summary([float(x) for x in range(1, 101)])
    assert tuple(s) == TIMING_NAMES
    # reference: NumPy's linear-interpolation percentiles of 1 … 100
    assert s["solve_ms_median"] == 50.5
    assert s["solve_ms_p99"] == pytest.approx(99.01)


def test_the_response_starts_from_the_acceleration_at_the_change():
    """a_start is a(t_change), interpolated: from 1 m/s² at the change to 3 m/s², 90% of the
    way is 2.8 m/s², which a ramp of 10 m/s³ from the change reaches after 0.18 s."""
    tc = float(T10[1000]) + DT / 2
    a = np.where(T10 < tc, 1.0, np.minimum(1.0 + 10.0 * (T10 - tc), 3.0))
    m = drivability_metrics(_trace10(accel=a), t_change=tc, a_final=3.0, gear_ratio=2.0)
    # reference: the ramp's 0.18 s, found on the 1 ms grid (±1 sample)
    assert m["response_time_s"] == pytest.approx(0.18, abs=1.5e-3)


def test_the_first_sample_of_a_whole_trace_window_is_in_it_and_so_is_the_last():
    """No closure: the reproduction's shuffle window opens on the trace's first sample, and a
    long one ends on its last. A spike of 10 m/s² on one end sample passes the 2 Hz high-pass
    nearly whole (reference: the low-pass's impulse response peaks at ~ω_c·dt, 1%; 5%)."""
    for end in (0, -1):
        a = np.ones_like(T)
        a[end] = 11.0
        got = shuffle_p2p(_trace(a), window_s=10.0 if end == -1 else 1.0)
        assert got == pytest.approx(10.0, rel=0.05), end


def test_the_last_of_three_closures_opens_the_window():
    events = [_close(1.0), _close(1.5), _close(2.0)]
    assert after_last_closure(_trace(np.zeros_like(T), events=events)) == 2.0


def test_the_filters_forward_backward_and_backward_forward_passes_agree():
    """Gustafsson's end conditions: the filter of the time-reversed signal is the reversed
    filter of the signal (reference: the signal itself, round-off; a padded filtfilt misses by
    its ends' transients, 1e-3 of this step)."""
    y = np.where(T < 0.2, 0.0, 1.0) + 0.3 * np.sin(2 * np.pi * 0.7 * T)
    forward = zero_phase_butterworth(T, y, 2.0)
    backward = zero_phase_butterworth(T, y[::-1], 2.0)[::-1]
    np.testing.assert_allclose(backward, forward, atol=1e-9)


def _wd_prototype(s: complex, corner_rad_s: float) -> complex:
    """Wd(s) of ISO 8041 (as ``_wd_analog``) with the band-limiting low-pass at
    ``corner_rad_s``."""
    w1, w3, w4 = (2 * math.pi * x for x in (0.4, 2.0, 2.0))
    q, q4, w2 = 1 / math.sqrt(2), 0.63, corner_rad_s
    return (s**2 / (s**2 + w1 / q * s + w1**2) * w2**2 / (s**2 + w2 / q * s + w2**2)
            * (1 + s / w3) / (1 + s / (q4 * w4) + s**2 / w4**2))


@pytest.mark.parametrize("fs", [500.0, 1000.0, 4000.0])
@pytest.mark.parametrize("f", [1.0, 16.0, 63.0, 100.0, 200.0])
def test_the_digital_wd_is_the_bilinear_map_of_wd_with_its_100_hz_corner_prewarped(f, fs):
    """H_d(e^{jω}) = H_a(j·2fs·tan(ω/2)) for the bilinear transform, exactly; the design
    pre-warps the 100 Hz corner, w₂ = 2fs·tan(π·100/fs), so the digital corner is at 100 Hz.
    Reference: the analogue prototype evaluated directly; round-off of the polynomial
    products, 1e-9."""
    from scipy.signal import sosfreqz

    from torqueshape.experiments.metrics import iso2631_wd_filter

    if f >= fs / 2:
        pytest.skip("above Nyquist")
    _, h = sosfreqz(iso2631_wd_filter(fs), worN=[2 * math.pi * f / fs])
    warped = 2 * fs * math.tan(math.pi * f / fs)
    corner = 2 * fs * math.tan(math.pi * 100.0 / fs)
    assert abs(h[0]) == pytest.approx(abs(_wd_prototype(1j * warped, corner)), rel=1e-9)


def test_the_vdv_does_not_depend_on_when_the_trace_starts_or_on_a_constant_offset():
    """VDV weighs a − a(t₀): a constant on top changes nothing (reference: the same signal
    without it, round-off), nor does the trace's start time (the sample rate comes from the
    spacing of the samples: 6e-13 relative round-off at 10 s, 1e-9)."""
    a = 0.5 * np.sin(2 * np.pi * 2.0 * T)  # a(0) = 0, a(dt) ≠ 0
    assert vdv(T, 3.0 + a) == pytest.approx(vdv(T, a), rel=1e-9)
    assert vdv(T + 10.0, a) == pytest.approx(vdv(T, a), rel=1e-9)


def test_the_response_counts_a_sample_on_the_change_and_one_exactly_on_the_target():
    """Already past 90% on the sample of the change: 0 s. A downward step landing exactly on
    its 90% target (−1.8 of −2 m/s²) on sample k counts there. No change asked: 0 s."""
    a = np.full_like(T, 2.0)
    assert response_time(T, a, T[1000], 0.0, 2.0) == 0.0
    k = 1300
    a = np.where(np.arange(T.size) >= k, -1.8, 0.0)
    assert -1.8 == 0.0 + 0.9 * (-2.0 - 0.0)  # the target, exactly
    assert response_time(T, a, T[1000], 0.0, -2.0) == pytest.approx(T[k] - T[1000], abs=1e-12)
    # and upwards the same (the mirror)
    assert response_time(T, -a, T[1000], 0.0, 2.0) == pytest.approx(T[k] - T[1000], abs=1e-12)
    assert response_time(T, np.sin(T), T[1000], 0.5, 0.5) == 0.0


def test_settling_is_the_last_sample_above_a_tenth_of_the_peak_inside_the_window():
    """|osc| peaks at 1 on t0's own sample, is 0.5 at +0.1 s and exactly 0.1 (not above a
    tenth) at +0.2 s: settled 0.1 s after t0. Values outside [t0, t_end] do not count, the
    sample on t_end does."""
    i0, i1 = 1000, 2000
    osc = np.zeros_like(T)
    osc[i0], osc[i0 + 100], osc[i0 + 200] = 1.0, -0.5, 0.1
    assert settling_time(T, osc, T[i0], T[i1]) == pytest.approx(0.1, abs=1e-12)
    osc[i0 - 1] = osc[i1 + 1] = 50.0  # outside: neither the peak nor above a tenth of it
    assert settling_time(T, osc, T[i0], T[i1]) == pytest.approx(0.1, abs=1e-12)
    osc[i1] = 0.2  # on t_end: above a tenth, so the oscillation never settled inside
    assert settling_time(T, osc, T[i0], T[i1]) == pytest.approx(T[i1] - T[i0], abs=1e-12)
    assert settling_time(T, np.zeros_like(T), T[i0], T[i1]) == 0.0  # nothing rings
    assert settling_time(T, osc, T[i1], T[i0]) == 0.0  # an empty window


def test_the_metrics_are_every_named_one_from_its_own_helper():
    """The keys are METRIC_NAMES; VDV and settling are their helpers' over the window; an
    element that does not close in the window has clunk 0 (a closure of the other counts for
    the other only); an empty solve-time list gives NaN without a warning."""
    import warnings

    from torqueshape.experiments.metrics import METRIC_NAMES

    a = 1.0 + 0.2 * np.sin(2 * np.pi * 7.5 * T) * np.exp(-np.clip(T - 1.2, 0, None))
    ev = [BacklashEvent(1.2, "final_drive", "closing", "positive", 2.5)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = drivability_metrics(_trace(a, events=ev), t_change=1.0, a_final=1.0,
                                gear_ratio=2.0, window=(1.0, 3.0))
    assert tuple(m) == METRIC_NAMES
    sel = (T >= 1.0) & (T <= 3.0)
    assert m["vdv_m_s175"] == vdv(T[sel], a[sel])
    assert m["shuffle_settling_s"] == settling_time(T, oscillation(T, a), 1.2, 3.0)
    assert (m["clunk_final_drive_rad_s"], m["clunk_transmission_rad_s"]) == (2.5, 0.0)
    ev = [BacklashEvent(1.2, "transmission", "closing", "positive", 3.0)]
    m = drivability_metrics(_trace(a, events=ev), t_change=1.0, a_final=1.0, gear_ratio=2.0)
    assert (m["clunk_final_drive_rad_s"], m["clunk_transmission_rad_s"]) == (0.0, 1.5)


def test_the_wd_filter_starts_from_rest_on_the_first_sample():
    """VDV of a unit step right after the first sample equals that of the same step 1 s later
    on a trace 1 s longer: the filter is time-invariant and sees a − a(t₀), so the step is
    seen whole either way (reference: the later step, round-off)."""
    n = 3000
    early = np.zeros(n)
    early[1:] = 1.0
    late = np.zeros(n + 1000)
    late[1001:] = 1.0
    t = np.arange(n + 1000) * 1e-3
    assert vdv(t[:n], early) == pytest.approx(vdv(t, late), rel=1e-9)
    assert vdv(t[:n], early) > 0.1


def test_a_change_of_exactly_one_is_measured_and_none_is_instant():
    """0 → 1 m/s² by a 2 m/s³ ramp from 1 s: 90% after 0.45 s (±1 sample). No change asked,
    with the change between samples: 0 s, not the wait for the next sample."""
    a = np.clip((T - 1.0) * 2.0, 0.0, 1.0)
    assert response_time(T, a, 1.0, 0.0, 1.0) == pytest.approx(0.45, abs=1.5e-3)
    assert response_time(T, a, 1.0 + 0.5e-3, 0.3, 0.3) == 0.0

"""Metrics on signals whose answer is known analytically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torqueshape.experiments.metrics import (
    dominant_frequency,
    drivability_metrics,
    oscillation,
    response_time,
    settling_time,
    vdv,
)
from torqueshape.plant.trace import BacklashEvent, Trace

T = np.arange(0.0, 4.0 + 1e-12, 1e-3)


def _trace(accel, jerk=None, torque=None, events=()):
    z = np.zeros_like(T)
    sig = {"vehicle_acceleration": accel, "vehicle_jerk": z if jerk is None else jerk,
           "driveshaft_torque": z if torque is None else torque}
    units = {"vehicle_acceleration": "m/s²", "vehicle_jerk": "m/s³", "driveshaft_torque": "N·m"}
    return Trace(T, sig, units, list(events))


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
    from scipy.signal import freqz

    from torqueshape.experiments.metrics import iso2631_wd_filter

    fs = 1000.0
    b, a = iso2631_wd_filter(fs)
    _, h = freqz(b, a, worN=[2 * math.pi * f / fs])
    assert abs(h[0]) == pytest.approx(_wd_analog(f), rel=0.01)


def test_the_wd_weighting_has_the_standards_value_at_its_reference_frequency():
    """Wd at 100 rad/s (15.915 Hz) is 0.1261, as tabulated for ISO 2631-1 Wd; the analog form
    within 0.1% (the table's four digits), the digital filter within 0.5%."""
    from scipy.signal import freqz

    from torqueshape.experiments.metrics import iso2631_wd_filter

    f = 100.0 / (2 * math.pi)
    assert _wd_analog(f) == pytest.approx(0.1261, rel=1e-3)
    b, a = iso2631_wd_filter(1000.0)
    _, h = freqz(b, a, worN=[100.0 / 1000.0])
    assert abs(h[0]) == pytest.approx(0.1261, rel=5e-3)

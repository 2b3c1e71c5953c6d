"""Metrics against the ideal truck on synthetic signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import butter, freqz

from torqueshape.experiments.deviation import (
    deviation_metrics,
    impact_inertias,
    overdelivery_bound_nm,
    reference_window,
)
from torqueshape.experiments.ideal import IdealResponse
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.trace import BacklashEvent, Trace

T = np.arange(0.0, 6.0 + 1e-9, 1e-3)
FS = 1e3
T_CHANGE = 1.0


def _ideal(change=2.0):
    """A smooth rise of acceleration from 0 by ``change`` and of torque from −10 to 200 N·m."""
    rise = np.where(T > T_CHANGE, 1.0 - np.exp(-np.maximum(T - T_CHANGE, 0.0) / 0.15), 0.0)
    z = np.zeros_like(T)
    return IdealResponse(T, change * rise, -10.0 + 210.0 * rise, z, z)


def _trace(accel, torque, events=()):
    units = {"vehicle_acceleration": "m/s²", "delivered_torque": "N·m"}
    return Trace(T, {"vehicle_acceleration": accel, "delivered_torque": torque}, units,
                 list(events))


def _metrics(ideal, accel, torque=None, events=(), start="negative", window=None):
    w = reference_window(ideal, T_CHANGE, window)
    tr = _trace(accel, ideal.delivered_torque if torque is None else torque, events)
    return deviation_metrics(tr, ideal, w, params=DrivelineParams(), gear=5,
                             start_contact=start), w


_CLOSED = [BacklashEvent(1.01, "transmission", "opening", "negative", 0.0),
           BacklashEvent(1.05, "transmission", "closing", "positive", 0.4),
           BacklashEvent(1.02, "final_drive", "opening", "negative", 0.0),
           BacklashEvent(1.08, "final_drive", "closing", "positive", 0.3)]


def _band_gain(f_hz, band=(1.0, 15.0)):
    b, a = butter(2, band, btype="band", fs=FS)
    return abs(freqz(b, a, worN=[2 * math.pi * f_hz / FS])[1][0]) ** 2  # forwards-backwards


def _low_gain(f_hz, cutoff=2.0):
    b, a = butter(2, cutoff, fs=FS)
    return abs(freqz(b, a, worN=[2 * math.pi * f_hz / FS])[1][0]) ** 2


def test_the_window_comes_from_the_ideal_alone():
    ideal = _ideal()
    w = reference_window(ideal, T_CHANGE)
    # reference: the unfiltered 90% time of the 150 ms exponential, 1 + 0.15·ln10 = 1.345 s;
    # the zero-phase 2 Hz low-pass has no delay, and smears the rise by its ~0.1 s half-width
    assert w.t90 == pytest.approx(1.0 + 0.15 * math.log(10), abs=0.1)
    assert w.start == T_CHANGE and w.end == pytest.approx(w.t90 + 1.5)
    assert w.change == pytest.approx(2.0, rel=1e-3) and w.sign == 1.0
    assert reference_window(ideal, T_CHANGE, (1.2, 2.0)).start == 1.2


def test_the_ideal_scores_nothing():
    ideal = _ideal()
    m, _ = _metrics(ideal, ideal.acceleration.copy(), events=_CLOSED)
    for k in ("response_loss_s", "shuffle_dev_p2p_m_s2", "shuffle_dev_rms_m_s2",
              "overdelivery_nm", "surge_m_s2", "vdv_dev_m_s175", "stalled"):
        assert m[k] == pytest.approx(0.0, abs=1e-9), k
    # reference: the same filter on the same signal: exact up to the 1 ms grid
    assert m["response_delay_s"] == pytest.approx(0.0, abs=1e-3)


def test_a_delayed_ideal_scores_its_delay_and_no_shuffle():
    ideal = _ideal()
    late = np.interp(T - 0.040, T, ideal.acceleration)
    m, w = _metrics(ideal, late, events=_CLOSED)
    # reference: the shift is 40 samples exactly; LP is linear and time-invariant
    assert m["response_delay_s"] == pytest.approx(0.040, abs=1e-3)
    assert m["shuffle_dev_p2p_m_s2"] == pytest.approx(0.0, abs=1e-9)
    # reference: ∫ (LP(a)(t) − LP(a)(t − 40 ms)) dt = 40 ms·Δa over a window holding the whole
    # filtered rise (the zero-phase LP starts it before t_c: the window opens 0.5 s earlier);
    # only time behind counts, so where LP(a) falls back from its overshoot (filtfilt of a
    # 2nd-order Butterworth overshoots a few % of Δa) the delay is not paid back: 5%
    m, _ = _metrics(ideal, late, events=_CLOSED, window=(0.5, w.end))
    assert m["response_loss_s"] == pytest.approx(0.040, rel=0.05)


def test_a_ring_of_known_amplitude_scores_that_amplitude():
    """7.5 Hz, 0.1 m/s², lasting the whole window: peak-to-peak 2·0.1 times the band-pass's
    gain at 7.5 Hz, RMS 0.1/√2 times it (the filters' documented gains)."""
    ideal = _ideal()
    ring = 0.1 * np.sin(2 * math.pi * 7.5 * T) * (T > 0.5)
    m, _ = _metrics(ideal, ideal.acceleration + ring, events=_CLOSED)
    g = _band_gain(7.5)
    # reference: the filter's gain; filtfilt's start-up transient is outside W (0.5 s before)
    assert m["shuffle_dev_p2p_m_s2"] == pytest.approx(2 * 0.1 * g, rel=0.01)
    assert m["shuffle_dev_rms_m_s2"] == pytest.approx(0.1 / math.sqrt(2) * g, rel=0.01)


def test_a_slow_surge_shows_as_surge_and_in_shuffle_only_through_the_filter():
    ideal = _ideal()
    surge = 0.3 * np.sin(2 * math.pi * 0.7 * (T - T_CHANGE))  # steady: the filters' gains hold
    m, _ = _metrics(ideal, ideal.acceleration + surge, events=_CLOSED)
    # reference: LP's gain at 0.7 Hz (|H|², 0.986), and the ideal's own approach to its final
    # value inside W (LP(a_ideal) − final ≤ 0 throughout): the surge's crest passes
    assert m["surge_m_s2"] == pytest.approx(0.3 * _low_gain(0.7), rel=0.05)
    assert m["shuffle_dev_p2p_m_s2"] <= 2 * 0.3 * _band_gain(0.7) * 1.05 + 1e-3


def test_behind_the_ideal_costs_and_a_spike_does_not_pay_it_back():
    ideal = _ideal()
    lag = np.interp(T - 0.1, T, ideal.acceleration)
    spike = lag + 3.0 * np.exp(-((T - 1.6) / 0.02) ** 2)
    whole = (0.5, reference_window(ideal, T_CHANGE).end)
    m_lag, _ = _metrics(ideal, lag, events=_CLOSED, window=whole)
    m_spike, _ = _metrics(ideal, spike, events=_CLOSED, window=whole)
    # reference: the delay, within the low-pass's overshoot as above
    assert m_lag["response_loss_s"] == pytest.approx(0.1, rel=0.05)
    assert m_spike["response_loss_s"] >= m_lag["response_loss_s"] - 0.01


def test_overdelivery_counts_torque_above_the_ideal_only():
    ideal = _ideal()
    extra = ideal.delivered_torque + 37.0 * ((T > 1.2) & (T < 1.4))
    short = ideal.delivered_torque - 50.0 * ((T > 1.2) & (T < 1.4))
    assert _metrics(ideal, ideal.acceleration, extra, _CLOSED)[0]["overdelivery_nm"] == \
        pytest.approx(37.0)
    assert _metrics(ideal, ideal.acceleration, short, _CLOSED)[0]["overdelivery_nm"] == 0.0
    assert overdelivery_bound_nm(100.0) == 10.0 and overdelivery_bound_nm(500.0) == 25.0


def test_clunk_energy_is_half_j_eff_dw_squared_per_closure_in_the_window(params):
    ideal = _ideal()
    m, _ = _metrics(ideal, ideal.acceleration, events=_CLOSED)
    j = impact_inertias(params, 5)
    assert m["impacts"] == 2.0
    assert m["clunk_energy_j"] == pytest.approx(0.5 * j["transmission"] * 0.4**2
                                                + 0.5 * j["final_drive"] * 0.3**2)
    # the reduced inertia is below either body's
    assert 0 < j["transmission"] < params.torque_converter.turbine_inertia


def test_a_run_that_never_crosses_is_stalled():
    """No lash closed on the request's side by T90 + 1 s: stalled, whatever its other scores;
    one that crosses but stays below 90% of the change on a tip-in is stalled too."""
    ideal = _ideal()
    opened = _CLOSED[:1] + _CLOSED[2:3]  # both lashes open, neither closes
    m, _ = _metrics(ideal, np.zeros_like(T), events=opened)
    assert m["stalled"] == 1.0
    m, _ = _metrics(ideal, 0.5 * ideal.acceleration, events=_CLOSED)
    assert m["stalled"] == 1.0
    m, _ = _metrics(ideal, ideal.acceleration, events=())  # started on the negative flank
    assert m["stalled"] == 1.0
    m, _ = _metrics(ideal, ideal.acceleration, events=(), start="positive")
    assert m["stalled"] == 0.0


def test_a_lash_that_crossed_and_rattles_has_not_stalled_one_that_closes_too_late_has():
    """Stalled asks whether each lash has closed on the request's side by T_s + 1 s, not
    whether it is touching then: open between two touches of the flank, or rattled back across
    the gap, it has crossed (``impacts`` scores the rattle); closing after T_s + 1 s is a
    stall."""
    ideal = _ideal()
    at = reference_window(ideal, T_CHANGE).t90 + 1.0
    rattle = [*_CLOSED, BacklashEvent(at - 0.004, "final_drive", "opening", "positive", 0.0),
              BacklashEvent(at + 0.004, "final_drive", "closing", "positive", 0.05)]
    assert _metrics(ideal, ideal.acceleration, events=rattle)[0]["stalled"] == 0.0
    back = [*_CLOSED, BacklashEvent(at - 0.2, "final_drive", "opening", "positive", 0.0),
            BacklashEvent(at - 0.1, "final_drive", "closing", "negative", -0.3)]
    assert _metrics(ideal, ideal.acceleration, events=back)[0]["stalled"] == 0.0
    late = [*_CLOSED[:3], BacklashEvent(at + 0.01, "final_drive", "closing", "positive", 0.3)]
    assert _metrics(ideal, ideal.acceleration, events=late)[0]["stalled"] == 1.0


def test_in_a_series_the_lashes_must_cross_again_after_the_last_change():
    """Tip-in, lift, tip-in: crossing on the first tip-in does not count for the last one. A
    lash that went back on the lift and has not closed on the request's side since the last
    run of change began (here 2.0 s) is stalled."""
    ideal = _ideal()
    w = reference_window(ideal, T_CHANGE, t_final_change=2.0)
    assert w.final_change == 2.0 and w.settle_time > 2.0
    lift = [*_CLOSED, BacklashEvent(1.4, "final_drive", "opening", "positive", 0.0),
            BacklashEvent(1.5, "final_drive", "closing", "negative", -0.3),
            BacklashEvent(2.05, "final_drive", "opening", "negative", 0.0)]

    def stalled(events):
        tr = _trace(ideal.acceleration, ideal.delivered_torque, events)
        return deviation_metrics(tr, ideal, w, params=DrivelineParams(), gear=5,
                                 start_contact="negative")["stalled"]

    assert stalled(lift) == 1.0
    again = BacklashEvent(w.settle_time + 0.5, "final_drive", "closing", "positive", 0.3)
    assert stalled([*lift, again]) == 0.0


def _tap_ideal():
    """A pedal tap's ideal: the acceleration rises by 1 m/s² from 1.0 s and falls back from
    1.2 s (two 150 ms exponentials), the torque from −10 N·m and back."""
    def rise(t0):
        return np.where(T > t0, 1.0 - np.exp(-np.maximum(T - t0, 0.0) / 0.15), 0.0)
    shape = rise(T_CHANGE) - rise(1.2)
    z = np.zeros_like(T)
    return IdealResponse(T, shape, -10.0 + 100.0 * shape, z, z)


def test_a_request_that_turns_back_is_windowed_to_the_ideals_settling_after_its_last_change():
    """A tap ends where it began: T90 of its tiny net change is met at once, so the window and
    the stall check run to T_s, when LP(a_ideal) is last 10% of its excursion after the last
    change away from its final value; a request that changes once keeps T_s = T90."""
    ideal = _tap_ideal()
    once = reference_window(ideal, T_CHANGE)
    tap = reference_window(ideal, T_CHANGE, t_final_change=1.2)
    assert once.settle_time == once.t90 < 1.1  # the net change is ~0: met at t_c
    # reference: the fall's own 10% point, 1.2 + 0.15·ln(peak/(0.1·peak)) ≈ 1.55 s past the
    # peak near 1.2 s; the 2 Hz zero-phase low-pass smears it by about its 0.1 s half-width
    assert tap.settle_time == pytest.approx(1.2 + 0.15 * math.log(10), abs=0.15)
    assert tap.end == pytest.approx(tap.settle_time + 1.5)
    assert tap.t90 == once.t90 and tap.start == T_CHANGE
    # a stall is not judged on the tiny net change (it is never "covered"), only on the lashes
    back = [BacklashEvent(1.1, "transmission", "opening", "negative", 0.0),
            BacklashEvent(1.5, "transmission", "closing", "negative", -0.2)]
    tr = _trace(np.zeros_like(T), ideal.delivered_torque, back)
    m = deviation_metrics(tr, ideal, tap, params=DrivelineParams(), gear=5,
                          start_contact="negative")
    assert m["response_flag"] == 1.0 and m["stalled"] == 0.0
    single = _ideal()
    assert reference_window(single, T_CHANGE, t_final_change=T_CHANGE) == reference_window(
        single, T_CHANGE)


def test_a_tip_out_that_stays_on_the_positive_flank_is_not_stalled():
    """200 → 50 N·m: the acceleration falls, the torque stays positive, both lashes stay on
    their positive flanks: nothing to cross, nothing stalled."""
    rise = np.where(T > T_CHANGE, 1.0 - np.exp(-np.maximum(T - T_CHANGE, 0.0) / 0.15), 0.0)
    z = np.zeros_like(T)
    ideal = IdealResponse(T, -1.0 * rise, 200.0 - 150.0 * rise, z, z)
    m, w = _metrics(ideal, ideal.acceleration, events=(), start="positive")
    assert w.sign == -1.0 and w.flank == "positive" and m["stalled"] == 0.0


def test_a_change_too_small_to_time_is_flagged_not_scored():
    ideal = _ideal(change=0.1)
    m, _ = _metrics(ideal, ideal.acceleration, events=_CLOSED)
    assert math.isnan(m["response_loss_s"]) and m["response_flag"] == 1.0


def test_the_shift_search_picks_the_least_squares_shift_of_a_direct_search():
    """τ*: the vectorized search against a direct loop over the candidate shifts through
    np.interp, on a random smooth signal and a shifted, noisy copy of it."""
    from torqueshape.experiments.deviation import _shifted_deviation, low_pass

    rng = np.random.default_rng(7)
    ideal = low_pass(T, np.cumsum(rng.normal(0, 1, T.size)) * 1e-2)
    a = np.interp(T - 0.123, T, ideal) + rng.normal(0, 1e-3, T.size)
    lp, lp_ideal = low_pass(T, a), low_pass(T, ideal)
    sel = (T >= 1.0) & (T <= 4.0)
    costs = [float(np.sum((lp - np.interp(T - k * 1e-3, T, lp_ideal))[sel] ** 2))
             for k in range(501)]
    best = int(np.argmin(costs))
    assert best == pytest.approx(123, abs=2)  # the shift that was put in
    np.testing.assert_array_equal(_shifted_deviation(T, a, ideal, lp, lp_ideal, sel),
                                  a - np.interp(T - best * 1e-3, T, ideal))

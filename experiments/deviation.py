"""Drivability measured against the ideal lash-free truck (:mod:`torqueshape.experiments.ideal`).

Every run of a scenario is measured in the same window, set by the ideal alone: with t_c the
request change, LP the 2 Hz low-pass (2nd-order Butterworth run forwards and backwards, so zero
phase and gain abs(H(f))²) and T90 when LP(a_ideal) first covers 90% of its change Δa_ideal,
W = [t_c, T_s + 1.5 s] (or the scenario's ``[metrics]`` window); s is the change's sign. T_s is
T90 for a request that changes once. Where the request turns back (a pedal tap, a series of
tip-ins), T_s is the later of T90 and the ideal's settling after the request's last run of
change: the last time LP(a_ideal) is still 10% of its largest excursion then away from its
final value.

- ``response_loss_s`` = ∫_W max(0, s·(LP(a_ideal) − LP(a))) dt / abs(Δa_ideal): time spent behind
  the ideal; a later spike does not pay it back. NaN (``response_flag`` 1) when
  abs(Δa_ideal) < 0.2 m/s².
- ``response_delay_s``: when LP(a) first covers 90% of Δa_ideal, minus T90.
- ``shuffle_dev_p2p_m_s2``, ``shuffle_dev_rms_m_s2``: of BP(a(t) − a_ideal(t − τ*)) over W,
  τ* ∈ [0, 0.5 s] the least-squares shift of LP(a) onto LP(a_ideal) and BP a 1–15 Hz band-pass
  (2nd order, zero phase): a pure delay of the ideal scores zero.
- ``surge_m_s2``: max over W of s·(LP(a) − a_ideal's final value), at least 0.
- ``overdelivery_nm``: max over W of s·(T_delivered − T_ideal), at least 0.
- ``clunk_energy_j``: Σ ½·J_eff·Δω² over the closures in W, J_eff = J₁J₂/(J₁ + J₂) of the two
  inertias that meet at the flank (:func:`impact_inertias`); ``impacts``: those closures.
- ``jerk_peak_lp_m_s3``: max over W of abs(d/dt LP₂₀(a)), LP₂₀ the 20 Hz low-pass.
- ``vdv_dev_m_s175``: the ISO 2631-1 Wd vibration dose value of a − a_ideal over W.
- ``stalled`` (0/1): by T_s + 1 s some lash has not closed on the request's side (the flank
  the ideal's final delivered torque presses: a tip-out to a positive torque stays on the
  positive flank) since the request's last run of change began, nor rested there then; or on
  a tip-in LP(a) has not covered 90% of Δa_ideal at T_s + 1 s (not asked where abs(Δa_ideal)
  is under 0.2 m/s²: a pedal tap ends where it began). A lash that crossed and rattles
  afterwards has not stalled: ``impacts`` and clunk score the rattle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torqueshape.experiments.ideal import IdealResponse, ideal_response
from torqueshape.experiments.metrics import (
    DEFAULT_CUTOFF_HZ,
    RESPONSE_FRACTION,
    response_time,
    vdv,
    zero_phase_butterworth,
)
from torqueshape.experiments.scenario import Scenario
from torqueshape.plant.model import parameter_values
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.trace import Trace

__all__ = [
    "DEVIATION_METRICS",
    "MIN_CHANGE_M_S2",
    "IdealReference",
    "Window",
    "band_pass",
    "deviation_metrics",
    "ideal_reference",
    "impact_inertias",
    "least_squares_shift",
    "low_pass",
    "overdelivery_bound_nm",
    "reference_window",
]

#: The smallest abs(Δa_ideal) [m/s²] a response is timed against; below it, NaN and a flag.
MIN_CHANGE_M_S2 = 0.2
_SETTLE_S, _STALL_S, _MAX_SHIFT_S = 1.5, 1.0, 0.5

DEVIATION_METRICS = (
    "response_loss_s", "response_flag", "response_delay_s", "shuffle_dev_p2p_m_s2",
    "shuffle_dev_rms_m_s2", "surge_m_s2", "overdelivery_nm", "clunk_energy_j", "impacts",
    "jerk_peak_lp_m_s3", "vdv_dev_m_s175", "stalled",
)


def low_pass(time: np.ndarray, y: np.ndarray, cutoff_hz: float = DEFAULT_CUTOFF_HZ) -> np.ndarray:
    """2nd-order Butterworth low-pass at ``cutoff_hz`` run forwards and backwards (zero phase,
    gain abs(H(f))²: 0.5 at the cut-off), as every filtered metric: ``zero_phase_butterworth``."""
    return zero_phase_butterworth(time, y, cutoff_hz)


def band_pass(time: np.ndarray, y: np.ndarray, band_hz: tuple[float, float] = (1.0, 15.0)):
    """2nd-order Butterworth band-pass over ``band_hz``, forwards and backwards (zero phase)."""
    return zero_phase_butterworth(time, y, band_hz, btype="band")


@dataclass(frozen=True)
class Window:
    """The ideal's measurement window (module docstring) [s], its change and sign."""

    t_change: float
    t90: float
    start: float
    end: float
    initial: float  # a_ideal at t_c [m/s²]
    change: float  # Δa_ideal [m/s²]
    final: float  # a_ideal's final value [m/s²]
    flank: str  # the request's side at the end: the flank the lashes must rest on
    settled: float = math.nan  # T_s [s] (module docstring); NaN: T90
    t_final_change: float = math.nan  # the request's last run of change begins [s]; NaN: t_c

    @property
    def final_change(self) -> float:
        return self.t_change if math.isnan(self.t_final_change) else self.t_final_change

    @property
    def sign(self) -> float:
        return 1.0 if self.change >= 0 else -1.0

    @property
    def settle_time(self) -> float:
        """T_s [s]: T90, or after a later change of the request the ideal's settling then."""
        return _settle_time(self.t90, self.settled)


def _settle_time(t90: float, settled: float) -> float:
    return t90 if math.isnan(settled) else max(t90, settled)


def reference_window(ideal: IdealResponse, t_change: float,
                     override: tuple[float, float] | None = None,
                     t_final_change: float | None = None) -> Window:
    """T90, T_s and W from the ideal alone, the same for every controller; ``t_final_change``
    is where the request's last run of change begins (``Scenario.final_change_time``)."""
    t = ideal.time
    lp = low_pass(t, ideal.acceleration)
    # the settled values, unfiltered: a zero-phase filter already moves before t_c
    a0 = float(np.interp(t_change, t, ideal.acceleration))
    final = float(ideal.acceleration[-1])
    change = final - a0
    reached = np.flatnonzero((t >= t_change) & ((lp - a0) * math.copysign(1.0, change or 1.0)
                                                >= RESPONSE_FRACTION * abs(change)))
    t90 = float(t[reached[0]]) if reached.size else float(t[-1])
    settled = math.nan
    if t_final_change is not None and t_final_change > t_change:
        after = t >= t_final_change
        off = np.abs(lp - final)[after]
        # the last sample still (1 − RESPONSE_FRACTION) of the largest excursion away
        late = np.flatnonzero(off >= (1.0 - RESPONSE_FRACTION) * off.max())
        settled = float(t[after][late[-1]])
    start, end = override if override else (
        t_change, min(_settle_time(t90, settled) + _SETTLE_S, float(t[-1])))
    return Window(t_change, t90, start, end, a0, change, final,
                  "positive" if ideal.delivered_torque[-1] >= 0 else "negative", settled,
                  t_change if t_final_change is None else t_final_change)


@dataclass(frozen=True)
class IdealReference:
    """One scenario's ideal run and window: the same for every controller run on it."""

    ideal: IdealResponse
    window: Window


def ideal_reference(scenario: Scenario) -> IdealReference:
    """The ideal truck through ``scenario`` (on a 1 ms grid) and its window, with the
    scenario's ``[metrics]`` window when it has one."""
    ideal = ideal_response(scenario)
    return IdealReference(ideal, reference_window(ideal, scenario.request_change_time(),
                                                  scenario.metrics_window,
                                                  scenario.final_change_time()))


def impact_inertias(params: DrivelineParams, gear: int | str) -> dict[str, float]:
    """J_eff [kg·m²] per lash, in the frame its relative speed is measured in: the reduced
    inertia J₁J₂/(J₁ + J₂) of the two bodies that meet, each up to the next compliance.
    Transmission (input side): the turbine against the gear set. Final drive (output side):
    the pinion and propshaft (×i_fd²) against the differential. ½·J_eff·Δω² is the kinetic
    energy a plastic impact of those two bodies dissipates."""
    P = parameter_values(params, gear)

    def reduced(j1: float, j2: float) -> float:
        return j1 * j2 / (j1 + j2)

    return {"transmission": reduced(P["turbine_inertia"], P["gearset_inertia"]),
            "final_drive": reduced(P["propshaft_inertia"] * P["final_drive_ratio"] ** 2,
                                   P["differential_inertia"])}


def overdelivery_bound_nm(request_change_nm: float) -> float:
    """The torque a controller may deliver above the ideal's: max(10 N·m, 5% of abs(ΔT_request))."""
    return max(10.0, 0.05 * abs(request_change_nm))


def _shifted_deviation(t: np.ndarray, a: np.ndarray, ideal_a: np.ndarray, lp: np.ndarray,
                       lp_ideal: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """a − a_ideal(t − τ*), τ* ∈ [0, 0.5 s] on the output grid: the least-squares shift of the
    low-passed signals over ``sel``, so the ring being measured does not choose its own shift
    (LP is time-invariant: LP of the shifted ideal is the shifted LP(a_ideal))."""
    step = float(t[1] - t[0])
    best = least_squares_shift(lp, lp_ideal, np.flatnonzero(sel), step)
    return a - np.interp(t - best * step, t, ideal_a)


def least_squares_shift(lp: np.ndarray, lp_ideal: np.ndarray, rows: np.ndarray,
                        step: float) -> int:
    """τ* in samples of ``step`` [s], in [0, 0.5 s]: the shift of ``lp_ideal`` that fits
    ``lp`` best in least squares over ``rows``. On a uniform grid a shift by k samples is an
    index shift, held at the start (np.interp's left end): every candidate's residual at
    once."""
    shifts = np.arange(round(_MAX_SHIFT_S / step) + 1)
    shifted = lp_ideal[np.maximum(rows[None, :] - shifts[:, None], 0)]
    d = lp[rows][None, :] - shifted
    return int(np.argmin(np.einsum("ij,ij->i", d, d)))


def _lash_reached(trace: Trace, element: str, side: str, start_side: str, since: float,
                  when: float) -> bool:
    """Whether ``element`` has closed on ``side`` in [since, when], or rested there at
    ``since`` (its last closure before, or its start): a lash that crossed and rattles
    afterwards, even back across the gap, has reached the flank (the rattle is scored by
    ``impacts`` and clunk); one that never crossed has not."""
    state, reached = start_side, False
    for e in trace.events:
        if e.element != element or e.kind != "closing" or e.time > when:
            continue
        if e.time < since:
            state = e.flank
        elif e.flank == side:
            reached = True
    return reached or state == side


def deviation_metrics(trace: Trace, ideal: IdealResponse, window: Window, *,
                      params: DrivelineParams, gear: int | str,
                      start_contact: str) -> dict[str, float]:
    """Every metric of :data:`DEVIATION_METRICS` for one run (module docstring).

    ``ideal`` is resampled on ``trace.time``; ``start_contact`` is the flank both lashes rest
    on at t = 0 ("positive" or "negative").
    """
    t, a = trace.time, trace["vehicle_acceleration"]
    if ideal.time.shape != t.shape or not np.allclose(ideal.time, t):
        ideal = IdealResponse(t, *(np.interp(t, ideal.time, y) for y in (
            ideal.acceleration, ideal.delivered_torque, ideal.engine_speed, ideal.turbine_speed)))
    s = window.sign
    sel = (t >= window.start - 1e-12) & (t <= window.end + 1e-12)
    dt = float(t[1] - t[0])
    lp, lp_ideal = low_pass(t, a), low_pass(t, ideal.acceleration)
    small = abs(window.change) < MIN_CHANGE_M_S2
    loss = float(np.sum(np.maximum(0.0, s * (lp_ideal - lp))[sel]) * dt / abs(window.change))
    a0 = window.initial
    # (NaN when it never gets there)
    delay = window.t_change + response_time(t, lp, window.t_change, a0,
                                            a0 + window.change) - window.t90
    dev = band_pass(t, _shifted_deviation(t, a, ideal.acceleration, lp, lp_ideal, sel))[sel]
    closures = [e for e in trace.closures() if window.start <= e.time <= window.end]
    j_eff = impact_inertias(params, gear)
    at = window.settle_time + _STALL_S
    open_lash = not all(_lash_reached(trace, el, window.flank, start_contact,
                                      window.final_change, at)
                        for el in ("transmission", "final_drive"))
    short = not small and s > 0 and s * (float(np.interp(at, t, lp)) - a0) < (
        RESPONSE_FRACTION * abs(window.change))
    jerk = np.gradient(low_pass(t, a, 20.0), t)
    return {
        "response_loss_s": math.nan if small else loss,
        "response_flag": 1.0 if small else 0.0,
        "response_delay_s": math.nan if small else delay,
        "shuffle_dev_p2p_m_s2": float(np.ptp(dev)),
        "shuffle_dev_rms_m_s2": float(np.sqrt(np.mean(dev**2))),
        "surge_m_s2": max(0.0, float(np.max(s * (lp[sel] - window.final)))),
        "overdelivery_nm": max(0.0, float(np.max(
            s * (trace["delivered_torque"] - ideal.delivered_torque)[sel]))),
        "clunk_energy_j": float(sum(0.5 * j_eff[e.element] * e.rel_speed**2 for e in closures)),
        "impacts": float(len(closures)),
        "jerk_peak_lp_m_s3": float(np.max(np.abs(jerk[sel]))),
        "vdv_dev_m_s175": vdv(t[sel], (a - ideal.acceleration)[sel]),
        "stalled": 1.0 if (open_lash or short) else 0.0,
    }

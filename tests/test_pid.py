"""The active-damping PID: its design rule's margins, its traversal logic and rise, and the
issue's drivability targets on the seed tip-ins, the tip-out and 3rd/8th gear (the one miss,
8th-gear response, is an open defect: docs/pid.md)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from torqueshape.controllers.base import ControllerContext, Measurement
from torqueshape.controllers.baselines import PassThrough
from torqueshape.controllers.pid import ActiveDampingPid, PidSettings
from torqueshape.controllers.pid_design import design_gains, design_model, loop_response, margins
from torqueshape.core.errors import ParameterError
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.compare import reference_acceleration
from torqueshape.experiments.metrics import drivability_metrics
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.experiments.targets import ALL_METRICS, TARGETS
from torqueshape.plant.parameters import DrivelineParams

from conftest import perturbed_plant


@pytest.mark.slow
@pytest.mark.parametrize("gear", range(1, 11))
def test_design_meets_the_margins_and_adds_damping_at_every_gear(params, gear):
    d = design_gains(params, gear, 0.01)
    assert d.gain_margin_db >= 6.0
    assert d.phase_margin_deg >= 45.0
    assert d.damping_closed_loop > 2 * d.damping_open_loop


def test_margins_agree_with_python_control(params):
    d = design_gains(params, 5, 0.01)
    _, A, B, C = design_model(params, 5, 0.01)
    omega = np.logspace(-1, math.log10(0.999 * math.pi / 0.01), 4000)
    L = loop_response(A, B, C, d.kp, d.ki, d.kd, d.derivative_filter, 0.01, omega)
    gm, pm, *_ = control.stability_margins(control.frd(L, omega))
    ours_gm, ours_pm = margins(L)
    # reference: python-control on the same 4000-point frequency response; both interpolate
    # between grid points, 0.2 dB and 1° is the grid's spacing at the crossover
    assert ours_gm == pytest.approx(20 * math.log10(gm), abs=0.2)
    if math.isfinite(ours_pm):
        assert ours_pm == pytest.approx(pm, abs=1.0)


def _run(name, ctrl):
    s = scenario_by_name(name)
    res = run_closed_loop(s, ctrl)
    t0, a_final = reference_acceleration(s)
    return res, drivability_metrics(res.trace, t_change=t0, a_final=a_final,
                                    gear_ratio=s.params().gear_ratio(s.gear),
                                    fallbacks=res.fallbacks)


@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-out-traversal-150"])
def test_pid_lands_softer_than_none_without_fallbacks(name):
    res, m = _run(name, ActiveDampingPid())
    _, base = _run(name, PassThrough())
    assert res.fallbacks == 0
    assert m["clunk_rad_s"] < 0.7 * base["clunk_rad_s"]
    assert m["jerk_peak_m_s3"] < base["jerk_peak_m_s3"]


def test_state_machine_runs_push_approach_per_gap_then_ramp_and_damping():
    """A tip-in crosses the transmission's gap (push, approach), then the final drive's (push,
    approach), ramps from the contact and hands over to damping; without the pre-push the
    final drive's crossing has no push of its own."""
    res, _ = _run("tip-in-traversal-500", ActiveDampingPid())
    order = [m for i, m in enumerate(res.modes) if i == 0 or m != res.modes[i - 1]]
    assert order[:7] == ["damping", "push", "approach", "push", "approach", "ramp", "damping"]
    res, _ = _run("tip-in-traversal-500", ActiveDampingPid(PidSettings(pre_push=0.0)))
    order = [m for i, m in enumerate(res.modes) if i == 0 or m != res.modes[i - 1]]
    assert order[:5] == ["damping", "push", "approach", "ramp", "damping"]


def test_the_final_drive_push_issued_before_the_transmission_closes_crosses_sooner():
    """The pre-push starts before the transmission closes and the final drive closes at least
    80 ms sooner than without it;
    the 500 N·m/s tip-in then answers within the issue's 150 ms of `none`, at −50% clunk."""
    s = scenario_by_name("tip-in-traversal-500")
    t0 = s.request_change_time()
    res, m = _run("tip-in-traversal-500", ActiveDampingPid())
    late, _ = _run("tip-in-traversal-500", ActiveDampingPid(PidSettings(pre_push=0.0)))
    _, base = _run("tip-in-traversal-500", PassThrough())
    tx_close = res.trace.closures("transmission")[0].time
    second_push = [k * 0.01 for k in range(1, len(res.modes))
                   if res.modes[k] == "push" and res.modes[k - 1] == "approach"]
    assert second_push and second_push[0] < tx_close
    assert res.trace.closures()[-1].time <= late.trace.closures()[-1].time - 0.08
    assert m["response_time_s"] <= base["response_time_s"] + 0.15
    assert m["clunk_rad_s"] <= 0.5 * base["clunk_rad_s"]
    assert res.trace.closures()[-1].time - t0 > 0.25  # not faster than physics allows
    with pytest.raises(ParameterError, match=r"pid\.pre_push"):
        PidSettings(pre_push=1.5)


def test_bad_settings_fail_at_construction():
    with pytest.raises(ParameterError, match=r"pid\.landing_clunk"):
        PidSettings(landing_clunk=0.0)


@pytest.mark.slow
@pytest.mark.parametrize("backlash,stiffness,mass", [(0.7, 0.8, 0.85), (0.7, 1.2, 1.15),
                                                     (1.3, 0.8, 1.15), (1.3, 1.2, 0.85)])
def test_robust_to_plant_changes_with_nominal_tuning(params, backlash, stiffness, mass):
    """Backlash ±30%, half-shaft stiffness ±20%, mass ±15%; the controller keeps the nominal
    parameters (its context), the plant changes."""

    from torqueshape.experiments.metrics import oscillation

    plant = perturbed_plant(params, backlash, stiffness, mass)
    s = scenario_by_name("tip-in-traversal-500").with_parameters(plant)

    t0, a_final = reference_acceleration(s)
    out = {}
    for name, ctrl in (("none", PassThrough()), ("pid", ActiveDampingPid())):
        res = run_closed_loop(s, ctrl)
        m = drivability_metrics(res.trace, t_change=t0, a_final=a_final, gear_ratio=1.52)
        late = res.trace.time > 2.5
        osc = oscillation(res.trace.time, res.trace["vehicle_acceleration"])
        out[name] = (m["clunk_rad_s"], float(np.ptp(osc[late])), res.fallbacks)
    assert out["pid"][0] <= 0.6 * out["none"][0]  # at least 40% lower clunk
    assert out["pid"][1] < 0.05 and out["pid"][2] == 0  # settled, no instability, no fallback


def test_tip_out_brakes_into_the_short_transmission_gap():
    """A tip-out opens the final drive first; the transmission's gap behind it is short, so
    the first crossing is held to what the second can still brake from: both land softly (the
    issue's -50% clunk bound), the transmission no harder than its landing target."""
    _, m = _run("tip-out-traversal-150", ActiveDampingPid())
    _, base = _run("tip-out-traversal-150", PassThrough())
    assert m["clunk_rad_s"] <= 0.5 * base["clunk_rad_s"]
    assert m["clunk_transmission_rad_s"] <= PidSettings().landing_clunk


# ---- the targets against `none` ---------------------------------------------------

def _targets(name):
    res, m = _run(name, ActiveDampingPid())
    _, base = _run(name, PassThrough())
    return res, m, base


# the older columns' bounds against `none`: a fraction of its figure
def _unmet(m, base, *metrics):
    """The metrics among ``metrics`` outside the PID's target against `none`."""
    return TARGETS["pid"].unmet(m, base, metrics)


_ALL = ALL_METRICS


@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-traversal-1000"])
def test_seed_tip_ins_meet_every_target(name):
    """Clunk −50%, shuffle −60%, jerk −40% (the older columns), no fallback."""
    res, m, base = _targets(name)
    assert _unmet(m, base, *_ALL) == []
    assert res.fallbacks == 0


def test_tip_out_meets_every_target():
    """The seed's traversal tip-out, the mirror of the tip-in acceptance: clunk, shuffle
    and jerk against `none`, no fallback."""
    res, m, base = _targets("tip-out-traversal-150")
    assert _unmet(m, base, *_ALL) == []
    assert res.fallbacks == 0


def test_third_gear_meets_every_target():
    """Met by the landing guard (the push planned on the crossing model); without it the
    transmission lands harder than the clunk target."""
    res, m, base = _targets("tip-in-gear3-500")
    assert _unmet(m, base, *_ALL) == []
    assert res.fallbacks == 0


def test_eighth_gear_meets_clunk_shuffle_and_jerk():
    """Clunk −50%, shuffle −60%, jerk −40%."""
    _, m, base = _targets("tip-in-gear8-500")
    assert _unmet(m, base, "clunk_rad_s", "shuffle_p2p_m_s2", "jerk_peak_m_s3") == []


# ---- the rise and the damping's authority ---------------------------------------------------

@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-gear3-500"])
def test_the_lead_leaves_as_a_ramp_of_one_shuffle_period(name):
    """When the request stops ramping, the feed-forward's lead (t_p·ṙ, 65 N·m at 500 N·m/s)
    falls to zero over one shuffle period instead of in one step, which excites the shuffle:
    the residual shuffle is at least 20% lower, at the same response."""
    _, step = _run(name, ActiveDampingPid(PidSettings(lead_release=1e-3)))
    _, ramp = _run(name, ActiveDampingPid())
    assert ramp["shuffle_residual_p2p_m_s2"] <= 0.8 * step["shuffle_residual_p2p_m_s2"]
    # reference: the step-released run; 5 ms is half a control period
    assert ramp["response_time_s"] == pytest.approx(step["response_time_s"], abs=0.005)
    with pytest.raises(ParameterError, match=r"pid\.lead_release"):
        PidSettings(lead_release=0.0)


@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-traversal-1000"])
def test_rate_rise_keeps_the_acceleration_rising_after_the_contact(name):
    """The delivered torque rising at R from the contact keeps the shafts winding: in the 300 ms
    after the last closure the acceleration falls back by under 5% of its rise. The one-period
    command ramp lets the engine side bounce off the flank after the impact and the acceleration
    stalls."""
    def drawdown(shaper):
        res, _ = _run(name, ActiveDampingPid(PidSettings(shaper=shaper)))
        t, a = res.trace.time, res.trace["vehicle_acceleration"]
        tc = res.trace.closures()[-1].time
        x = a[(t >= tc) & (t <= tc + 0.3)]
        return float(np.max(np.maximum.accumulate(x) - x)), float(x.max() - x[0])

    fall, rise = drawdown("rate")
    assert fall < 0.05 * rise
    fall_ramp, rise_ramp = drawdown("ramp")
    assert fall_ramp > 0.1 * rise_ramp


def test_rate_rise_delivers_the_ramp_from_the_contact_not_in_the_gap():
    """1000 N·m/s tip-in (its request is beyond what R·τ covers): the delivered torque is still
    at the hold level at the final drive's contact and then rises at rise_rate (R·τ step one
    delay ahead through the lag τ: T_d = hold + R·(t − t_c))."""
    res, _ = _run("tip-in-traversal-1000", ActiveDampingPid())
    t, d = res.trace.time, res.trace["delivered_torque"]
    tc = res.trace.closures()[-1].time
    at = lambda x: float(np.interp(x, t, d))  # noqa: E731
    assert abs(at(tc)) < 20.0 and abs(at(tc - 0.02)) < 20.0
    slope = (at(tc + 0.08) - at(tc + 0.02)) / 0.06
    # reference: rise_rate, when the R·τ lead cancels the engine's lag exactly; the lead is issued
    # on the 10 ms period, so it lands within a period of its ideal time: 10 ms in 60 ms, 15%
    assert slope == pytest.approx(PidSettings().rise_rate, rel=0.15)


def test_damping_keeps_authority_when_the_request_is_beyond_full_load():
    """A request above full load: the feed-forward is held at full load before the feedback is
    added, so a twist rate that asks for less torque gets less (5th gear: u_fb = +3.9·y + …);
    one asking for more stays at full load. Unheld, both would sit at full load."""
    p = DrivelineParams()
    n = abs(p.gear_ratio(5)) * p.final_drive.ratio
    out = {}
    for y in (2.0, -2.0):
        c = ActiveDampingPid()
        c.reset(ControllerContext(5, 0.01, p, 470.0))
        w = 250.0
        c.step(0.0, Measurement(w, w, w / 1.52, w / n, w / n, 470.0), 470.0)
        out[y] = c.step(0.01, Measurement(w, w, w / 1.52, (w - y) / n, (w - y) / n, 473.0), 600.0)
        assert c.mode == "damping"
    hi = c.model.full_load
    assert out[2.0] == pytest.approx(hi)
    assert out[-2.0] < hi - 10.0


def test_rise_settings_are_validated():
    with pytest.raises(ParameterError, match=r"pid\.shaper"):
        PidSettings(shaper="smooth")
    with pytest.raises(ParameterError, match=r"pid\.rise_rate"):
        PidSettings(rise_rate=-5.0)


def test_a_crossing_that_never_arrives_is_handed_to_damping_by_the_timeout():
    """Sensors frozen (the estimate never reaches a flank): after traversal_timeout from the
    first push the state machine gives up the approach torque for damping on the request's side,
    counts it, and does not start the same traversal again."""
    p = DrivelineParams()
    n = abs(p.gear_ratio(5)) * p.final_drive.ratio
    c = ActiveDampingPid(PidSettings(traversal_timeout=0.8))
    c.reset(ControllerContext(5, 0.01, p, -30.0))
    w = 200.0
    frozen = Measurement(w, w, w / 1.52, w / n, w / n, -30.0)
    modes, cmd = [], 0.0
    for k in range(150):
        cmd = c.step(0.01 * k, frozen, -30.0 if k < 2 else 50.0)
        modes.append(c.mode)
    first_push = modes.index("push")
    handed = modes.index("damping", first_push)
    assert "approach" in modes[first_push:handed]
    assert 0.8 <= 0.01 * (handed - first_push) <= 0.82
    assert set(modes[handed:]) == {"damping"}
    assert len(c.own_fallbacks()) == 1 and "traversal" in c.own_fallbacks()[0]
    assert cmd == pytest.approx(50.0)


def _pedal_tap():
    """−30 → +20 N·m in 0.1 s and back in 0.1 s: a tip-in the driver takes back at once."""
    return scenario_by_name("tip-in-traversal-500").with_request(
        [[0.0, -30.0], [1.0, -30.0], [1.1, 20.0], [1.2, -30.0], [3.0, -30.0]])


def test_damping_at_the_motoring_limit_does_not_sustain_a_rattle():
    """Back at −30 N·m the feed-forward sits at the motoring limit (−10 N·m) with the shafts
    nearly unloaded. The feedback is kept from crossing to the other flank's side, so the closures
    end well before the run does and the late ones land softly. Unkept, the gap speed fed back
    as twist rate drove a rattle to the end of the run."""
    s = _pedal_tap()
    res = run_closed_loop(s, ActiveDampingPid())
    i_t = abs(s.params().gear_ratio(s.gear))
    late = [e for e in res.trace.closures() if e.time > 1.65]
    assert res.trace.closures()[-1].time < 2.2
    assert all(abs(e.rel_speed) / (i_t if e.element == "transmission" else 1.0) < 1.0
               for e in late)


def test_pedal_tap_is_turned_back_and_lands_no_harder_than_none():
    """The request turns back at 1.1 s, while the transmission is being crossed. The traversal
    turns back with it (the same gaps in the other order), so the final drive is never crossed,
    and the worst landing is no harder than `none`'s. Finishing the traversal first, the return
    crossing began while the final drive was still closing, and landed harder."""
    s = _pedal_tap()
    t0, a_final = reference_acceleration(s)
    m, runs = {}, {}
    for name, ctrl in (("none", PassThrough()), ("pid", ActiveDampingPid())):
        runs[name] = res = run_closed_loop(s, ctrl)
        m[name] = drivability_metrics(res.trace, t_change=t0, a_final=a_final,
                                      gear_ratio=s.params().gear_ratio(s.gear))
    assert m["pid"]["clunk_rad_s"] <= m["none"]["clunk_rad_s"]
    fd = [e for e in runs["pid"].trace.closures() if e.element == "final_drive"]
    assert all(e.rel_speed <= 0.0 for e in fd)  # back on its negative flank, never crossed
    assert "ramp" not in runs["pid"].modes  # no rise: the traversal never reached its end
    assert runs["pid"].fallbacks == 0


def test_turn_back_time_is_validated():
    with pytest.raises(ParameterError, match=r"pid\.turn_back_time"):
        PidSettings(turn_back_time=0.0)


def test_a_one_period_dip_in_the_request_does_not_turn_the_traversal_back():
    """The seed's dip (40 → −20 N·m in one step, held 0.1 s, then back on the ramp) is not a
    pedal tap: the traversal carries on, and the final drive closes at 1.31 s. Turned back by
    the step (a one-period `turn_back_time`), it crossed back and forth and closed at 1.38 s."""
    res = run_closed_loop(scenario_by_name("tip-in-dip-1000"), ActiveDampingPid())
    fd = [e for e in res.trace.closures() if e.element == "final_drive"]
    assert fd and fd[0].rel_speed > 0.0 and fd[0].time < 1.35
    assert "ramp" in res.modes and res.fallbacks == 0


@pytest.mark.parametrize("name", ["tip-in-positive-500", "tip-out-positive-150"])
def test_without_a_lash_to_cross_the_pid_keeps_the_engines_own_pedal_and_damps(name):
    """Both lashes stay closed (seed 3.1.1: 50 → 300 N·m, 200 → 50 N·m). The feed-forward does
    not lead the request there, so the response is `none`'s, and the damping lowers the
    oscillation that outlasts the rise. Leading the request everywhere answered sooner with
    several times the shuffle."""
    s = scenario_by_name(name)
    t0, a_final = reference_acceleration(s)
    m = {}
    for label, ctrl in (("none", PassThrough()), ("pid", ActiveDampingPid())):
        res = run_closed_loop(s, ctrl)
        assert not res.trace.closures() and res.fallbacks == 0
        m[label] = drivability_metrics(res.trace, t_change=t0, a_final=a_final,
                                       gear_ratio=s.params().gear_ratio(s.gear))
    assert abs(m["pid"]["response_time_s"] - m["none"]["response_time_s"]) < 0.02
    assert m["pid"]["shuffle_residual_p2p_m_s2"] < 0.9 * m["none"]["shuffle_residual_p2p_m_s2"]
    assert m["pid"]["jerk_peak_m_s3"] <= m["none"]["jerk_peak_m_s3"]

"""The tip-in crossing model the PID's landing guard plans on, checked against the full plant
(an independent integrator), and the guard's effect."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from torqueshape.controllers.base import ControllerContext
from torqueshape.controllers.baselines import PassThrough
from torqueshape.controllers.pid import ActiveDampingPid, PidSettings
from torqueshape.controllers.pid_plan import pedal_landing, predict_landing
from torqueshape.core.errors import ParameterError
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.plant.modes import transmission_open_ring
from torqueshape.plant.parameters import DrivelineParams

SCENARIOS = ["tip-in-gear3-500", "tip-in-traversal-500", "tip-in-gear8-500"]


def _model_for(controller):
    """A guarded PID reset on the run's context: its crossing model and road load."""
    m = ActiveDampingPid()
    m.reset(controller.context)
    return m


@pytest.mark.parametrize("guard", [0.4, 0.0])
@pytest.mark.parametrize("name", SCENARIOS)
def test_crossing_model_predicts_the_plants_transmission_landing(name, guard):
    """From the sensors and the delay line at 1.00 s (before the tip-in's first push), driven
    by the commands the PID then sent, the model lands the transmission as the full plant
    does: within 0.2 rad/s at the engine side and 5 ms."""
    c = ActiveDampingPid(PidSettings(landing_guard=guard))
    snap, commands = {}, []
    step = c.step

    def logged(t, m, r):
        if abs(t - 1.0) < 1e-9:
            snap.update(delivered=m.delivered_torque_estimate, wheel=m.wheel_speed,
                        y=m.engine_speed - c.model.total_ratio * m.wheel_speed,
                        pipeline=list(c.pipeline))
        u = step(t, m, r)
        if t >= 1.0 - 1e-9:
            commands.append(u)
        return u

    c.step = logged
    res = run_closed_loop(scenario_by_name(name), c)
    model = _model_for(c)
    crossing = model.crossing
    road = float(model.model.road(model.model.total_ratio * snap["wheel"]))
    theta = crossing.contact_twist(snap["delivered"], road)
    landing, t_close = predict_landing(crossing, snap["pipeline"] + commands, snap["delivered"],
                                       theta, snap["y"], road)
    closure = res.trace.closures("transmission")[0]
    # reference: the full plant's landing; the crossing model is linearized mid-gap (docs/pid.md,
    # 'What it cannot do'): 0.2 rad/s is the first-order error of its ring at these speeds
    assert landing == pytest.approx(closure.rel_speed, abs=0.2)
    assert 1.0 + t_close == pytest.approx(closure.time, abs=0.005)


@pytest.mark.parametrize("name", SCENARIOS)
def test_pedal_landing_predicts_what_none_lands_at(name):
    """The pedal alone (the request at its rate, unshaped): the model's landing against
    `none`'s in the full plant, within 2%."""
    snap = {}
    probe = ActiveDampingPid()

    class Recorded(PassThrough):
        def step(self, t, m, r):
            if abs(t - 1.01) < 1e-9:
                snap.update(delivered=m.delivered_torque_estimate, wheel=m.wheel_speed,
                            engine=m.engine_speed, request=r)
            return super().step(t, m, r)

    none = Recorded()
    res = run_closed_loop(scenario_by_name(name), none)
    probe.reset(none.context)
    road = float(probe.model.road(probe.model.total_ratio * snap["wheel"]))
    theta = probe.crossing.contact_twist(snap["delivered"], road)
    y = snap["engine"] - probe.model.total_ratio * snap["wheel"]
    landing = pedal_landing(probe.crossing, snap["request"], 500.0, snap["delivered"], theta, y,
                            road)
    # reference: the full plant's landing under the pedal's own ramp: without a push the crossing
    # is slow and the mid-gap linearization nearly exact
    assert landing == pytest.approx(res.trace.closures("transmission")[0].rel_speed, rel=0.02)


def test_the_ring_is_the_plants_own_free_oscillation():
    """The output side's ring with the transmission open (gear set and propshaft against the
    wheels), from the plant linearized mid-gap, against a damped cosine fitted to the output
    pair i_t·ω_out − n·ω_w of `none`'s 3rd-gear crossing: frequency within 1%, damping within
    15%."""
    s = scenario_by_name("tip-in-gear3-500")
    tr = run_closed_loop(s, PassThrough()).trace
    opening = next(e for e in tr.events if e.element == "transmission").time
    closing = tr.closures("transmission")[0].time
    ring = tr["turbine_speed"] - tr["wheel_speed_reflected"] - tr["transmission_rel_speed"]
    k = (tr.time >= opening) & (tr.time < closing - 0.001)
    s_ = tr.time[k] - opening

    def damped(x, a, b, sigma, omega):
        return np.exp(-sigma * x) * (a * np.cos(omega * x) + b * np.sin(omega * x))

    (_, _, sigma, omega), _ = curve_fit(damped, s_, ring[k], p0=[0.6, 0.1, 7.0, 2 * math.pi * 15])
    mode = transmission_open_ring(s.params(), s.gear, 1600 * math.pi / 30)
    # reference: a damped cosine fitted to the plant's own ring (least squares over ~4 periods:
    # frequency to < 1%, damping ratio to ~15% from so few periods)
    assert mode.frequency_hz == pytest.approx(math.hypot(sigma, omega) / (2 * math.pi), rel=0.01)
    assert mode.damping_ratio == pytest.approx(sigma / math.hypot(sigma, omega), rel=0.15)


def test_the_guard_holds_back_only_a_push_that_would_land_too_hard():
    """At 500 N·m/s in 5th gear the PID's own push already lands inside the guard: the
    commands are the unguarded ones to the bit. In 3rd gear the unguarded push lands the
    transmission at 1.27 rad/s; the guarded one under the issue's −50% bound."""
    s = scenario_by_name("tip-in-traversal-500")
    guarded = run_closed_loop(s, ActiveDampingPid()).trace["torque_request"]
    plain = run_closed_loop(s, ActiveDampingPid(PidSettings(landing_guard=0.0)))
    assert np.array_equal(guarded, plain.trace["torque_request"])
    s3 = scenario_by_name("tip-in-gear3-500")
    gear_ratio = s3.params().gear_ratio(s3.gear)
    unguarded = run_closed_loop(s3, ActiveDampingPid(PidSettings(landing_guard=0.0))).trace
    with_guard = run_closed_loop(s3, ActiveDampingPid()).trace
    none = run_closed_loop(s3, PassThrough()).trace
    land = {k: tr.closures("transmission")[0].rel_speed / gear_ratio
            for k, tr in (("unguarded", unguarded), ("guarded", with_guard), ("none", none))}
    assert land["unguarded"] > 0.5 * land["none"]
    assert land["guarded"] <= 0.5 * land["none"]


def test_landing_guard_is_validated_and_zero_turns_it_off():
    with pytest.raises(ParameterError, match=r"pid\.landing_guard"):
        PidSettings(landing_guard=1.5)
    with pytest.raises(ParameterError, match=r"pid\.landing_guard"):
        PidSettings(landing_guard=True)
    context = ControllerContext(5, 0.01, DrivelineParams(), -30.0)
    off, on = ActiveDampingPid(PidSettings(landing_guard=0.0)), ActiveDampingPid()
    off.reset(context)
    on.reset(context)
    assert off.crossing is None and on.crossing is not None

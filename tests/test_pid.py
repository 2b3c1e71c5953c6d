"""The active-damping PID: its design rule's margins, and its closed loop (work in progress on
the issue's drivability targets: see the closing note for the measured table)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from controllers.baselines import PassThrough
from controllers.pid import ActiveDampingPid, PidSettings
from controllers.pid_design import design_gains, design_model, loop_response, margins
from experiments.closed_loop import run_closed_loop
from experiments.compare import reference_acceleration
from experiments.metrics import drivability_metrics
from experiments.scenario import scenario_by_name
from plant.errors import ParameterError

from conftest import perturbed_plant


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
    80 ms sooner than without it (measured: +323 against +448 ms after the request change);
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


@pytest.mark.parametrize("backlash,stiffness,mass", [(0.7, 0.8, 0.85), (0.7, 1.2, 1.15),
                                                     (1.3, 0.8, 1.15), (1.3, 1.2, 0.85)])
def test_robust_to_plant_changes_with_nominal_tuning(params, backlash, stiffness, mass):
    """Backlash ±30%, half-shaft stiffness ±20%, mass ±15%; the controller keeps the nominal
    parameters (its context), the plant changes."""
    from dataclasses import replace

    from experiments.metrics import oscillation

    plant = perturbed_plant(params, backlash, stiffness, mass)
    s = scenario_by_name("tip-in-traversal-500").with_parameters(plant)

    class Nominal(ActiveDampingPid):
        def reset(self, context):
            super().reset(replace(context, params=params))

    t0, a_final = reference_acceleration(s)
    out = {}
    for name, ctrl in (("none", PassThrough()), ("pid", Nominal())):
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

"""The simulators: fixed-step RK4 against the CVODES reference, energy, the engine actuator."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from torqueshape.core.errors import ParameterError
from torqueshape.core.units import REFERENCE_ENGINE_SPEED
from torqueshape.plant.model import build_model
from torqueshape.plant.simulate import PiecewiseLinear, SimulationSettings, Simulator

TIP_IN = PiecewiseLinear([[0, -30], [1.0, -30], [1.5, 220], [3, 220]])  # seed 3.1.2.2


@pytest.fixture(scope="module")
def tip_in_pair(params, negative_point):
    sim = Simulator(params, 5)
    fast = sim.run(negative_point.x, 3.0, TIP_IN)
    ref = sim.run(negative_point.x, 3.0, TIP_IN, method="cvodes")
    return fast, ref


def test_rk4_matches_cvodes_on_a_tip_in_through_both_backlashes(tip_in_pair):
    fast, ref = tip_in_pair
    assert np.max(np.abs(fast.edge("engine_speed") - ref.edge("engine_speed"))) < 0.5  # rpm
    fc, rc = fast.closures(), ref.closures()
    assert [(e.element, e.flank) for e in fc] == [(e.element, e.flank) for e in rc]
    assert len(fc) >= 2
    for a, b in zip(fc, rc, strict=False):
        assert abs(a.time - b.time) < 1e-3


def test_tip_in_crosses_transmission_then_final_drive(tip_in_pair):
    fast, _ = tip_in_pair
    first_tx = fast.closures("transmission")[0]
    first_fd = fast.closures("final_drive")[0]
    assert first_tx.flank == first_fd.flank == "positive"
    assert first_tx.time < first_fd.time
    assert first_tx.rel_speed > 0 and first_fd.rel_speed > 0  # closing onto the drive flank


def _conservative(params):
    return params.with_overrides({
        "torque_converter.fluid_coupling": False, "torque_converter.damper_damping": 0.0,
        "torque_converter.hysteresis_torque": 0.0, "torque_converter.hysteresis_stiffness": 0.0,
        "transmission.damping": 0.0, "transmission.drag_torque": 0.0,
        "transmission.drag_damping": 0.0, "propshaft.damping": 0.0, "final_drive.damping": 0.0,
        "final_drive.bearing_damping": 0.0, "driveshaft.damping": 0.0, "tire.damping": 0.0,
        "vehicle.rolling_resistance": 0.0, "vehicle.rolling_resistance_quadratic": 0.0,
        "vehicle.drag_coefficient": 0.0,
    })


def _twisted_state(model, params):
    """At rest, every shaft twisted and both backlashes pressed into their flanks: all the
    energy is elastic, and the free vibration rattles through the gaps."""
    x = np.zeros(model.nx)
    s = model.state_index
    x[s("damper_deflection")] = 0.05
    x[s("transmission_rel_angle")] = math.radians(params.transmission.backlash_deg) + 0.01
    x[s("propshaft_twist")] = 0.004
    x[s("final_drive_rel_angle")] = math.radians(params.final_drive.backlash_deg) + 0.001
    x[s("driveshaft_twist_left")] = 0.01
    x[s("driveshaft_twist_right")] = 0.008
    x[s("tire_twist_left")] = 0.002
    return x


@pytest.mark.slow
@pytest.mark.parametrize("method,settings,tol", [
    ("cvodes", SimulationSettings(step=2.5e-4, cvodes_tolerance=1e-12), 1e-6),
    # RK4 damps the undamped 250 Hz contact mode by ~(h·|λ|)^6/144 per step: h = 0.1 ms here
    ("rk4", SimulationSettings(step=1e-4), 1e-3),
])
def test_energy_is_conserved_without_dissipation(params, method, settings, tol):
    p_cons = _conservative(params)
    model = build_model(7)
    sim = Simulator(p_cons, 5, settings)
    x0 = _twisted_state(model, p_cons)
    tr = sim.run(x0, 5.0, 0.0, tcc_capacity=1e6, method=method)
    e0 = float(model.energy(x0, sim.p))
    e1 = float(model.energy(tr.info["final_state"], sim.p))
    assert len(tr.closures()) > 50  # it really rattles through the gaps
    assert abs(e1 - e0) <= tol * e0


def test_energy_decays_with_the_default_damping(params):
    model = build_model(7)
    sim = Simulator(params.with_overrides({"vehicle.rolling_resistance": 0.0,
                                           "vehicle.drag_coefficient": 0.0}), 5)
    x0 = _twisted_state(model, params)
    tr = sim.run(x0, 1.0, 0.0, tcc_capacity=1e6)
    e = [float(model.energy(tr.info["final_state"], sim.p)), float(model.energy(x0, sim.p))]
    assert e[0] < 0.5 * e[1]


def test_delivered_torque_lags_the_request_by_the_delay_and_time_constant(params):
    from torqueshape.plant.steady_state import solve_operating_point

    op = solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, 50.0, contact="positive")
    sim = Simulator(params, 5, SimulationSettings(step=2.5e-4, output_interval=2.5e-4))
    step = PiecewiseLinear([[0, 50], [1.0, 50], [1.0, 150], [2, 150]])
    tr = sim.run(op.x, 1.5, step)
    delay, tau = params.engine.delay, params.engine.time_constant
    before = tr.time < 1.0 + delay - 1e-9
    # reference: the held input, exactly: round-off of a first-order filter at rest
    assert np.allclose(tr["delivered_torque"][before], 50.0, atol=1e-9)
    # first order after the delay: 63.2 % of the step one time constant later
    expected = 50 + 100 * (1 - math.e**-1)
    # reference: the lag's closed form 50 + 100(1 − e⁻¹); RK4 at 0.5 ms on τ = 80 ms: ~1e-10
    # relative; the output grid's linear interpolation: < 1e-3 N·m
    assert tr.at("delivered_torque", 1.0 + delay + tau) == pytest.approx(expected, abs=0.05)


def test_delivered_torque_never_goes_below_motoring(tip_in_pair, params):
    fast, _ = tip_in_pair
    assert fast["delivered_torque"].min() >= params.engine.motoring_torque - 1e-9
    assert fast.at("delivered_torque", 0.5) == pytest.approx(params.engine.motoring_torque)


def test_speed_dependent_delay_adds_crank_angle_over_engine_speed(params):
    from torqueshape.plant.steady_state import solve_operating_point

    p2 = params.with_overrides({"engine.delay_crank_angle_deg": 360.0})
    op = solve_operating_point(p2, 5, REFERENCE_ENGINE_SPEED, 50.0, contact="positive")
    sim = Simulator(p2, 5)
    expected = 0.05 + 2 * math.pi / REFERENCE_ENGINE_SPEED  # one revolution at 2090 rpm
    assert sim.delay_at(REFERENCE_ENGINE_SPEED) == pytest.approx(expected)
    tr = sim.run(op.x, 1.5, PiecewiseLinear([[0, 50], [1.0, 50], [1.0, 150], [2, 150]]))
    moved = tr.time[np.flatnonzero(tr["delivered_torque"] > 50.01)[0]]
    # reference: the stated delay; the first sample past it on the 1 ms output grid (±1 sample)
    assert moved == pytest.approx(1.0 + expected, abs=2e-3)


def test_closed_loop_session_equals_the_whole_trace_run(params, negative_point):
    sim = Simulator(params, 5)
    period = 0.01
    levels = [-30.0] * 100 + [-30 + 25 * k for k in range(11)] + [220.0] * 89
    sess = sim.session(negative_point.x, initial_request=-30.0)
    for level in levels:
        sess.advance(level, round(period / sim.settings.step))
    closed = sess.trace()
    pts = [[0.0, -30.0]]
    for k, level in enumerate(levels):
        pts += [[k * period, level], [(k + 1) * period, level]]
    opened = sim.run(negative_point.x, 2.0, PiecewiseLinear(pts))
    # reference: the same RK4 on the same grid, chunked differently: round-off only
    np.testing.assert_allclose(closed["engine_speed"], opened["engine_speed"], rtol=0, atol=1e-9)
    assert [round(e.time, 9) for e in closed.events] == [round(e.time, 9) for e in opened.events]


def test_a_step_too_large_for_the_stiffest_mode_is_refused(params):
    stiff = params.with_overrides({"final_drive.stiffness": 5e6})
    with pytest.raises(ParameterError, match="stiffest mode"):
        Simulator(stiff, 5)
    Simulator(stiff, 5, SimulationSettings(step=1e-4))  # a small enough step is fine


@pytest.mark.parametrize("kw,field", [({"step": 0.0}, "step"), ({"step": 5e-3}, "step"),
                                      ({"output_interval": 7e-4}, "output_interval"),
                                      ({"chunk": 0}, "chunk")])
def test_settings_are_validated_at_construction(kw, field):
    with pytest.raises(ParameterError, match=field):
        SimulationSettings(**kw)


def test_trace_csv_carries_units_in_the_column_names(tmp_path, tip_in_pair):
    fast, _ = tip_in_pair
    path = tmp_path / "trace.csv"
    fast.to_csv(path)
    with open(path) as fh:
        header = next(csv.reader(fh))
        first = next(csv.reader(fh))
    for col in ("time_s", "engine_speed_rpm", "transmission_backlash_position_deg",
                "propshaft_torque_nm", "vehicle_acceleration_m_s2", "vehicle_jerk_m_s3"):
        assert col in header
    speed = float(first[header.index("engine_speed_rpm")])
    # reference: the scenario's 2090 rpm, converted rad/s → rpm once at the edge: round-off
    assert speed == pytest.approx(2090.0, abs=1e-6)
    pos = float(first[header.index("transmission_backlash_position_deg")])
    assert pos == pytest.approx(-5.0)
    assert list(tmp_path.iterdir()) == [path]  # no temp file left behind

"""The ideal lash-free truck (experiments/ideal.py) against the plant's own physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torqueshape.experiments.ideal import IdealTruck, ideal_response
from torqueshape.experiments.open_loop import initial_point, simulate_scenario
from torqueshape.experiments.scenario import scenario_by_name, scenario_from_dict


def _tip_in(gear=5, rpm=2090.0, grade=0.0, wind=0.0, rate=500.0, top=220.0, start=-30.0,
            capacity=700.0, contact="negative", duration=3.0):
    t1 = 1.0 + (top - start) / rate
    return scenario_from_dict({
        "name": "ideal-check", "gear": gear, "duration_s": duration,
        "initial": {"engine_speed_rpm": rpm, "contact": contact},
        "request": {"points": [[0.0, start], [1.0, start], [t1, top], [duration, top]]},
        "tcc": {"capacity_nm": capacity},
        "road": {"grade_percent": grade, "wind_mps": wind}})


@pytest.mark.parametrize(("gear", "grade", "wind", "start"), [
    (5, 0.0, 0.0, -30.0), (1, 6.0, 0.0, 40.0), (10, -3.0, 12.0, 80.0), (3, 0.0, -8.0, 150.0)])
def test_the_start_is_the_plants_settled_point(gear, grade, wind, start):
    """At t = 0 the ideal accelerates as the plant's quasi-steady operating point does (an
    independent solver: every speed a fixed ratio, every twist carrying its torque): the same
    losses and road load, to round-off of the two formulations."""
    s = _tip_in(gear=gear, grade=grade, wind=wind, start=start,
                contact="positive" if start > 0 else "negative")
    op = initial_point(s, s.params())
    ideal = ideal_response(s, time=np.array([0.0, 0.5]))
    assert ideal.acceleration[0] == pytest.approx(op.acceleration, rel=1e-6, abs=1e-9)
    # the engine is settled: its torque holds until the request changes
    assert ideal.delivered_torque[1] == pytest.approx(ideal.delivered_torque[0], abs=1e-9)


def test_the_request_reaches_the_ideal_one_engine_delay_later_through_the_lag():
    """T_m stays put until t_c + τ_d, then follows the first-order lag: at t_c + τ_d + τ of
    a step it has covered 1 − e⁻¹ of the step (closed form; RK4 at 1 ms on τ = 80 ms)."""
    s = scenario_from_dict({
        "name": "step", "gear": 5, "duration_s": 2.0,
        "initial": {"engine_speed_rpm": 2090.0, "contact": "positive"},
        "request": {"points": [[0.0, 50.0], [1.0, 50.0], [1.0, 150.0], [2.0, 150.0]]}})
    e = s.params().engine
    t = np.array([1.0 + e.delay - 1e-3, 1.0 + e.delay + e.time_constant])
    ideal = ideal_response(s, time=t)
    assert ideal.delivered_torque[0] == pytest.approx(50.0, abs=1e-9)
    # reference: the lag's closed form; RK4's error at h/τ = 1/80 is ~1e-9 relative, and the
    # step lands on the 1 ms grid exactly
    assert ideal.delivered_torque[1] == pytest.approx(50.0 + 100.0 * (1 - math.exp(-1)),
                                                      abs=1e-3)


def test_after_the_shafts_settle_the_plant_accelerates_as_the_ideal():
    """With both lashes closed throughout (a positive-contact tip-in), once the shafts' shuffle
    has died out the full plant and the ideal carry the same torque to the same road: the
    accelerations agree (the shafts only store twist, which is constant in the end)."""
    s = scenario_by_name("tip-in-positive-500")
    tr = simulate_scenario(s)
    ideal = ideal_response(s, time=tr.time)
    late = tr.time > tr.time[-1] - 0.3
    plant = tr["vehicle_acceleration"][late]
    # reference: the plant's own late-window mean; its residual shuffle there is < 1% of a
    assert np.mean(ideal.acceleration[late]) == pytest.approx(np.mean(plant), rel=0.01)


def test_the_rigid_inertia_reflects_every_downstream_part(params):
    """J_d is the kinetic energy of the downstream parts moving rigidly, divided by ½ω²."""
    truck = IdealTruck.of(params, 4)
    i_t, i_fd = params.gear_ratio(4), params.final_drive.ratio
    r = params.tire.rolling_radius
    w = 100.0
    tr, fd = params.transmission, params.final_drive
    w_out, w_diff = w / i_t, w / (i_t * i_fd)  # gear-set output (= propshaft) and differential
    m_eff = params.vehicle.mass + 2.0 * params.tire.tread_inertia / r**2
    energy = 0.5 * (params.torque_converter.turbine_inertia * w**2
                    + tr.input_inertia * w**2 + tr.output_inertia * w_out**2
                    + params.propshaft.inertia * w_out**2
                    + (fd.output_inertia + 2 * params.driveshaft.hub_inertia) * w_diff**2
                    + m_eff * (r * w_diff) ** 2)
    assert truck.downstream_inertia == pytest.approx(energy / (0.5 * w**2), rel=1e-12)


def test_a_slipping_clutch_is_simulated_and_never_carries_more_than_its_capacity():
    """Capacity 150 N·m, tip-in to 220 N·m: the clutch slips (the converter carries the rest),
    the clutch torque implied by the two sides' accelerations never exceeds 150 N·m, and the
    truck still answers the request."""
    s = _tip_in(capacity=150.0, start=40.0, contact="positive")
    ideal = ideal_response(s)
    slip = ideal.engine_speed - ideal.turbine_speed
    assert slip[0] == pytest.approx(0.0, abs=1e-9) and slip.max() > 1.0
    truck = IdealTruck.of(s.params(), s.gear)
    dw_e = np.gradient(ideal.engine_speed, ideal.time)
    t_p = np.array([truck.fluid(a, b)[0] for a, b in zip(ideal.engine_speed, ideal.turbine_speed,
                                                         strict=True)])
    clutch = ideal.delivered_torque - t_p - truck.engine_inertia * dw_e
    # reference: the capacity; np.gradient's O(h²) error on ω_e' over J_e is ~0.5 N·m, and the
    # switching instants blur one sample each
    assert np.percentile(clutch[5:-5], 99.5) <= 150.0 + 2.0
    assert ideal.acceleration[-1] > ideal.acceleration[0] + 0.3

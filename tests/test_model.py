"""The assembled plant: modes, kinematics, names."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from torqueshape.core.units import REFERENCE_ENGINE_SPEED, rpm_to_rad_s
from torqueshape.plant.model import OUTPUTS, STATES, build_model
from torqueshape.plant.modes import shuffle_mode
from torqueshape.plant.simulate import SimulationSettings, Simulator
from torqueshape.plant.steady_state import solve_operating_point


def test_shuffle_mode_at_fifth_gear_is_seven_to_eight_hz(params):
    mode = shuffle_mode(params, 5, REFERENCE_ENGINE_SPEED)
    assert 7.0 <= mode.frequency_hz <= 8.0
    assert 0.0 < mode.damping_ratio < 0.2  # lightly damped, as a shuffle is


def test_shuffle_frequency_rises_with_gear_number(params):
    f = [shuffle_mode(params, g, REFERENCE_ENGINE_SPEED).frequency_hz for g in range(1, 11)]
    assert all(b > a for a, b in itertools.pairwise(f)), f


def test_shuffle_mode_is_the_same_on_either_flank(params):
    pos = shuffle_mode(params, 5, REFERENCE_ENGINE_SPEED, contact="positive", delivered_torque=80.0)
    neg = shuffle_mode(params, 5, REFERENCE_ENGINE_SPEED, contact="negative",
                       delivered_torque=-10.0)
    # reference: the other flank's linearization; the only difference is the operating point's
    # converter slip and Dahl stiffness, which move the frequency by well under 2%
    assert pos.frequency_hz == pytest.approx(neg.frequency_hz, rel=0.02)


def test_names_are_unique_and_looked_up():
    m = build_model(7)
    assert len(set(m.state_names)) == len(STATES) == m.nx
    assert len(set(m.output_names)) == len(OUTPUTS)
    assert m.state_names[m.state_index("vehicle_speed")] == "vehicle_speed"
    with pytest.raises(KeyError, match="unknown state 'bogus'"):
        m.state_index("bogus")


def _ratio_errors(tr, params, gear) -> float:
    i_t, i_fd = params.gear_ratio(gear), params.final_drive.ratio
    r = params.tire.rolling_radius
    errs = [
        tr["engine_speed"] / tr["turbine_speed"] - 1.0,
        tr["turbine_speed"] / (i_t * tr["transmission_output_speed"]) - 1.0,
        tr["transmission_output_speed"] / (i_fd * tr["wheel_speed"]) - 1.0,
        tr["wheel_speed"] * r / tr["vehicle_speed"] - 1.0,
    ]
    return float(max(np.max(np.abs(e)) for e in errs))


@pytest.mark.slow
@pytest.mark.parametrize("gear", [1, 5, 10, "R"])
def test_locked_chain_reproduces_the_gear_ratios_exactly(params, gear):
    # At the cruise point every speed must hold its exact kinematic ratio for good: if torque
    # reflection and kinematics disagreed anywhere, the chain would wind up.
    op = solve_operating_point(params, gear, rpm_to_rad_s(1500), None, contact="positive")
    tr = Simulator(params, gear).run(op.x, 2.0, op.delivered_torque)
    assert _ratio_errors(tr, params, gear) < 1e-10
    assert abs(tr["vehicle_acceleration"]).max() < 1e-8
    if gear == "R":
        assert tr["vehicle_speed"][0] < 0  # reverse drives the truck backwards


@pytest.mark.slow
def test_stiffer_chain_approaches_the_rigid_ratios_under_acceleration(params):
    # Accelerating, the shafts twist a little more as road load grows, so speeds deviate from
    # the rigid ratios by O(1/k): ten times stiffer, about ten times closer.
    def worst(scale: float) -> float:
        names = ["torque_converter.damper_stiffness", "transmission.stiffness",
                 "propshaft.stiffness", "final_drive.stiffness", "driveshaft.stiffness_left",
                 "driveshaft.stiffness_right", "tire.stiffness"]
        p = params.with_overrides({n: _get(params, n) * scale for n in names})
        op = solve_operating_point(p, 3, rpm_to_rad_s(1500), 250.0, contact="positive")
        sim = Simulator(p, 3, SimulationSettings(step=1e-4))
        return _ratio_errors(sim.run(op.x, 1.0, 250.0), p, 3)

    soft, stiff = worst(1.0), worst(10.0)
    assert soft < 1e-5
    assert 5.0 < soft / stiff < 20.0


def _get(params, dotted: str) -> float:
    group, name = dotted.split(".")
    return getattr(getattr(params, group), name)


def test_model_jerk_matches_the_derivative_of_acceleration(params, negative_point):
    sim = Simulator(params, 5)
    tr = sim.run(negative_point.x, 2.0, lambda t: np.where(t < 1.0, -30.0, 150.0))
    a, j, t = tr["vehicle_acceleration"], tr["vehicle_jerk"], tr.time
    late = t > 1.6  # in contact, smooth: the model's jerk equals d(a)/dt
    jd = np.gradient(a, t)
    err = np.max(np.abs(jd[late] - j[late])) / np.max(np.abs(j[late]))
    assert err < 0.02

"""The pre-loaded initial state: a simulation held at its input shows no start-up transient."""

from __future__ import annotations

import numpy as np
import pytest

from torqueshape.core.errors import OperatingPointError, ParameterError
from torqueshape.core.units import REFERENCE_ENGINE_SPEED
from torqueshape.plant.simulate import Simulator
from torqueshape.plant.steady_state import solve_operating_point

SHAFTS = ["clutch_torque", "transmission_torque", "propshaft_torque", "final_drive_torque",
          "driveshaft_torque", "tire_torque"]


@pytest.mark.parametrize("gear,contact", [(5, "positive"), (2, "positive"), (9, "positive")])
def test_cruise_point_holds_every_shaft_torque(params, gear, contact):
    op = solve_operating_point(params, gear, REFERENCE_ENGINE_SPEED, None, contact=contact)
    assert op.acceleration == 0.0 and op.delivered_torque > 0
    tr = Simulator(params, gear).run(op.x, 2.0, op.delivered_torque)
    for name in SHAFTS:
        sig = tr[name]
        assert np.max(np.abs(sig - sig[0])) <= 1e-6 * abs(sig[0]), name


@pytest.mark.parametrize("torque,contact", [(150.0, "positive"), (-10.0, "negative"),
                                            (400.0, "positive")])
def test_accelerating_point_starts_without_oscillation(params, torque, contact):
    # Not a fixed point (road load changes with speed), but there must be no start-up ring:
    # after removing a smooth quadratic trend, what is left is below 1e-3 of the shaft torque.
    op = solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, torque, contact=contact)
    tr = Simulator(params, 5).run(op.x, 2.0, torque)
    t = tr.time
    for name in SHAFTS:
        sig = tr[name]
        trend = np.polyval(np.polyfit(t, sig, 2), t)
        assert np.max(np.abs(sig - trend)) <= 1e-3 * np.max(np.abs(sig)), name


def test_contact_sides_and_kinematics(params, negative_point):
    x = negative_point.x
    m_b = np.radians(params.transmission.backlash_deg)
    assert x[5] < -m_b  # transmission_rel_angle beyond the negative flank
    assert negative_point.acceleration < 0  # motoring plus road load slow the truck


def test_torque_against_the_contact_side_is_refused(params):
    with pytest.raises(OperatingPointError, match="against the requested 'negative' contact"):
        solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, 150.0, contact="negative")
    with pytest.raises(OperatingPointError, match="cruise torque"):
        solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, None, contact="negative")


def test_slipping_clutch_and_engine_range_are_refused(params):
    with pytest.raises(OperatingPointError, match="slips"):
        solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, 300.0, tcc_capacity=50.0)
    with pytest.raises(OperatingPointError, match="outside the engine's range"):
        solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, 900.0)


@pytest.mark.parametrize("kw,field", [({"engine_speed": -5.0}, "engine_speed"),
                                      ({"contact": "sideways"}, "contact"),
                                      ({"tcc_capacity": -1.0}, "tcc_capacity"),
                                      ({"delivered_torque": float("nan")}, "delivered_torque")])
def test_bad_arguments_name_the_field(params, kw, field):
    args = {"engine_speed": REFERENCE_ENGINE_SPEED, "delivered_torque": 50.0} | kw
    speed = args.pop("engine_speed")
    with pytest.raises(ParameterError, match=field):
        solve_operating_point(params, 5, speed, args.pop("delivered_torque"), **args)

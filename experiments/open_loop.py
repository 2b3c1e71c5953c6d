"""Open-loop runs of a scenario: the request goes straight to the engine (through its delay)."""

from __future__ import annotations

import numpy as np

from experiments.scenario import Scenario
from plant.components import full_load_torque
from plant.parameters import DrivelineParams
from plant.simulate import SimulationSettings, Simulator
from plant.steady_state import OperatingPoint, solve_operating_point
from plant.trace import Trace


def initial_point(scenario: Scenario, params: DrivelineParams) -> OperatingPoint:
    """The settled, pre-loaded state at t = 0: delivered torque = the initial request,
    bounded by the engine's motoring and full-load torque (so -30 N·m asks for -10 N·m)."""
    e = params.engine
    req0 = float(scenario.request()(0.0))
    top = float(full_load_torque(scenario.engine_speed,
                                 np.array(e.full_load_speed_rpm) * np.pi / 30,
                                 np.array(e.full_load_torque)))
    delivered = min(max(req0, e.motoring_torque), top)
    return solve_operating_point(
        params, scenario.gear, scenario.engine_speed, delivered, contact=scenario.contact,
        tcc_capacity=float(scenario.tcc_capacity()(0.0)),
        grade_percent=scenario.grade_percent, wind_speed=scenario.wind_speed,
    )


def simulate_scenario(
    scenario: Scenario,
    settings: SimulationSettings | None = None,
    base_params: DrivelineParams | None = None,
    method: str = "rk4",
) -> Trace:
    """Simulate ``scenario`` open loop from its settled initial state."""
    params = scenario.params(base_params)
    sim = Simulator(params, scenario.gear, settings)
    op = initial_point(scenario, params)
    trace = sim.run(
        op.x, scenario.duration, scenario.request(), tcc_capacity=scenario.tcc_capacity(),
        grade_percent=scenario.grade_percent, wind_speed=scenario.wind_speed, method=method,
    )
    trace.info["scenario"] = scenario.name
    return trace

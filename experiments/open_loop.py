"""Open-loop runs of a scenario: the request goes straight to the engine (through its delay)."""

from __future__ import annotations

from torqueshape.experiments.scenario import Scenario
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.simulate import SimulationSettings, Simulator
from torqueshape.plant.steady_state import OperatingPoint, solve_operating_point
from torqueshape.plant.trace import Trace

__all__ = [
    "initial_point",
    "simulate_scenario",
]


def initial_point(scenario: Scenario, params: DrivelineParams) -> OperatingPoint:
    """The settled, pre-loaded state at t = 0: delivered torque = the initial request,
    bounded by the engine's motoring and full-load torque (so -30 N·m asks for -10 N·m)."""
    e = params.engine
    req0 = float(scenario.request()(0.0))
    top = params.si.full_load_torque_at(scenario.engine_speed)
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

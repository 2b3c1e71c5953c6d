"""The closed-loop harness: a discrete controller on the full plant.

Every period T (default 10 ms): measure, call the controller, hold its command (ZOH); the
command then passes through the engine's delay and lag while the plant advances T/h RK4
sub-steps. Deterministic: the same scenario and controller give bit-identical traces. A
wall-clock time budget per step is applied only when asked for (``realtime``, the CLI's
``--realtime``), because it makes a result depend on the machine's load.

A controller that raises, returns a non-finite or non-number command, or (``realtime``) overruns
its time budget is contained: the harness applies the safe fallback instead — the driver request,
rate limited from the last applied command — counts it, and carries on.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from torqueshape.controllers.base import Controller, ControllerContext, Measurement, rate_limit
from torqueshape.core.errors import ParameterError
from torqueshape.core.settings import Settings, flag, positive
from torqueshape.experiments.open_loop import initial_point
from torqueshape.experiments.scenario import Scenario
from torqueshape.plant.sensors import SensorFaults, SensorSettings, SensorSuite
from torqueshape.plant.simulate import SimulationSettings, Simulator
from torqueshape.plant.trace import Trace

__all__ = [
    "ClosedLoopResult",
    "HarnessSettings",
    "controller_context",
    "measure",
    "run_closed_loop",
    "true_signals",
]


@dataclass(frozen=True)
class HarnessSettings(Settings):
    """Validated at construction. ``period`` must be a whole number of plant sub-steps."""

    group = "harness"
    period: float = positive(0.01, "controller period [s]")
    fallback_rate: float = positive(1000.0, "rate limit of the safe fallback [N·m/s]")
    time_budget: float = positive(0.5, "wall time a controller step may take under realtime [s]")
    realtime: bool = flag(False, doc="apply time_budget: a step over it is replaced by the safe "
                                     "fallback (the result then depends on the machine's load)")
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    # what a controller reads (plant/sensors.py); reference rows read exact signals
    sensors: SensorSettings = field(default_factory=SensorSettings)

    def check(self) -> None:
        h = self.simulation.step
        n = self.period / h
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ParameterError("harness.period", self.period,
                                 f"a whole multiple of the plant step {h} s")

    @property
    def substeps(self) -> int:
        return round(self.period / self.simulation.step)


@dataclass
class ClosedLoopResult:
    scenario: Scenario
    controller: str
    description: str
    uses_oracle: bool
    trace: Trace
    fallbacks: int
    fallback_reasons: list[str]
    solve_times_ms: list[float]
    modes: list[str]
    reference: bool = False  # a reference row: ideal signals, the truck's own model
    estimator: str = "—"
    sensor_faults: list[str] = field(default_factory=list)


def true_signals(sim: Simulator, X: np.ndarray) -> dict[str, np.ndarray]:
    """The measured quantities' true values from states (one column per sample, or one
    state vector): speeds [rad/s], delivered torque [N·m]."""
    s = sim.model.state_index
    return {"engine_speed": X[s("engine_speed")],
            "transmission_input_speed": X[s("turbine_speed")],
            "transmission_output_speed": X[s("gearset_speed")] / sim.params.gear_ratio(sim.gear),
            "wheel_speed_left": X[s("hub_speed_left")],
            "wheel_speed_right": X[s("hub_speed_right")],
            "delivered_torque": X[s("delivered_torque")]}


def measure(sim: Simulator, x: np.ndarray, with_state: bool,
            sensors: SensorSuite | None = None, t: float = 0.0) -> Measurement:
    """What the controller reads: the sensors' sample at ``t`` (exact values without them),
    and the true state for an oracle controller."""
    v = sensors.sample(t) if sensors is not None else {
        k: float(val) for k, val in true_signals(sim, x).items()}
    return Measurement(
        engine_speed=float(v["engine_speed"]),
        transmission_input_speed=float(v["transmission_input_speed"]),
        transmission_output_speed=float(v["transmission_output_speed"]),
        wheel_speed_left=float(v["wheel_speed_left"]),
        wheel_speed_right=float(v["wheel_speed_right"]),
        delivered_torque_estimate=float(v["delivered_torque"]),
        state=x.copy() if with_state else None,
    )


def _step(controller: Controller, t: float, meas: Measurement, r: float,
          time_budget: float | None) -> tuple[object, str | None]:
    """(command, None), or (anything, why it cannot be used): a raise, a non-number, a
    non-finite number, or a step over its wall-time budget (None: no budget)."""
    reason = None
    cmd: object = None
    start = time.perf_counter()
    try:
        cmd = controller.step(t, meas, r)
        if isinstance(cmd, bool) or not isinstance(cmd, (int, float, np.floating)):
            reason = f"returned {type(cmd).__name__}"
        elif not math.isfinite(cmd):
            reason = f"returned {cmd}"
    except Exception as exc:  # a failing controller must not stop the closed loop
        reason = f"raised {type(exc).__name__}: {exc}"
    if reason is None and time_budget is not None and time.perf_counter() - start > time_budget:
        reason = "over its time budget"
    return cmd, reason


def _tell_applied(controller: Controller, cmd: float, own: bool, t: float,
                  reasons: list[str]) -> None:
    """``controller.applied``; a failing hook is noted, and must not stop the loop either."""
    try:
        controller.applied(cmd, own)
    except Exception as exc:
        reasons.append(f"t = {t:.3f} s: applied() raised {type(exc).__name__}: {exc}")


def controller_context(scenario: Scenario, controller: Controller, period: float,
                       sensors: SensorSettings, initial_request: float,
                       state_names: tuple[str, ...]) -> ControllerContext:
    """What ``controller`` is told at reset: its own model (the scenario's
    ``controller_params``; the truck's own for a reference row) and its sensors as designed
    (the run's kind and layout, without the truck's torque-signal bias and gain error, which no
    calibration knows; exact signals for a reference row)."""
    reference = getattr(controller, "reference_row", False)
    params = scenario.params() if reference else scenario.controller_params()
    if reference:
        sensors = SensorSettings.ideal()
    else:
        sensors = replace(sensors, torque=replace(sensors.torque, bias_nm=0.0, gain_error=0.0),
                          faults=SensorFaults())
    return ControllerContext(scenario.gear, period, params, initial_request, state_names,
                             sensors)


def _sensor_faults(controller: Controller, reasons: list[str]) -> list[str]:
    """The sensor faults the controller found; a failing hook is noted, never raised."""
    try:
        return list(controller.sensor_faults())
    except Exception as exc:
        reasons.append(f"sensor_faults() raised {type(exc).__name__}: {exc}")
        return []


def run_closed_loop(scenario: Scenario, controller: Controller,
                    settings: HarnessSettings | None = None) -> ClosedLoopResult:
    """Run ``controller`` on ``scenario`` from its settled initial state.

    Each period T: measure, call ``controller.step``, hold its command (ZOH) through the
    engine's delay and lag while the plant advances T/h RK4 sub-steps (module docstring).

    Parameters
    ----------
    scenario : Scenario
        The truck, gear, initial state and request.
    controller : Controller
        Reset here with the run's :class:`ControllerContext`.
    settings : HarnessSettings, optional
        Period, fallback and simulation settings.

    Returns
    -------
    ClosedLoopResult
        The trace (with ``driver_request`` added), the fallbacks and their reasons, the
        controller's modes and solve times.

    Examples
    --------
    >>> from torqueshape.controllers.baselines import PassThrough
    >>> from torqueshape.experiments.scenario import scenario_by_name
    >>> res = run_closed_loop(scenario_by_name("tip-in-traversal-500"), PassThrough())
    >>> closures = res.trace.closures()
    >>> res.fallbacks, closures[0].element, closures[-1].element
    (0, 'transmission', 'final_drive')
    """
    settings = settings or HarnessSettings()
    params = scenario.params()
    sim = Simulator(params, scenario.gear, settings.simulation)
    op = initial_point(scenario, params)
    request = scenario.request()
    tcc = float(scenario.tcc_capacity()(0.0))
    req0 = float(request(0.0))
    session = sim.session(op.x, initial_request=req0, tcc_capacity=tcc,
                          grade_percent=scenario.grade_percent, wind_speed=scenario.wind_speed)
    chosen = scenario.sensors or settings.sensors  # the scenario's [sensors] first
    controller.reset(controller_context(scenario, controller, settings.period, chosen, req0,
                                        sim.model.state_names))
    n_periods = round(scenario.duration / settings.period)
    sensors = None
    reference = getattr(controller, "reference_row", False)
    if not reference and (chosen.kind != "ideal" or chosen.faults != SensorFaults()):
        sensors = SensorSuite(chosen, 0.0, {
            k: float(v) for k, v in true_signals(sim, session.x).items()})
    last = req0
    fallbacks, reasons, modes = 0, [], []
    driver = np.empty(n_periods)
    for k in range(n_periods):
        t = k * settings.period
        r = float(request(t))
        meas = measure(sim, session.x, controller.uses_oracle, sensors, t)
        cmd, reason = _step(controller, t, meas, r,
                            settings.time_budget if settings.realtime else None)
        if reason is not None:
            fallbacks += 1
            reasons.append(f"t = {t:.3f} s: {reason}")
            cmd = rate_limit(last, r, settings.fallback_rate, settings.period)
        cmd = float(cmd)
        _tell_applied(controller, cmd, reason is None, t, reasons)
        modes.append("fallback" if reason else getattr(controller, "mode", ""))
        driver[k] = r
        session.advance(cmd, settings.substeps)
        if sensors is not None:
            ts, X = session.last_steps()
            sensors.advance(ts, true_signals(sim, X))
        last = cmd
    own = list(controller.own_fallbacks())
    fallbacks += len(own)
    reasons += own
    trace = session.trace()
    # the driver's request on the trace grid (held over each period); the command is the
    # trace's torque_request, the request that went to the engine
    idx = np.clip(np.floor(trace.time / settings.period + 1e-9).astype(int), 0, n_periods - 1)
    trace.signals["driver_request"] = driver[idx]
    trace.units["driver_request"] = "N·m"
    trace.info |= {"scenario": scenario.name, "controller": controller.name,
                   "period_s": settings.period}
    trace.info["sensors"] = "ideal" if reference else chosen.kind
    return ClosedLoopResult(scenario, controller.name, controller.describe(),
                            controller.uses_oracle, trace, fallbacks, reasons,
                            list(controller.solve_times_ms()), modes, reference,
                            getattr(controller, "estimator_name", "—"),
                            list(_sensor_faults(controller, reasons)))

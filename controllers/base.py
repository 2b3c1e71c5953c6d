"""The one small interface every torque controller implements.

A controller runs at a fixed period T. Each period the harness calls
``step(t, measurement, driver_request) -> torque_command`` [N·m]; the command is held (ZOH)
and goes through the engine's delay and lag. ``reset(context)`` starts a run.

A controller sees only what a production vehicle measures (:class:`Measurement`: engine,
transmission input/output and wheel speeds, a delivered-torque estimate) unless it declares
``uses_oracle = True``, in which case ``measurement.state`` carries the plant's full true
state (for development); reports say which each controller used.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from torqueshape.core.settings import positive
from torqueshape.estimation.base import Estimate, EstimatorContext, Measurement
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.sensors import SensorSettings

__all__ = [
    "Controller",
    "ControllerContext",
    "FaultGuard",
    "Measurement",
    "SlipGuard",
    "converter_slip",
    "fault_rate_setting",
    "rate_limit",
    "slip_limit_setting",
]


@dataclass(frozen=True)
class ControllerContext:
    """What a controller may know about the run: the gear, its period, its own nominal
    model's parameters (never the truck's: ``Scenario.controller_params``)."""

    gear: int | str
    sample_time: float  # s
    params: DrivelineParams
    initial_request: float = 0.0  # N·m, the request held before the run
    state_names: tuple[str, ...] = ()
    #: the sensors as the controller was designed for (kind, layout, noise; no truck's errors)
    sensors: SensorSettings = field(default_factory=SensorSettings.ideal)

    @property
    def total_ratio(self) -> float:
        return self.params.total_ratio(self.gear)

    def estimator_context(self) -> EstimatorContext:
        """What the controller's estimator is reset with: the same model, gear, period,
        held command and sensors."""
        return EstimatorContext(self.params, self.gear, self.sample_time, self.initial_request,
                                self.sensors, self.state_names)


class Controller(ABC):
    """Base class: subclasses set ``name`` and implement ``step``."""

    name: str = "controller"
    uses_oracle: bool = False
    #: a reference row: the harness gives it exact signals and the truck's own parameters
    reference_row: bool = False
    #: how it knows the driveline's state, for the reports
    estimator_name: str = "—"
    #: a short label of the controller's internal mode this period (logged in the trace)
    mode: str = ""

    def reset(self, context: ControllerContext) -> None:
        self.context = context
        self.mode = ""
        self._issued = self._confirmed = 0  # commands put in a delay line, and confirmed

    @abstractmethod
    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        """The engine torque command [N·m] for the coming period."""

    def applied(self, command: float, own: bool) -> None:
        """The command the harness sent this period: the controller's own (``own``), or the
        safe fallback's after its step failed or was refused. A controller that keeps a delay
        line of its commands makes it hold what was applied (:meth:`_hold_applied`)."""
        return

    def _hold_applied(self, line, command: float, own: bool) -> None:
        """For a controller that keeps ``line``, a deque of its commands, and counts each one
        it appends in ``_issued``: after a refused or failed step the fallback's command
        replaces this period's own (or is added where the step stopped short of recording
        one), and becomes ``_last``."""
        if not own:
            if self._issued > self._confirmed:
                line[-1] = command
            else:
                line.append(command)
            self._last = command
        self._issued = self._confirmed = max(self._issued, self._confirmed + 1)

    def solve_times_ms(self) -> list[float]:
        """Per-step solve times, for optimizing controllers (empty otherwise)."""
        return []

    def sensor_faults(self) -> list[str]:
        """Sensor faults found since the last reset ("t = … s: what"); each made the
        controller degrade to its safe shaping."""
        return []

    def own_fallbacks(self) -> list[str]:
        """Safe-mode hand-overs the controller made itself ("t = … s: why"), since the last
        reset; the harness counts them with its own fallbacks."""
        return []

    def describe(self) -> str:
        return self.name


def rate_limit(previous: float, target: float, rate: float, period: float) -> float:
    """Move from ``previous`` towards ``target`` by at most rate·period [N·m]."""
    step = rate * period
    return previous + min(max(target - previous, -step), step)


def converter_slip(measurement: Measurement) -> float:
    """The torque converter's slip, engine minus turbine speed [rad/s]: both are measured."""
    return measurement.engine_speed - measurement.transmission_input_speed


def slip_limit_setting():
    """The ``slip_limit`` field of a feedback controller's settings (:class:`SlipGuard`)."""
    return positive(
        10.0, "converter slip (engine − turbine speed) past which the lock-up clutch counts as "
              "slipping and the request is passed through [rad/s]; above a controlled "
              "micro-slip of 20–50 rpm")


class SlipGuard:
    """Whether the lock-up clutch slips more than ``limit`` [rad/s] of converter slip.

    The feedback controllers model a locked lock-up clutch. Across a slipping clutch they read
    the acceleration the clutch does not pass as a disturbance, and they would command torque
    far above the request to make it up. While it slips they hand the request through
    instead. Each slipping episode is one hand-over, recorded in ``events`` as
    "t = … s: why"; the harness counts those as fallbacks.
    """

    def __init__(self, limit: float) -> None:
        self.limit = limit
        self.active = False
        self.events: list[str] = []

    def slipping(self, t: float, measurement: Measurement) -> bool:
        slip = converter_slip(measurement)
        now = abs(slip) > self.limit
        if now and not self.active:
            self.events.append(f"t = {t:.3f} s: lock-up clutch slipping ({slip:.1f} rad/s): "
                               "request passed through")
        self.active = now
        return now


def fault_rate_setting():
    """The ``fault_rate`` field of a feedback controller's settings (:class:`FaultGuard`)."""
    return positive(
        400.0, "while a sensor is faulty: the request at this rate, slow enough to cross the "
               "lash gently without knowing where it is [N·m/s]")


class FaultGuard:
    """Whether the estimator reports a faulty sensor. While it does, a feedback controller
    hands over to its safe shaping (the request at its ``fault_rate``). Each faulty episode is
    one hand-over, recorded in ``events`` as "t = … s: why"; the harness counts those as
    fallbacks."""

    def __init__(self) -> None:
        self.active = False
        self.events: list[str] = []

    def degraded(self, t: float, estimate: Estimate | None) -> bool:
        if estimate is None or estimate.healthy:
            self.active = False
            return False
        if not self.active:
            why = estimate.faults[-1] if estimate.faults else "unknown"
            self.events.append(f"t = {t:.3f} s: sensor fault ({why}): safe shaping")
            self.active = True
        return True

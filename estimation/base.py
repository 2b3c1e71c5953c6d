"""What a controller knows: a measurement from the sensors, and an estimator's state from it.

An :class:`Estimator` is reset with the controller's own model (:class:`EstimatorContext`) and
updated once per period with the period's :class:`Measurement` and the command actually
applied in the period before (the controller's own, or the harness's fallback). It returns an
:class:`Estimate`: the reduced state (ω₁, ω₂, φ, T) in the engine-side frame, its covariance,
the half gap it believes, and the sensor faults it has found.

:class:`StateFeedback` is the oracle: it maps the plant's full true state onto the reduced
state (:func:`reduced_state`). It is for reference rows only.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.sensors import SensorSettings

__all__ = [
    "Estimate",
    "Estimator",
    "EstimatorContext",
    "Measurement",
    "StateFeedback",
    "reduced_state",
]


@dataclass(frozen=True)
class Measurement:
    """Production sensors (SI: rad/s, N·m), plus the true state for oracle controllers."""

    engine_speed: float
    transmission_input_speed: float
    transmission_output_speed: float
    wheel_speed_left: float
    wheel_speed_right: float
    delivered_torque_estimate: float
    state: np.ndarray | None = field(default=None, repr=False)

    @property
    def wheel_speed(self) -> float:
        return 0.5 * (self.wheel_speed_left + self.wheel_speed_right)


@dataclass(frozen=True)
class EstimatorContext:
    """The controller's own model and what it knows of its sensors."""

    params: DrivelineParams
    gear: int | str
    sample_time: float  # s
    initial_request: float = 0.0  # N·m, the command held before the run
    sensors: SensorSettings = field(default_factory=SensorSettings.production)
    state_names: tuple[str, ...] = ()  # the plant's, for the oracle only


@dataclass(frozen=True)
class Estimate:
    """x = (ω₁ [rad/s], ω₂ [rad/s], φ [rad], T [N·m]) engine-side, its 4×4 covariance, and:
    ``signal_offset`` (what the torque signal reads above the model's T) [N·m], the half gap
    believed [rad], the filter's mode, and the fault events so far."""

    x: np.ndarray
    P: np.ndarray
    signal_offset: float = 0.0
    half_gap: float = float("nan")
    mode: str = ""
    faults: tuple[str, ...] = ()
    healthy: bool = True

    @property
    def lash_angle(self) -> float:
        return float(self.x[2])


class Estimator(ABC):
    """reset(context), then update(measurement, applied) → Estimate, once per period."""

    name: str = "estimator"
    uses_oracle: bool = False

    @abstractmethod
    def reset(self, context: EstimatorContext) -> None: ...

    @abstractmethod
    def update(self, t: float, measurement: Measurement, applied: float) -> Estimate:
        """The estimate at this sample, ``applied`` the command [N·m] of the last period."""

    def assume_closed(self, t: float, direction: float) -> Estimate | None:
        """Told by the controller that the driveline has stalled short of the flank it believes
        ahead in ``direction`` (±1), take that flank as closed: the new estimate, or None when
        nothing changed (an estimator that knows where the lash is ignores it)."""
        return None


def reduced_state(model_names: tuple[str, ...], x: np.ndarray, params, gear) -> np.ndarray:
    """Full plant state → reduced (ω₁, ω₂, φ, T), engine-side frame.

    φ is the lumped lash angle, every relative angle in series reflected to the engine side
    (damper, transmission lash, propshaft, final-drive lash, half-shafts, tires). Its sub-gap
    follows the lashes, so the model's mode is the plant's: while the transmission rests on its
    positive flank φ is not below the sub-gap flank φ_f, while only the final drive rests on
    its negative flank not above it (the shafts' twist alone would move φ across φ_f and back).
    """
    s = {n: x[i] for i, n in enumerate(model_names)}
    i_t = params.gear_ratio(gear)
    n = i_t * params.final_drive.ratio
    r = params.tire.rolling_radius
    w1 = s["engine_speed"]
    w2 = n * s["vehicle_speed"] / r
    tx, fd = s["transmission_rel_angle"], s["final_drive_rel_angle"]
    phi = (s["damper_deflection"] + tx + i_t * s["propshaft_twist"] + n * fd
           + n * 0.5 * (s["driveshaft_twist_left"] + s["driveshaft_twist_right"]
                        + s["tire_twist_left"] + s["tire_twist_right"]))
    b_tx = params.si.transmission_half_gap
    b_fd = params.si.final_drive_half_gap
    flank = b_tx - n * b_fd  # −α + 2·b_tx
    if tx >= b_tx:
        phi = max(phi, flank)
    elif fd <= -b_fd:
        phi = min(phi, flank)
    return np.array([w1, w2, phi, s["delivered_torque"]])


class StateFeedback(Estimator):
    """The oracle: the plant's true state, mapped by :func:`reduced_state` (reference rows)."""

    name = "state feedback (oracle)"
    uses_oracle = True

    def reset(self, context: EstimatorContext) -> None:
        self.context = context
        self.half_gap = context.params.si.transmission_half_gap + (
            context.params.si.final_drive_half_gap * context.params.total_ratio(context.gear))

    def update(self, t: float, measurement: Measurement, applied: float) -> Estimate:
        if measurement.state is None:
            raise ValueError("StateFeedback needs the plant's state (an oracle controller)")
        c = self.context
        x = reduced_state(c.state_names, measurement.state, c.params, c.gear)
        return Estimate(x, np.zeros((4, 4)), 0.0, self.half_gap, "oracle")

"""Linearization of the full plant at an operating point, by CasADi's exact Jacobians.

``ẋ = f(x, u, p)``, ``y = h(x, u, p)`` around (x₀, u₀): ``δẋ = A δx + B δu``, ``δy = C δx + D δu``
with A = ∂f/∂x etc. evaluated by algorithmic differentiation (no finite differences).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import casadi as ca
import control
import numpy as np

from torqueshape.core.units import rad_s_to_rpm
from torqueshape.plant.model import DrivelineModel, model_for
from torqueshape.plant.parameters import DrivelineParams, validate_gear
from torqueshape.plant.steady_state import Contact, OperatingPoint, solve_operating_point

__all__ = [
    "LinearModel",
    "OperatingPointInfo",
    "linearize_at",
    "linearize_plant",
    "shuffle_frequency_hz",
]


@dataclass(frozen=True)
class OperatingPointInfo:
    """Where a linear model was taken: enough to rebuild it."""

    gear: int | str
    engine_speed: float  # rad/s
    delivered_torque: float  # N·m
    contact: str
    tcc_capacity: float  # N·m
    acceleration: float  # m/s², the quasi-steady common acceleration

    def as_dict(self) -> dict:
        return {"gear": self.gear, "engine_speed_rad_s": self.engine_speed,
                "engine_speed_rpm": rad_s_to_rpm(self.engine_speed),
                "delivered_torque_nm": self.delivered_torque, "contact": self.contact,
                "tcc_capacity_nm": self.tcc_capacity, "acceleration_m_s2": self.acceleration}


@dataclass(frozen=True)
class LinearModel:
    """A continuous-time state-space model with names, units and its operating point."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    units: dict[str, str] = field(default_factory=dict)
    operating_point: OperatingPointInfo | None = None
    x0: np.ndarray | None = None
    u0: np.ndarray | None = None
    y0: np.ndarray | None = None

    def to_statespace(self) -> control.StateSpace:
        """python-control ``StateSpace`` with the signal names attached."""
        return control.ss(self.A, self.B, self.C, self.D, states=list(self.state_names),
                          inputs=list(self.input_names), outputs=list(self.output_names))

    @classmethod
    def from_statespace(cls, sys: control.StateSpace, **kw) -> LinearModel:
        """Back from python-control, keeping its signal names (and any extras given)."""
        if sys.dt not in (0, None):
            raise ValueError(f"a continuous-time system is expected, got dt = {sys.dt}")
        return cls(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D),
                   tuple(sys.state_labels), tuple(sys.input_labels), tuple(sys.output_labels),
                   **kw)

    def select(self, inputs: list[str] | None = None, outputs: list[str] | None = None):
        """The sub-model from some inputs to some outputs (by name)."""
        ii = [self.input_names.index(n) for n in (inputs or self.input_names)]
        oo = [self.output_names.index(n) for n in (outputs or self.output_names)]
        return LinearModel(self.A, self.B[:, ii], self.C[oo], self.D[np.ix_(oo, ii)],
                           self.state_names, tuple(self.input_names[i] for i in ii),
                           tuple(self.output_names[i] for i in oo), self.units,
                           self.operating_point, self.x0,
                           None if self.u0 is None else self.u0[ii],
                           None if self.y0 is None else self.y0[oo])

    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)


@functools.cache
def _jacobians(model: DrivelineModel) -> ca.Function:
    x, u, p = model.f.sx_in()
    xdot, y = model.f(x, u, p), model.h(x, u, p)
    return ca.Function("ABCD", [x, u, p], [ca.jacobian(xdot, x), ca.jacobian(xdot, u),
                                           ca.jacobian(y, x), ca.jacobian(y, u), y])


def linearize_at(params: DrivelineParams, gear: int | str, op: OperatingPoint,
                 info: OperatingPointInfo) -> LinearModel:
    model = model_for(params)
    p = model.parameters(params, gear)
    A, B, C, D, y = (np.array(v) for v in _jacobians(model)(op.x, op.u, p))
    units = dict(model.state_units) | dict(model.input_units) | dict(model.output_units)
    return LinearModel(A, B, C, D, model.state_names, model.input_names, model.output_names,
                       units, info, op.x.copy(), op.u.copy(), y.ravel())


def linearize_plant(
    params: DrivelineParams,
    gear: int | str,
    engine_speed: float,
    delivered_torque: float | None = None,
    *,
    contact: Contact = "positive",
    tcc_capacity: float = 700.0,
) -> LinearModel:
    """The full plant linearized at its quasi-steady point (cruise if no torque is given).

    Raises ``OperatingPointError`` (a point that does not exist) or ``ParameterError``.
    """
    gear = validate_gear(gear)
    op = solve_operating_point(params, gear, engine_speed, delivered_torque, contact=contact,
                               tcc_capacity=tcc_capacity)
    info = OperatingPointInfo(gear, float(engine_speed), op.delivered_torque, contact,
                              float(tcc_capacity), op.acceleration)
    return linearize_at(params, gear, op, info)


def shuffle_frequency_hz(A: np.ndarray) -> float:
    """Lowest oscillatory mode of A [Hz] (abs(λ)/2π of the smallest complex pair)."""
    eig = [e for e in np.linalg.eigvals(A) if e.imag > 1e-6]
    if not eig:
        raise ValueError("no oscillatory mode")
    return float(min(abs(e) for e in eig) / (2 * np.pi))

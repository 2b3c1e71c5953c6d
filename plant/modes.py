"""Oscillation modes of the plant linearized (exact CasADi Jacobian) at a pre-loaded point.

The *shuffle* mode is the lowest-frequency oscillatory mode with both backlashes in contact
and the TCC locked: the whole driveline twisting between the engine side and the vehicle.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from torqueshape.plant.model import DrivelineModel, model_for
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.steady_state import Contact, solve_operating_point

__all__ = [
    "Mode",
    "linearize",
    "modes",
    "shuffle_mode",
    "transmission_open_ring",
]


@dataclass(frozen=True)
class Mode:
    frequency_hz: float  # damped natural frequency |λ|/(2π)
    damping_ratio: float  # −Re λ / |λ|


@functools.cache
def _jacobians(model: DrivelineModel) -> ca.Function:
    x, u, p = model.f.sx_in()
    xdot = model.f(x, u, p)
    return ca.Function("AB", [x, u, p], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])


def linearize(model: DrivelineModel, x: np.ndarray, u: np.ndarray, p: np.ndarray):
    """(A, B) = (∂f/∂x, ∂f/∂u) at (x, u, p), exact (algorithmic differentiation)."""
    A, B = _jacobians(model)(x, u, p)
    return np.array(A), np.array(B)


def modes(
    params: DrivelineParams,
    gear: int | str,
    engine_speed: float,
    *,
    contact: Contact = "positive",
    delivered_torque: float | None = None,
    tcc_capacity: float = 700.0,
) -> list[Mode]:
    """Oscillatory modes (one per complex pair), lowest frequency first, at the quasi-steady point
    (cruise when ``delivered_torque`` is None). ``engine_speed`` in rad/s."""
    op = solve_operating_point(params, gear, engine_speed, delivered_torque, contact=contact,
                               tcc_capacity=tcc_capacity)
    model = model_for(params)
    A, _ = linearize(model, op.x, op.u, model.parameters(params, gear))
    return _oscillatory(A)


def _oscillatory(A: np.ndarray) -> list[Mode]:
    """One Mode per complex pair of eigenvalues of A, lowest |λ| first."""
    pairs = sorted((e for e in np.linalg.eigvals(A) if e.imag > 1e-6), key=abs)
    return [Mode(float(abs(e) / (2 * np.pi)), float(-e.real / abs(e))) for e in pairs]


def shuffle_mode(params: DrivelineParams, gear: int | str, engine_speed: float, **kw) -> Mode:
    """The first (shuffle) mode, contacts closed on the ``contact`` side, TCC locked."""
    return modes(params, gear, engine_speed, **kw)[0]


def transmission_open_ring(params: DrivelineParams, gear: int | str, engine_speed: float, *,
                           delivered_torque: float = -10.0, crossing_speed: float = 1.0) -> Mode:
    """The output side's free ring while the transmission's lash is open: the gear set,
    propshaft and differential against the wheels, the final drive loaded on its negative
    flank (a tip-in). ``engine_speed`` in rad/s.

    The plant is linearized in the middle of the transmission's gap with the input side
    crossing it at ``crossing_speed`` [rad/s]: at zero relative speed the dead zone's min/max
    ties let the derivative take the damping branch of the lash law, a coupling a crossing does
    not see (3rd gear: ζ = 0.18 against the 0.07 a closed-loop crossing rings at)."""
    op = solve_operating_point(params, gear, engine_speed, delivered_torque, contact="negative")
    model = model_for(params)
    x = op.x.copy()
    x[model.state_index("transmission_rel_angle")] = 0.0
    x[model.state_index("engine_speed")] += crossing_speed
    x[model.state_index("turbine_speed")] += crossing_speed
    A, _ = linearize(model, x, op.u, model.parameters(params, gear))
    return _oscillatory(A)[0]

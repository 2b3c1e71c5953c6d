"""Oscillation modes of the plant linearized (exact CasADi Jacobian) at a pre-loaded point.

The *shuffle* mode is the lowest-frequency oscillatory mode with both backlashes in contact
and the TCC locked: the whole driveline twisting between the engine side and the vehicle.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from plant.model import DrivelineModel, model_for
from plant.parameters import DrivelineParams
from plant.steady_state import Contact, solve_operating_point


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
    eig = np.linalg.eigvals(A)
    pairs = sorted((e for e in eig if e.imag > 1e-6), key=abs)
    return [Mode(abs(e) / (2 * np.pi), -e.real / abs(e)) for e in pairs]


def shuffle_mode(params: DrivelineParams, gear: int | str, engine_speed: float, **kw) -> Mode:
    """The first (shuffle) mode, contacts closed on the ``contact`` side, TCC locked."""
    return modes(params, gear, engine_speed, **kw)[0]

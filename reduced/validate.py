"""Validation of the reduced model against the full plant, and its simulation.

- Shuffle frequency: the reduced positive-contact mode against the full linearization, at every
  gear (both at the cruise point of 2090 rpm).
- Tip-in through both backlashes (seed 3.1.2.2 input): the reduced nonlinear model against the
  nonlinear full plant, by the normalized-RMS fit 100·(1 − ‖y − ŷ‖/‖y − mean(y)‖) on engine
  speed and vehicle acceleration, and the instant the gap closes (full plant: the final drive's
  first positive closure; reduced: the lash's).
- Bode: engine speed and vehicle acceleration per N·m of demand, full vs. reduced vs. a
  balanced truncation of the full linearization.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import control
import numpy as np

from torqueshape.core.units import REFERENCE_ENGINE_SPEED
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.simulate import PiecewiseLinear, Simulator
from torqueshape.plant.steady_state import solve_operating_point
from torqueshape.reduced.balanced import balanced_truncation
from torqueshape.reduced.linearize import linearize_plant, shuffle_frequency_hz
from torqueshape.reduced.two_inertia import TwoInertiaModel, build_reduced

__all__ = [
    "TIP_IN_POINTS",
    "TipInComparison",
    "ValidationReport",
    "bode_data",
    "frequency_table",
    "nrmse_fit",
    "simulate_reduced",
    "tip_in_comparison",
]

def simulate_reduced(model: TwoInertiaModel, x0: np.ndarray, t: np.ndarray,
                     demand: np.ndarray, tol: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
    """CVODES on the nonlinear reduced model; ``demand[k]`` is held over [t_k, t_{k+1}).
    Returns (X, Y), states and outputs at every t."""
    x = ca.MX.sym("x", 4)
    u = ca.MX.sym("u")
    grid = list(np.asarray(t[1:]) - t[0])
    integ = ca.integrator("reduced_sim", "cvodes", {"x": x, "u": u, "ode": model.f(x, u)}, 0.0,
                          grid, {"abstol": tol, "reltol": tol, "max_num_steps": 200000})
    X = np.array(integ(x0=x0, u=np.asarray(demand[:-1])[None, :])["xf"])
    X = np.hstack([np.asarray(x0, float)[:, None], X])
    Y = np.array(model.h.map(X.shape[1])(X, np.asarray(demand)[None, :]))
    return X, Y


def nrmse_fit(y: np.ndarray, y_hat: np.ndarray) -> float:
    """100·(1 − ‖y − ŷ‖ / ‖y − mean(y)‖) [%]; 100 is a perfect fit."""
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / np.linalg.norm(y - np.mean(y))))


@dataclass
class TipInComparison:
    time: np.ndarray
    full: dict[str, np.ndarray]
    reduced: dict[str, np.ndarray]
    fit_engine_speed: float
    fit_vehicle_acceleration: float
    closure_full: float | None
    closure_reduced: float | None

    @property
    def closure_error(self) -> float:
        if self.closure_full is None or self.closure_reduced is None:
            return math.inf
        return abs(self.closure_reduced - self.closure_full)


# Seed 3.1.2.2 input (shifted to start at 1 s): -30 → 220 N·m at 500 N·m/s, negative contact.
TIP_IN_POINTS = [[0.0, -30.0], [1.0, -30.0], [1.5, 220.0], [3.0, 220.0]]


def tip_in_comparison(params: DrivelineParams, gear=5,
                      engine_speed: float = REFERENCE_ENGINE_SPEED) -> TipInComparison:
    """Full plant vs reduced model on the seed's tip-in through both backlashes."""
    request = PiecewiseLinear(TIP_IN_POINTS)
    delivered0 = max(TIP_IN_POINTS[0][1], params.engine.motoring_torque)
    op = solve_operating_point(params, gear, engine_speed, delivered0, contact="negative")
    full_trace = Simulator(params, gear).run(op.x, TIP_IN_POINTS[-1][0], request)
    return _tip_in(params, full_trace, request, engine_speed, delivered0, "negative", gear)


def _tip_in(params: DrivelineParams, full_trace, request, scenario_speed, delivered0, contact,
            gear) -> TipInComparison:
    model = build_reduced(params, gear, scenario_speed)
    L = model.lumped
    t = full_trace.time
    dt = t[1] - t[0]
    demand = np.clip(request(t + 0.5 * dt - L.delay), L.motoring_torque, L.max_torque)
    x0 = model.steady_state(scenario_speed, delivered0, contact)
    X, Y = simulate_reduced(model, x0, t, demand)
    names = model.output_names
    red = {n: Y[i] for i, n in enumerate(names)}
    full = {"engine_speed": full_trace["engine_speed"],
            "vehicle_acceleration": full_trace["vehicle_acceleration"]}
    fd = full_trace.closures("final_drive")
    lash, a = X[2], L.half_gap
    k = np.flatnonzero((lash[:-1] <= a) & (lash[1:] > a))
    closure_red = None
    if k.size:
        j = k[0]
        closure_red = float(t[j] + (a - lash[j]) / (lash[j + 1] - lash[j]) * (t[j + 1] - t[j]))
    return TipInComparison(
        t, full, red, nrmse_fit(full["engine_speed"], red["engine_speed"]),
        nrmse_fit(full["vehicle_acceleration"], red["vehicle_acceleration"]),
        fd[0].time if fd else None, closure_red)


@dataclass
class ValidationReport:
    gear: int | str
    frequencies: list[tuple[int, float, float]] = field(default_factory=list)  # gear, full, red
    tip_in: TipInComparison | None = None
    bode: dict[str, tuple] = field(default_factory=dict)

    @property
    def worst_frequency_error(self) -> float:
        return max(abs(r / f - 1.0) for _, f, r in self.frequencies)


def frequency_table(params: DrivelineParams, speed: float = REFERENCE_ENGINE_SPEED):
    rows = []
    for g in range(1, 11):
        full = shuffle_frequency_hz(linearize_plant(params, g, speed).A)
        red = shuffle_frequency_hz(build_reduced(params, g, speed).modes["positive"].A)
        rows.append((g, full, red))
    return rows


def bode_data(params: DrivelineParams, gear, omega: np.ndarray, order: int = 6):
    """Frequency responses from demand to (engine speed, vehicle acceleration)."""
    full = linearize_plant(params, gear, REFERENCE_ENGINE_SPEED)
    outs = ["engine_speed", "vehicle_acceleration"]
    sys_full = full.select(["engine_torque_demand"], outs).to_statespace()
    bal = balanced_truncation(full, order, ["engine_torque_demand"], outs)
    red = build_reduced(params, gear)
    L = red.lumped
    m = red.modes["positive"]
    C = np.array([[1.0, 0, 0, 0],
                  (m.A[1] * L.rolling_radius / L.total_ratio)])
    sys_red = control.ss(m.A, m.B, C, np.zeros((2, 1)))
    out = {}
    for name, sys in (("full", sys_full), ("reduced", sys_red), ("balanced", bal)):
        resp = sys(1j * omega)  # (outputs, inputs, freq)
        out[name] = np.asarray(resp)[:, 0, :]
    return out

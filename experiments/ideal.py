"""The ideal lash-free truck: the reference every drivability metric is measured against.

The same truck with rigid shafts and no lash: the engine with its own delay τ_d, lag τ and torque
range, the torque converter's fluid path and the lock-up clutch (same capacity C(t)), and one
rigid inertia from the turbine to the road, on the same road load, grade and wind. It is fed the
driver's request, not a controller's command, so it is what no shaping can beat::

    T_m' = (sat(r(t − τ_d), T_motor, T_full(ω_e)) − T_m) / τ
    J_e ω_e' = T_m − T_p(ω_e, ω) − T_c
    J_d ω'   = T_c + T_t(ω_e, ω) − T_loss(ω) − c_p ω / i_t² − F_road(v) r / n,   v = r ω / n

with ω the turbine speed, n = i_t·i_fd and J_d every downstream inertia reflected to the
turbine (gear set, propshaft/i_t², differential and hubs/n², m_eff·r²/n²). The clutch is a
rigid friction contact (Karnopp): locked, ω_e = ω and it carries
T_c = (J_d T_m + J_e T_load) / (J_e + J_d) while abs(T_c) ≤ C (no fluid torque at zero slip);
slipping, T_c = C·sign(ω_e − ω), and it locks again where the slip changes sign (momentum
kept). The vehicle's acceleration is a = r ω' / n. Integrated by RK4 at ``step`` (the slowest
lag is the engine's τ, the converter's slip mode is slower still) and sampled on ``time``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from torqueshape.core.errors import OperatingPointError
from torqueshape.experiments.scenario import Scenario
from torqueshape.plant import components as cp
from torqueshape.plant.model import parameter_values
from torqueshape.plant.parameters import DrivelineParams

__all__ = ["IdealResponse", "IdealTruck", "ideal_response"]


@dataclass(frozen=True)
class IdealResponse:
    """The ideal truck's signals on ``time`` [s]: vehicle acceleration [m/s²], delivered
    torque [N·m], engine and turbine speed [rad/s]."""

    time: np.ndarray
    acceleration: np.ndarray
    delivered_torque: np.ndarray
    engine_speed: np.ndarray
    turbine_speed: np.ndarray


@dataclass(frozen=True)
class IdealTruck:
    """The rigid, lash-free truck's constants for one gear (module docstring), SI."""

    engine_inertia: float
    downstream_inertia: float  # J_d, reflected to the turbine [kg·m²]
    wheel_per_turbine: float  # r / n [m]: v = (r/n)·ω
    gear_ratio: float
    pump_coefficient: float
    stall_torque_ratio: float
    coupling_speed_ratio: float
    time_constant: float
    delay: float
    motoring_torque: float
    full_load_speed: tuple[float, ...]
    full_load_torque: tuple[float, ...]
    road: dict

    @classmethod
    def of(cls, params: DrivelineParams, gear: int | str) -> IdealTruck:
        P = parameter_values(params, gear)
        i_t, i_fd, r = P["gear_ratio"], P["final_drive_ratio"], P["rolling_radius"]
        n = i_t * i_fd
        m_eff = P["vehicle_mass"] + 2.0 * P["tire_tread_inertia"] / r**2
        j_d = (P["turbine_inertia"] + P["gearset_inertia"] + P["propshaft_inertia"] / i_t**2
               + (P["differential_inertia"] + 2.0 * P["hub_inertia"]) / n**2
               + m_eff * r**2 / n**2)
        road = {k: P[k] for k in ("vehicle_mass", "gravity", "rolling_resistance",
                                  "rolling_resistance_quadratic", "air_density", "frontal_area",
                                  "drag_coefficient", "transmission_drag_torque",
                                  "transmission_drag_damping", "pinion_bearing_damping")}
        return cls(P["engine_inertia"], j_d, r / n, i_t, P["pump_coefficient"],
                   P["stall_torque_ratio"], P["coupling_speed_ratio"],
                   P["engine_time_constant"], params.engine.delay, P["motoring_torque"],
                   tuple(params.si.full_load_speed), tuple(params.engine.full_load_torque), road)

    def load_torque(self, w: float, grade: float, wind: float) -> float:
        """Losses and road load at the turbine [N·m]: T_loss(ω) + c_p ω/i_t² + F_road r/n."""
        R = self.road
        f_road = cp.road_load_force(w * self.wheel_per_turbine, R["vehicle_mass"], R["gravity"],
                                    R["rolling_resistance"], R["rolling_resistance_quadratic"],
                                    R["air_density"], R["frontal_area"], R["drag_coefficient"],
                                    grade, wind)
        loss = (R["transmission_drag_torque"] * cp.smooth_sign(w, 1.0)
                + R["transmission_drag_damping"] * w)
        return float(loss + R["pinion_bearing_damping"] * w / self.gear_ratio**2
                     + f_road * self.wheel_per_turbine)

    def fluid(self, w_e: float, w: float) -> tuple[float, float]:
        t_p, t_t = cp.converter_torques(w_e, w, self.pump_coefficient, self.stall_torque_ratio,
                                        self.coupling_speed_ratio)
        return float(t_p), float(t_t)

    def locked_clutch_torque(self, w: float, t_m: float, load: float) -> float:
        """The clutch torque that keeps ω_e = ω (no fluid torque at zero slip) [N·m]."""
        je, jd = self.engine_inertia, self.downstream_inertia
        return (jd * t_m + je * load) / (je + jd)

    def torque_rate(self, t_m: float, demand: float, w_e: float) -> float:
        full = float(cp.full_load_torque(w_e, self.full_load_speed, self.full_load_torque))
        return float(cp.engine_torque_rate(t_m, demand, self.time_constant,
                                           self.motoring_torque, full))


def _slip_derivative(truck: IdealTruck, x: np.ndarray, demand: float, capacity: float,
                     sign: float, grade: float, wind: float) -> np.ndarray:
    w_e, w, t_m = x
    t_p, t_t = truck.fluid(w_e, w)
    t_c = capacity * sign
    load = truck.load_torque(w, grade, wind)
    return np.array([(t_m - t_p - t_c) / truck.engine_inertia,
                     (t_c + t_t - load) / truck.downstream_inertia,
                     truck.torque_rate(t_m, demand, w_e)])


def _locked_derivative(truck: IdealTruck, x: np.ndarray, demand: float, grade: float,
                       wind: float) -> np.ndarray:
    w, _, t_m = x
    load = truck.load_torque(w, grade, wind)
    dw = (t_m - load) / (truck.engine_inertia + truck.downstream_inertia)
    return np.array([dw, dw, truck.torque_rate(t_m, demand, w)])


def _rk4(f, x: np.ndarray, h: float) -> np.ndarray:
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _initial_turbine_speed(truck: IdealTruck, w_e: float, t_m: float, capacity: float,
                           grade: float, wind: float) -> float:
    """ω at t = 0: ω_e when the clutch holds; else the slip at which engine and turbine side
    accelerate together (quasi-steady, as the plant's own operating point)."""
    load = truck.load_torque(w_e, grade, wind)
    if abs(truck.locked_clutch_torque(w_e, t_m, load)) <= capacity:
        return w_e

    def mismatch(w: float) -> float:
        sign = 1.0 if w < w_e else -1.0
        d = _slip_derivative(truck, np.array([w_e, w, t_m]), t_m, capacity, sign, grade, wind)
        return d[0] - d[1]

    lo, hi = (0.2 * w_e, w_e - 1e-9) if t_m > 0 else (w_e + 1e-9, 3.0 * w_e)
    try:
        return brentq(mismatch, lo, hi, xtol=1e-10)
    except ValueError as exc:  # no common acceleration: the converter cannot hold this point
        raise OperatingPointError(
            f"the ideal truck has no settled slip at {w_e:.1f} rad/s with {t_m:.1f} N·m and "
            f"{capacity:.1f} N·m of clutch capacity") from exc


def ideal_response(scenario: Scenario, params: DrivelineParams | None = None,
                   time: np.ndarray | None = None, step: float = 1e-3) -> IdealResponse:
    """Simulate the ideal truck (module docstring) through ``scenario``'s request.

    Parameters
    ----------
    scenario : Scenario
        Its gear, initial engine speed, request, clutch capacity, grade and wind.
    params : DrivelineParams, optional
        The truck (default: the scenario's own).
    time : ndarray, optional
        Where to sample [s] (default: every millisecond of the scenario).
    step : float
        RK4 step [s].

    Examples
    --------
    >>> from torqueshape.experiments.scenario import scenario_by_name
    >>> ideal = ideal_response(scenario_by_name("tip-in-traversal-500"))
    >>> bool(ideal.acceleration[-1] > ideal.acceleration[0])
    True
    """
    params = scenario.params(params)
    truck = IdealTruck.of(params, scenario.gear)
    request, capacity_of = scenario.request(), scenario.tcc_capacity()
    grade, wind = scenario.grade_percent, scenario.wind_speed
    if time is None:
        time = np.arange(0.0, scenario.duration + 1e-9, 1e-3)
    w_e = scenario.engine_speed
    top = float(cp.full_load_torque(w_e, truck.full_load_speed, truck.full_load_torque))
    t_m = min(max(float(request(0.0)), truck.motoring_torque), top)
    w = _initial_turbine_speed(truck, w_e, t_m, float(capacity_of(0.0)), grade, wind)
    locked = w == w_e
    x = np.array([w_e, w, t_m])
    n_steps = math.ceil(time[-1] / step - 1e-9)
    grid = np.arange(n_steps + 1) * step
    states = np.empty((n_steps + 1, 3))
    accel = np.empty(n_steps + 1)
    for k, t in enumerate(grid):
        demand = float(request(t - truck.delay))
        capacity = float(capacity_of(t))
        load = truck.load_torque(x[1], grade, wind)
        if locked and abs(truck.locked_clutch_torque(x[1], x[2], load)) > capacity:
            locked = False
        if locked:
            f = functools.partial(_locked_derivative, truck, demand=demand, grade=grade,
                                  wind=wind)
        else:
            slip = x[0] - x[1]
            sign = math.copysign(1.0, slip) if slip != 0.0 else math.copysign(
                1.0, truck.locked_clutch_torque(x[1], x[2], load))
            f = functools.partial(_slip_derivative, truck, demand=demand, capacity=capacity,
                                  sign=sign, grade=grade, wind=wind)
        states[k] = x
        accel[k] = f(x)[1] * truck.wheel_per_turbine
        if k == n_steps:
            break
        new = _rk4(f, x, step)
        if not locked and (new[0] - new[1]) * (x[0] - x[1]) < 0:
            je, jd = truck.engine_inertia, truck.downstream_inertia
            common = (je * new[0] + jd * new[1]) / (je + jd)
            new[0] = new[1] = common
            locked = abs(truck.locked_clutch_torque(common, new[2], truck.load_torque(
                common, grade, wind))) <= float(capacity_of(t + step))
        x = new
    sample = lambda y: np.interp(time, grid, y)  # noqa: E731
    return IdealResponse(np.asarray(time, float), sample(accel), sample(states[:, 2]),
                         sample(states[:, 0]), sample(states[:, 1]))

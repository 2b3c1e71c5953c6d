"""Assembly of the full-order plant: ``ẋ = f(x, u, p)`` and ``y = h(x, u, p)`` as CasADi Functions.

Topology (rear-wheel drive, fixed gear, locked differential), speeds in rad/s::

    engine+impeller ─┬─ lock-up clutch ── damper ─┬─ turbine ─[transmission backlash]─ gear set
                     └────── fluid path ──────────┘   (at the input side, ±5°)   │ i_t
    vehicle ═ tires(L,R) ─ hubs(L,R) ─ half-shafts(L,R) ─ diff ─[final-drive backlash]─┐ │
                                          (at the output, ±2°)   i_fd ─ pinion ─ propshaft

Elastic elements carry their twist (relative angle) as a state, inertias their speed, so there
is no drifting absolute angle. The transport delay of the engine is not an ODE: the input
``engine_torque_demand`` is the request *after* the delay; :mod:`torqueshape.plant.simulate`
applies the
delay, :mod:`reduced` augments it as states.

States, inputs and outputs are looked up by name (``model.state_index("engine_speed")``).
The model is built once per full-load-curve length and cached; ``p`` is a numeric vector made
by :meth:`DrivelineModel.parameters` from a :class:`DrivelineParams` and a gear, so the same
compiled Function serves every gear, parameter set and robustness sweep.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import casadi as ca
import numpy as np

from torqueshape.plant import components as cp
from torqueshape.plant.parameters import DrivelineParams, validate_gear

__all__ = [
    "INPUTS",
    "OUTPUTS",
    "STATES",
    "DrivelineModel",
    "build_model",
    "model_for",
    "parameter_values",
]

# (name, SI unit) in state-vector order.
STATES: tuple[tuple[str, str], ...] = (
    ("engine_speed", "rad/s"),
    ("delivered_torque", "N·m"),
    ("damper_deflection", "rad"),
    ("damper_hysteresis_torque", "N·m"),
    ("turbine_speed", "rad/s"),
    ("transmission_rel_angle", "rad"),
    ("gearset_speed", "rad/s"),
    ("propshaft_twist", "rad"),
    ("pinion_speed", "rad/s"),
    ("final_drive_rel_angle", "rad"),
    ("differential_speed", "rad/s"),
    ("driveshaft_twist_left", "rad"),
    ("driveshaft_twist_right", "rad"),
    ("hub_speed_left", "rad/s"),
    ("hub_speed_right", "rad/s"),
    ("tire_twist_left", "rad"),
    ("tire_twist_right", "rad"),
    ("vehicle_speed", "m/s"),
)

INPUTS: tuple[tuple[str, str], ...] = (
    ("engine_torque_demand", "N·m"),  # after the transport delay
    ("tcc_capacity", "N·m"),
    ("grade_percent", "%"),
    ("wind_speed", "m/s"),  # head wind positive
)

OUTPUTS: tuple[tuple[str, str], ...] = (
    ("engine_speed", "rad/s"),
    ("turbine_speed", "rad/s"),
    ("transmission_output_speed", "rad/s"),
    ("wheel_speed", "rad/s"),
    ("wheel_speed_reflected", "rad/s"),  # mean hub speed × i_fd × i_t: at the transmission input
    ("vehicle_speed", "m/s"),
    ("vehicle_acceleration", "m/s²"),
    ("vehicle_jerk", "m/s³"),
    ("engine_torque_demand", "N·m"),
    ("delivered_torque", "N·m"),
    ("clutch_torque", "N·m"),
    ("pump_torque", "N·m"),
    ("tcc_slip_speed", "rad/s"),
    ("transmission_torque", "N·m"),
    ("propshaft_torque", "N·m"),
    ("final_drive_torque", "N·m"),
    ("driveshaft_torque", "N·m"),  # both half-shafts together
    ("tire_torque", "N·m"),  # both tires together
    ("transmission_backlash_position", "rad"),
    ("final_drive_backlash_position", "rad"),
    ("transmission_rel_angle", "rad"),
    ("final_drive_rel_angle", "rad"),
    ("transmission_rel_speed", "rad/s"),
    ("final_drive_rel_speed", "rad/s"),
    ("road_load_force", "N"),
)

# Numeric parameter vector layout (all SI), built from DrivelineParams + gear.
_SCALAR_PARAMS: tuple[str, ...] = (
    "engine_inertia",
    "engine_time_constant",
    "motoring_torque",
    "turbine_inertia",
    "pump_coefficient",
    "stall_torque_ratio",
    "coupling_speed_ratio",
    "damper_stiffness",
    "damper_damping",
    "damper_clearance",
    "damper_stop_stiffness",
    "hysteresis_torque",
    "hysteresis_stiffness",
    "gear_ratio",
    "gearset_inertia",
    "transmission_half_gap",
    "transmission_stiffness",
    "transmission_damping",
    "transmission_drag_torque",
    "transmission_drag_damping",
    "propshaft_inertia",
    "propshaft_stiffness",
    "propshaft_damping",
    "final_drive_ratio",
    "final_drive_half_gap",
    "final_drive_stiffness",
    "final_drive_damping",
    "differential_inertia",
    "pinion_bearing_damping",
    "driveshaft_stiffness_left",
    "driveshaft_stiffness_right",
    "driveshaft_damping",
    "hub_inertia",
    "tire_stiffness",
    "tire_damping",
    "tire_tread_inertia",
    "rolling_radius",
    "vehicle_mass",
    "rolling_resistance",
    "rolling_resistance_quadratic",
    "drag_coefficient",
    "frontal_area",
    "air_density",
    "gravity",
)


def parameter_values(params: DrivelineParams, gear: int | str) -> dict[str, float]:
    """The scalar plant parameters in SI for ``gear`` (unit-named fields from ``params.si``)."""
    e, tc, tr, ps = params.engine, params.torque_converter, params.transmission, params.propshaft
    fd, ds, ty, v = params.final_drive, params.driveshaft, params.tire, params.vehicle
    si = params.si
    i_t = params.gear_ratio(validate_gear(gear))
    return {
        "engine_inertia": e.inertia,
        "engine_time_constant": e.time_constant,
        "motoring_torque": e.motoring_torque,
        "turbine_inertia": tc.turbine_inertia,
        "pump_coefficient": (1.0 / si.stall_k_factor**2) if tc.fluid_coupling else 0.0,
        "stall_torque_ratio": tc.stall_torque_ratio,
        "coupling_speed_ratio": tc.coupling_speed_ratio,
        "damper_stiffness": tc.damper_stiffness,
        "damper_damping": tc.damper_damping,
        "damper_clearance": si.damper_clearance,
        "damper_stop_stiffness": tc.damper_stop_stiffness,
        "hysteresis_torque": tc.hysteresis_torque,
        "hysteresis_stiffness": tc.hysteresis_stiffness,
        "gear_ratio": i_t,
        "gearset_inertia": tr.input_inertia + tr.output_inertia / i_t**2,
        "transmission_half_gap": si.transmission_half_gap,
        "transmission_stiffness": tr.stiffness,
        "transmission_damping": tr.damping,
        "transmission_drag_torque": tr.drag_torque,
        "transmission_drag_damping": tr.drag_damping,
        "propshaft_inertia": ps.inertia,
        "propshaft_stiffness": ps.stiffness,
        "propshaft_damping": ps.damping,
        "final_drive_ratio": fd.ratio,
        "final_drive_half_gap": si.final_drive_half_gap,
        "final_drive_stiffness": fd.stiffness,
        "final_drive_damping": fd.damping,
        "differential_inertia": fd.output_inertia,
        "pinion_bearing_damping": fd.bearing_damping,
        "driveshaft_stiffness_left": ds.stiffness_left,
        "driveshaft_stiffness_right": ds.stiffness_right,
        "driveshaft_damping": ds.damping,
        "hub_inertia": ds.hub_inertia,
        "tire_stiffness": ty.stiffness,
        "tire_damping": ty.damping,
        "tire_tread_inertia": ty.tread_inertia,
        "rolling_radius": ty.rolling_radius,
        "vehicle_mass": v.mass,
        "rolling_resistance": v.rolling_resistance,
        "rolling_resistance_quadratic": v.rolling_resistance_quadratic,
        "drag_coefficient": v.drag_coefficient,
        "frontal_area": v.frontal_area,
        "air_density": v.air_density,
        "gravity": v.gravity,
    }


@dataclass(frozen=True)
class DrivelineModel:
    """The assembled plant: named CasADi Functions over (x, u, p).

    ``f(x, u, p) -> xdot``, ``h(x, u, p) -> y`` (the OUTPUTS, SI), ``energy(x, p) -> E`` (kinetic
    + elastic, J), all SX-based and cheap to call, differentiate, map or code-generate.
    """

    n_full_load: int
    f: ca.Function
    h: ca.Function
    energy: ca.Function
    parameter_names: tuple[str, ...]

    state_names: ClassVar[tuple[str, ...]] = tuple(n for n, _ in STATES)
    state_units: ClassVar[Mapping[str, str]] = MappingProxyType(dict(STATES))
    input_names: ClassVar[tuple[str, ...]] = tuple(n for n, _ in INPUTS)
    input_units: ClassVar[Mapping[str, str]] = MappingProxyType(dict(INPUTS))
    output_names: ClassVar[tuple[str, ...]] = tuple(n for n, _ in OUTPUTS)
    output_units: ClassVar[Mapping[str, str]] = MappingProxyType(dict(OUTPUTS))

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    def state_index(self, name: str) -> int:
        return _index(self.state_names, name, "state")

    def input_index(self, name: str) -> int:
        return _index(self.input_names, name, "input")

    def output_index(self, name: str) -> int:
        return _index(self.output_names, name, "output")

    def parameters(self, params: DrivelineParams, gear: int | str) -> np.ndarray:
        """Numeric ``p`` for this model from a parameter set and a gear."""
        e = params.engine
        if len(e.full_load_speed_rpm) != self.n_full_load:
            raise ValueError(
                f"model built for a {self.n_full_load}-point full-load curve, "
                f"got {len(e.full_load_speed_rpm)}: use build_model({len(e.full_load_speed_rpm)})"
            )
        vals = parameter_values(params, gear)
        curve = list(params.si.full_load_speed) + list(e.full_load_torque)
        return np.array([vals[n] for n in _SCALAR_PARAMS] + curve, dtype=float)

    def inputs(self, **values: float) -> np.ndarray:
        """An input vector by name; unnamed inputs are 0 (``tcc_capacity`` must be given)."""
        u = np.zeros(self.nu)
        for k, val in values.items():
            u[self.input_index(k)] = val
        return u


def _index(names: tuple[str, ...], name: str, kind: str) -> int:
    try:
        return names.index(name)
    except ValueError:
        raise KeyError(f"unknown {kind} {name!r}; known: {', '.join(names)}") from None


def model_for(params: DrivelineParams) -> DrivelineModel:
    """The cached model matching ``params``' full-load curve length."""
    return build_model(len(params.engine.full_load_speed_rpm))


@functools.cache
def build_model(n_full_load: int = 7) -> DrivelineModel:
    """Build the symbolic plant once (per full-load curve length)."""
    x = ca.SX.sym("x", len(STATES))
    u = ca.SX.sym("u", len(INPUTS))
    names = _SCALAR_PARAMS + tuple(f"full_load_speed_{i}" for i in range(n_full_load)) + tuple(
        f"full_load_torque_{i}" for i in range(n_full_load)
    )
    p = ca.SX.sym("p", len(names))
    P = {n: p[i] for i, n in enumerate(_SCALAR_PARAMS)}
    n0 = len(_SCALAR_PARAMS)
    fl_speed = p[n0 : n0 + n_full_load]
    fl_torque = p[n0 + n_full_load : n0 + 2 * n_full_load]
    X = {n: x[i] for i, (n, _) in enumerate(STATES)}
    U = {n: u[i] for i, (n, _) in enumerate(INPUTS)}

    xdot, out, energy = _equations(X, U, P, fl_speed, fl_torque)
    xdot_vec = ca.vertcat(*[xdot[n] for n, _ in STATES])
    accel = xdot["vehicle_speed"]
    # Jerk from the model: da/dt = ∂a/∂x · ẋ (grade and wind held over the instant).
    out["vehicle_jerk"] = ca.jtimes(accel, x, xdot_vec)
    y_vec = ca.vertcat(*[out[n] for n, _ in OUTPUTS])

    f = ca.Function("driveline_f", [x, u, p], [xdot_vec], ["x", "u", "p"], ["xdot"])
    h = ca.Function("driveline_h", [x, u, p], [y_vec], ["x", "u", "p"], ["y"])
    e = ca.Function("driveline_energy", [x, p], [energy], ["x", "p"], ["E"])
    return DrivelineModel(n_full_load=n_full_load, f=f, h=h, energy=e, parameter_names=names)


def _equations(X, U, P, fl_speed, fl_torque):
    """Newton's law per inertia and the twist kinematics per element (seed eqs. 1-22)."""
    i_t, i_fd, r = P["gear_ratio"], P["final_drive_ratio"], P["rolling_radius"]
    w_e, w_t, w_g = X["engine_speed"], X["turbine_speed"], X["gearset_speed"]
    w_p, w_d = X["pinion_speed"], X["differential_speed"]
    w_hl, w_hr, v = X["hub_speed_left"], X["hub_speed_right"], X["vehicle_speed"]
    w_road = v / r  # tread speed, no slip
    w_out = w_g / i_t

    # Engine (eqs. 1-2): lag on the delayed demand, bounded by motoring and full load.
    t_m = X["delivered_torque"]
    t_full = cp.full_load_torque(w_e, fl_speed, fl_torque)
    dt_m = cp.engine_torque_rate(
        t_m, U["engine_torque_demand"], P["engine_time_constant"], P["motoring_torque"], t_full
    )

    # Torque converter (eqs. 3-9): fluid path in parallel with clutch → damper.
    t_pump, t_turb = cp.converter_torques(
        w_e, w_t, P["pump_coefficient"], P["stall_torque_ratio"], P["coupling_speed_ratio"]
    )
    phi_c, h_c = X["damper_deflection"], X["damper_hysteresis_torque"]
    k_stop = P["damper_stop_stiffness"]
    spring = (
        P["damper_stiffness"] * phi_c
        + cp.elastic_backlash(phi_c, 0.0 * phi_c, P["damper_clearance"], k_stop, 0.0)
        + h_c
    )
    t_clutch, dphi_c = cp.lockup_clutch(
        w_e - w_t, spring, P["damper_damping"], U["tcc_capacity"]
    )
    dh_c = cp.dahl_hysteresis_rate(h_c, dphi_c, P["hysteresis_stiffness"], P["hysteresis_torque"])

    # Transmission (eq. 11): backlash at the input side, spin losses at the gear node.
    phi_tx = X["transmission_rel_angle"]
    b_tx = P["transmission_half_gap"]
    t_tx = cp.elastic_backlash(
        phi_tx, w_t - w_g, b_tx, P["transmission_stiffness"], P["transmission_damping"]
    )
    t_loss = (
        P["transmission_drag_torque"] * cp.smooth_sign(w_g, 1.0)
        + P["transmission_drag_damping"] * w_g
    )

    # Propshaft (eq. 12).
    phi_ps = X["propshaft_twist"]
    t_ps = cp.spring_damper(phi_ps, w_out - w_p, P["propshaft_stiffness"], P["propshaft_damping"])

    # Final drive (eqs. 13-15): backlash at the output of the ratio, locked differential.
    phi_fd = X["final_drive_rel_angle"]
    b_fd = P["final_drive_half_gap"]
    t_fd = cp.elastic_backlash(
        phi_fd, w_p / i_fd - w_d, b_fd, P["final_drive_stiffness"], P["final_drive_damping"]
    )

    # Half-shafts (eq. 16) and tires (eq. 17).
    c_ds, k_ty, c_ty = P["driveshaft_damping"], P["tire_stiffness"], P["tire_damping"]
    k_dsl, k_dsr = P["driveshaft_stiffness_left"], P["driveshaft_stiffness_right"]
    t_dsl = cp.spring_damper(X["driveshaft_twist_left"], w_d - w_hl, k_dsl, c_ds)
    t_dsr = cp.spring_damper(X["driveshaft_twist_right"], w_d - w_hr, k_dsr, c_ds)
    t_tyl = cp.spring_damper(X["tire_twist_left"], w_hl - w_road, k_ty, c_ty)
    t_tyr = cp.spring_damper(X["tire_twist_right"], w_hr - w_road, k_ty, c_ty)

    # Vehicle (eqs. 18-22); tread inertia moves with the road, so it joins the vehicle mass.
    m = P["vehicle_mass"]
    f_road = cp.road_load_force(
        v, m, P["gravity"], P["rolling_resistance"], P["rolling_resistance_quadratic"],
        P["air_density"], P["frontal_area"], P["drag_coefficient"],
        U["grade_percent"], U["wind_speed"],
    )
    m_eff = m + 2.0 * P["tire_tread_inertia"] / r**2

    xdot = {
        "engine_speed": (t_m - t_clutch - t_pump) / P["engine_inertia"],
        "delivered_torque": dt_m,
        "damper_deflection": dphi_c,
        "damper_hysteresis_torque": dh_c,
        "turbine_speed": (t_clutch + t_turb - t_tx) / P["turbine_inertia"],
        "transmission_rel_angle": w_t - w_g,
        "gearset_speed": (t_tx - t_loss - t_ps / i_t) / P["gearset_inertia"],
        "propshaft_twist": w_out - w_p,
        "pinion_speed": (t_ps - P["pinion_bearing_damping"] * w_p - t_fd / i_fd)
        / P["propshaft_inertia"],
        "final_drive_rel_angle": w_p / i_fd - w_d,
        "differential_speed": (t_fd - t_dsl - t_dsr) / P["differential_inertia"],
        "driveshaft_twist_left": w_d - w_hl,
        "driveshaft_twist_right": w_d - w_hr,
        "hub_speed_left": (t_dsl - t_tyl) / P["hub_inertia"],
        "hub_speed_right": (t_dsr - t_tyr) / P["hub_inertia"],
        "tire_twist_left": w_hl - w_road,
        "tire_twist_right": w_hr - w_road,
        "vehicle_speed": ((t_tyl + t_tyr) / r - f_road) / m_eff,
    }
    w_hub = 0.5 * (w_hl + w_hr)
    out = {
        "engine_speed": w_e,
        "turbine_speed": w_t,
        "transmission_output_speed": w_out,
        "wheel_speed": w_hub,
        "wheel_speed_reflected": w_hub * i_fd * i_t,
        "vehicle_speed": v,
        "vehicle_acceleration": xdot["vehicle_speed"],
        "engine_torque_demand": U["engine_torque_demand"],
        "delivered_torque": t_m,
        "clutch_torque": t_clutch,
        "pump_torque": t_pump,
        "tcc_slip_speed": w_e - w_t,
        "transmission_torque": t_tx,
        "propshaft_torque": t_ps,
        "final_drive_torque": t_fd,
        "driveshaft_torque": t_dsl + t_dsr,
        "tire_torque": t_tyl + t_tyr,
        "transmission_backlash_position": cp.backlash_position(phi_tx, b_tx),
        "final_drive_backlash_position": cp.backlash_position(phi_fd, b_fd),
        "transmission_rel_angle": phi_tx,
        "final_drive_rel_angle": phi_fd,
        "transmission_rel_speed": w_t - w_g,
        "final_drive_rel_speed": w_p / i_fd - w_d,
        "road_load_force": f_road,
    }
    half = 0.5
    energy = half * (
        P["engine_inertia"] * w_e**2
        + P["turbine_inertia"] * w_t**2
        + P["gearset_inertia"] * w_g**2
        + P["propshaft_inertia"] * w_p**2
        + P["differential_inertia"] * w_d**2
        + P["hub_inertia"] * (w_hl**2 + w_hr**2)
        + m_eff * v**2
        + P["damper_stiffness"] * phi_c**2
        + P["propshaft_stiffness"] * phi_ps**2
        + P["driveshaft_stiffness_left"] * X["driveshaft_twist_left"] ** 2
        + P["driveshaft_stiffness_right"] * X["driveshaft_twist_right"] ** 2
        + k_ty * (X["tire_twist_left"] ** 2 + X["tire_twist_right"] ** 2)
    )
    energy += cp.elastic_backlash_energy(phi_c, P["damper_clearance"], k_stop)
    energy += cp.elastic_backlash_energy(phi_tx, b_tx, P["transmission_stiffness"])
    energy += cp.elastic_backlash_energy(phi_fd, b_fd, P["final_drive_stiffness"])
    return xdot, out, energy

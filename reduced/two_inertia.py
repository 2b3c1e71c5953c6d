"""The control-oriented reduced model: two inertias, one lumped shaft, one lumped backlash.

Everything is reflected to the transmission input (engine side, rad and rad/s), and every
lumped value is computed from the full parameter set:

- **Shaft stiffness** k: the series compliance of every elastic element in contact,
  1/k = Σ ratio_j² / k_j (lock-up damper + its Dahl pre-sliding slope, transmission, propshaft,
  final-drive contact, both half-shafts, both tires).
- **Inertias** J₁, J₂: Rayleigh-Ritz with the static twist shape. Node i twists a fraction
  s_i of the whole (compliance up to it / total), so its inertia enters the 2×2 mass matrix
  with weights [(1−s)², s(1−s); s(1−s), s²]. The equivalent two-inertia pair keeps the total
  inertia and that Ritz model's frequency: J₁ + J₂ = ΣJ and 1/J₁ + 1/J₂ = ω²/k.
  (Lumping each inertia wholly to one side misses the shuffle frequency, the more so in the
  high gears; the Ritz pair follows the full linearization at every gear, as
  ``torqueshape reduce --report`` tabulates.)
- **Damping** c: Ritz modal damping of the relative dampers, Σ c_j·(Δs_j)²/ratio_j², with the
  converter's slip slope 2κω in parallel to the damper; c = 2·k·ζ/ω of the equivalent pair.
  Absolute viscous losses (spin drag, bearing) go to J₁, road-load slope to J₂. The
  transmission's speed-independent spin loss (3 N·m) is left out: it sits on the gear set,
  which is on the wheel side of the transmission gap during a tip-in's first traversal and on
  the engine side after it, so either lumping is wrong for half the crossing (with it on J₁
  the gap closes 9 ms late instead of 2 ms); controllers see it as a small disturbance.
  :meth:`TwoInertiaModel.sub_gap_modes` splits the gap where the transmission's part ends and
  puts the loss, and the gear set's inertia, on the side each sits on.
- **Backlash**: one half-gap α = b_tx + b_fd·i_t·i_fd (the final drive's gap seen from the
  input), in series with k, with the same non-sticking elastic law as the full plant.

States x = (ω₁, ω₂, φ, T), inputs u = (T_dem,): engine speed, wheel speed reflected to the
transmission input, lash angle φ = θ₁ − θ₂ (gap position plus shaft twist: contact at ±α),
delivered torque; T_dem is the demand after the engine delay::

    J₁ ω̇₁ = T − T_s − c₁ ω₁             T_s = elastic_backlash(φ, ω₁ − ω₂, α, k, c)
    J₂ ω̇₂ = T_s − T_road(ω₂)            φ̇ = ω₁ − ω₂
    Ṫ = (T_dem − T)/τ

Three modes, switching on φ = ±α: positive contact (T_s = k(φ − α) + c φ̇), gap (T_s = 0),
negative contact (T_s = k(φ + α) + c φ̇). Road load is affine in each mode, linearized at the
operating point: T_road ≈ T_road0 + c_road·(ω₂ − ω₂0).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np
from scipy.linalg import eigh

from torqueshape.core.errors import ParameterError
from torqueshape.core.units import REFERENCE_ENGINE_SPEED
from torqueshape.plant import components as cp
from torqueshape.plant.parameters import DrivelineParams, validate_gear

__all__ = [
    "DELIVERED_TORQUE",
    "ENGINE_SPEED",
    "INPUTS",
    "LASH_ANGLE",
    "MODES",
    "OUTPUTS",
    "SENSOR_NODES",
    "STATES",
    "WHEEL_SPEED",
    "AffineMode",
    "TwoInertiaModel",
    "TwoInertiaParams",
    "build_reduced",
    "lumped_parameters",
    "twist_fractions",
]

STATES = (("engine_speed", "rad/s"), ("wheel_speed_reflected", "rad/s"),
          ("lash_angle", "rad"), ("delivered_torque", "N·m"))
#: Where each state sits in the state vector (the order of STATES).
ENGINE_SPEED, WHEEL_SPEED, LASH_ANGLE, DELIVERED_TORQUE = range(len(STATES))
INPUTS = (("engine_torque_demand", "N·m"),)
OUTPUTS = (("engine_speed", "rad/s"), ("wheel_speed_reflected", "rad/s"),
           ("vehicle_speed", "m/s"), ("vehicle_acceleration", "m/s²"), ("shaft_torque", "N·m"),
           ("lash_position", "rad"), ("delivered_torque", "N·m"))
MODES = ("negative", "gap", "positive")


@dataclass(frozen=True)
class TwoInertiaParams:
    """The lumped values (engine-side frame), and where they came from."""

    gear: int | str
    total_ratio: float  # i_t·i_fd
    rolling_radius: float
    inertia_engine: float  # J₁ [kg·m²]
    inertia_wheel: float  # J₂ [kg·m²]
    stiffness: float  # k [N·m/rad]
    damping: float  # c [N·m·s/rad]
    engine_damping: float  # c₁, absolute losses on J₁ [N·m·s/rad]
    half_gap: float  # α [rad]
    time_constant: float  # τ [s]
    delay: float  # [s]
    motoring_torque: float
    max_torque: float
    # road load, reflected: T_road(ω₂) = r/n·F(v = ω₂·r/n), for the nonlinear model
    mass: float
    gravity: float
    rolling_resistance: float
    rolling_resistance_quadratic: float
    air_density: float
    frontal_area: float
    drag_coefficient: float
    # what the lumped gap hides (for controllers that land each lash on its own, see
    # TwoInertiaModel.sub_gap_modes); zeros mean "not known"
    transmission_half_gap: float = 0.0  # b_tx [rad]
    inertia_upstream_transmission: float = 0.0  # what moves on its own, transmission open
    inertia_upstream_final_drive: float = 0.0  # … and with only the final drive open [kg·m²]
    spin_loss_torque: float = 0.0  # speed-independent spin loss at the gear set [N·m]

    @property
    def sub_gap_flank(self) -> float:
        """φ = −α + 2·b_tx: below it the transmission lash is open (the final drive rests on
        its negative flank), above it the final drive's (the transmission rests on its
        positive flank), whichever the direction of travel [rad]."""
        return -self.half_gap + 2.0 * self.transmission_half_gap

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def shuffle_frequency_hz(self) -> float:
        """Undamped two-inertia frequency sqrt(k(1/J₁ + 1/J₂))/2π."""
        return math.sqrt(self.stiffness * (1 / self.inertia_engine + 1 / self.inertia_wheel)) / (
            2 * math.pi)

    def road_torque(self, wheel_speed_reflected, grade_percent=0.0, wind_speed=0.0):
        n, r = self.total_ratio, self.rolling_radius
        v = wheel_speed_reflected * r / n
        return r / n * cp.road_load_force(
            v, self.mass, self.gravity, self.rolling_resistance, self.rolling_resistance_quadratic,
            self.air_density, self.frontal_area, self.drag_coefficient, grade_percent, wind_speed)


def _chain(params: DrivelineParams, gear, engine_speed: float):
    """The chain engine → vehicle, reflected to the transmission input: the node inertias
    [kg·m²] (engine, turbine, gear set, propshaft, final-drive output, hubs, vehicle) and the
    (stiffness [N·m/rad], damping [N·m·s/rad]) of the six elements between them (damper,
    transmission, propshaft, final drive, half-shafts, tires)."""
    e, tc, tr, ps = params.engine, params.torque_converter, params.transmission, params.propshaft
    fd, ds, ty, v = params.final_drive, params.driveshaft, params.tire, params.vehicle
    i_t = abs(params.gear_ratio(gear))
    n = i_t * fd.ratio
    r = ty.rolling_radius
    nodes = [e.inertia, tc.turbine_inertia, tr.input_inertia + tr.output_inertia / i_t**2,
             ps.inertia / i_t**2, fd.output_inertia / n**2, 2 * ds.hub_inertia / n**2,
             (v.mass * r**2 + 2 * ty.tread_inertia) / n**2]
    k_stall = params.si.stall_k_factor
    pump_slope = (2.0 * engine_speed / k_stall**2) if tc.fluid_coupling else 0.0
    elements = [
        (tc.damper_stiffness + tc.hysteresis_stiffness, tc.damper_damping + pump_slope),
        (tr.stiffness, tr.damping),
        (ps.stiffness / i_t**2, ps.damping / i_t**2),
        (fd.stiffness / n**2, fd.damping / n**2),
        ((ds.stiffness_left + ds.stiffness_right) / n**2, 2 * ds.damping / n**2),
        (2 * ty.stiffness / n**2, 2 * ty.damping / n**2),
    ]
    return nodes, elements


#: The measured nodes of the chain (:func:`_chain`'s node order).
SENSOR_NODES = {"turbine": 1, "gear_set": 2, "hub": 5}


def twist_fractions(params: DrivelineParams, gear: int | str,
                    engine_speed: float = REFERENCE_ENGINE_SPEED) -> dict[str, float]:
    """s of each measured node: in contact, under a static twist, its speed (engine-side frame)
    is (1 − s)·ω₁ + s·ω₂, s the chain's compliance up to it over the whole [-]: the turbine,
    the gear set (the output speed sensor, ×i_t) and the hubs (the ABS rings, ×i_t·i_fd)."""
    validate_gear(gear)
    _, elements = _chain(params, gear, engine_speed)
    compliance = np.array([1.0 / kk for kk, _ in elements])
    up_to = np.concatenate([[0.0], np.cumsum(compliance)]) / compliance.sum()
    return {name: float(up_to[i]) for name, i in SENSOR_NODES.items()}


def lumped_parameters(params: DrivelineParams, gear: int | str,
                      engine_speed: float = REFERENCE_ENGINE_SPEED) -> TwoInertiaParams:
    """Compute the two-inertia values from the full parameter set (module docstring)."""
    gear = validate_gear(gear)
    e, tr, fd, ty, v = (params.engine, params.transmission, params.final_drive, params.tire,
                        params.vehicle)
    i_t = abs(params.gear_ratio(gear))
    n = i_t * fd.ratio
    r = ty.rolling_radius
    nodes, elements = _chain(params, gear, engine_speed)
    compliance = np.array([1.0 / kk for kk, _ in elements])
    k = 1.0 / compliance.sum()
    s = np.concatenate([[0.0], np.cumsum(compliance) / compliance.sum()])
    units = params.si
    M = np.zeros((2, 2))
    for J, si in zip(nodes, s, strict=True):
        M += J * np.array([[(1 - si) ** 2, si * (1 - si)], [si * (1 - si), si**2]])
    ds_frac = np.diff(s)
    c_rel = float(sum(c * d**2 for (_, c), d in zip(elements, ds_frac, strict=True)))
    K = k * np.array([[1.0, -1.0], [-1.0, 1.0]])
    w2, vecs = eigh(K, M)
    w2_osc, mode = float(w2[-1]), vecs[:, -1]
    omega = math.sqrt(w2_osc)
    zeta = (c_rel * (mode[0] - mode[1]) ** 2) / (2 * omega * float(mode @ M @ mode))
    j_tot = float(sum(nodes))
    prod = j_tot * k / w2_osc  # J₁·J₂
    disc = j_tot**2 - 4 * prod
    if disc < 0:
        raise ParameterError("gear", gear, "a gear where the Ritz model has a two-inertia twin")
    j1 = 0.5 * (j_tot - math.sqrt(disc))  # the engine side is the small one
    j2 = j_tot - j1
    c = 2 * k * zeta / omega
    c_abs = tr.drag_damping + fd.bearing_damping / i_t**2
    full = units.full_load_torque_at(engine_speed)
    b = units.transmission_half_gap + units.final_drive_half_gap * n
    return TwoInertiaParams(
        gear=gear, total_ratio=n, rolling_radius=r, inertia_engine=j1, inertia_wheel=j2,
        stiffness=k, damping=c, engine_damping=c_abs, half_gap=b, time_constant=e.time_constant,
        delay=e.delay, motoring_torque=e.motoring_torque, max_torque=full, mass=v.mass,
        gravity=v.gravity, rolling_resistance=v.rolling_resistance,
        rolling_resistance_quadratic=v.rolling_resistance_quadratic,
        air_density=v.air_density, frontal_area=v.frontal_area,
        drag_coefficient=v.drag_coefficient,
        transmission_half_gap=units.transmission_half_gap,
        inertia_upstream_transmission=float(sum(nodes[:2])),
        inertia_upstream_final_drive=float(sum(nodes[:4])),
        spin_loss_torque=tr.drag_torque)


@dataclass(frozen=True)
class AffineMode:
    """ẋ = A x + B u + f in one mode (continuous time)."""

    name: str
    A: np.ndarray
    B: np.ndarray
    f: np.ndarray


class TwoInertiaModel:
    """The reduced model: a nonlinear CasADi ODE plus its three affine modes."""

    state_names = tuple(n for n, _ in STATES)
    input_names = tuple(n for n, _ in INPUTS)
    output_names = tuple(n for n, _ in OUTPUTS)
    units = dict(STATES) | dict(INPUTS) | dict(OUTPUTS)

    def __init__(self, lumped: TwoInertiaParams, wheel_speed_ref: float) -> None:
        self.lumped = lumped
        self.wheel_speed_ref = float(wheel_speed_ref)  # ω₂ where road load is linearized
        self.f, self.h = _functions(lumped)
        self.modes = self._affine_modes()

    def _affine_modes(self) -> dict[str, AffineMode]:
        L = self.lumped
        w0 = self.wheel_speed_ref
        t0 = float(L.road_torque(w0))
        eps = 1e-4
        slope = float((L.road_torque(w0 + eps) - L.road_torque(w0 - eps)) / (2 * eps))
        J1, J2, k, c = L.inertia_engine, L.inertia_wheel, L.stiffness, L.damping
        out = {}
        for name, sign, on in (("negative", -1.0, 1.0), ("gap", 0.0, 0.0),
                               ("positive", 1.0, 1.0)):
            # T_s = on·(k(φ − sign·α) + c(ω₁ − ω₂))
            A = np.array([
                [-(on * c + L.engine_damping) / J1, on * c / J1, -on * k / J1, 1 / J1],
                [on * c / J2, -(on * c + slope) / J2, on * k / J2, 0.0],
                [1.0, -1.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, -1.0 / L.time_constant],
            ])
            B = np.array([[0.0], [0.0], [0.0], [1.0 / L.time_constant]])
            shaft0 = on * k * sign * L.half_gap  # the constant part of T_s, moved to f
            f = np.array([shaft0 / J1, -shaft0 / J2 - (t0 - slope * w0) / J2, 0.0, 0.0])
            out[name] = AffineMode(name, A, B, f)
        return out

    def sub_gap_modes(self) -> dict[str, AffineMode]:
        """The gap mode split at the sub-gap flank, each side with its own inertias and losses:

        - ``gap_transmission`` (−α < φ < −α + 2b_tx): J₁ = J_e + J_turbine moves alone, free of
          loss, J₁ ω̇₁ = T; the gear set and its losses ride with the wheels,
          (ΣJ − J₁) ω̇₂ = −c₁ ω₂ − T_spin − T_road(ω₂).
        - ``gap_final_drive`` (−α + 2b_tx < φ < α): J₁ = everything up to the pinion,
          J₁ ω̇₁ = T − c₁ ω₁ − T_spin; (ΣJ − J₁) ω̇₂ = −T_road(ω₂).

        T_spin assumes forward motion (ω > 0). Empty when the lumped values lack the split.
        """
        L = self.lumped
        if not L.inertia_upstream_transmission > 0:
            return {}
        w0 = self.wheel_speed_ref
        t0 = float(L.road_torque(w0))
        eps = 1e-4
        slope = float((L.road_torque(w0 + eps) - L.road_torque(w0 - eps)) / (2 * eps))
        j_tot = L.inertia_engine + L.inertia_wheel
        out = {}
        for name, j1, gearset_upstream in (
                ("gap_transmission", L.inertia_upstream_transmission, 0.0),
                ("gap_final_drive", L.inertia_upstream_final_drive, 1.0)):
            j2 = j_tot - j1
            c1, c2 = gearset_upstream * L.engine_damping, (1 - gearset_upstream) * L.engine_damping
            spin1, spin2 = gearset_upstream * L.spin_loss_torque, (
                1 - gearset_upstream) * L.spin_loss_torque
            A = np.array([
                [-c1 / j1, 0.0, 0.0, 1 / j1],
                [0.0, -(c2 + slope) / j2, 0.0, 0.0],
                [1.0, -1.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, -1.0 / L.time_constant],
            ])
            B = np.array([[0.0], [0.0], [0.0], [1.0 / L.time_constant]])
            f = np.array([-spin1 / j1, -(spin2 + t0 - slope * w0) / j2, 0.0, 0.0])
            out[name] = AffineMode(name, A, B, f)
        return out

    def mode_of(self, lash_angle: float) -> str:
        a = self.lumped.half_gap
        return "positive" if lash_angle > a else ("negative" if lash_angle < -a else "gap")

    def switching_surfaces(self) -> dict[str, str]:
        a = self.lumped.half_gap
        return {"negative": f"lash_angle < {-a:.6g}", "gap": f"|lash_angle| <= {a:.6g}",
                "positive": f"lash_angle > {a:.6g}"}

    def steady_state(self, engine_speed: float, delivered_torque: float, contact: str):
        """Quasi-steady state at ``engine_speed``: both inertias accelerate together."""
        L = self.lumped
        w2 = engine_speed
        road = float(L.road_torque(w2))
        j_tot = L.inertia_engine + L.inertia_wheel
        acc = (delivered_torque - L.engine_damping * engine_speed - road) / j_tot
        shaft = L.inertia_wheel * acc + road
        sign = 1.0 if contact == "positive" else -1.0
        phi = sign * L.half_gap + shaft / L.stiffness
        if (phi - sign * L.half_gap) * sign < 0:
            raise ParameterError("contact", contact, "the side this torque loads")
        return np.array([engine_speed, w2, phi, delivered_torque])


@functools.cache
def _functions(L: TwoInertiaParams):
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    w1, w2, phi, tq = x[0], x[1], x[2], x[3]
    ts = cp.elastic_backlash(phi, w1 - w2, L.half_gap, L.stiffness, L.damping)
    road = L.road_torque(w2)
    dw2 = (ts - road) / L.inertia_wheel
    dtq = cp.engine_torque_rate(tq, u[0], L.time_constant, L.motoring_torque, L.max_torque)
    xdot = ca.vertcat((tq - ts - L.engine_damping * w1) / L.inertia_engine, dw2, w1 - w2, dtq)
    n, r = L.total_ratio, L.rolling_radius
    y = ca.vertcat(w1, w2, w2 * r / n, dw2 * r / n, ts, cp.backlash_position(phi, L.half_gap),
                   tq)
    f = ca.Function("reduced_f", [x, u], [xdot], ["x", "u"], ["xdot"])
    h = ca.Function("reduced_h", [x, u], [y], ["x", "u"], ["y"])
    return f, h


def build_reduced(params: DrivelineParams, gear, engine_speed: float = REFERENCE_ENGINE_SPEED):
    """The two-inertia piecewise-affine reduced model of ``params`` in ``gear``, its lumped
    values (:func:`lumped_parameters`) taken at
    ``engine_speed`` [rad/s].

    Examples
    --------
    >>> model = build_reduced(DrivelineParams(), 5)
    >>> 7.0 < model.lumped.shuffle_frequency_hz < 8.0
    True
    """
    return TwoInertiaModel(lumped_parameters(params, gear, engine_speed), engine_speed)

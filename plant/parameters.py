"""Driveline parameters: typed, grouped by component, SI units inside.

Every field is SI (kg·m², N·m/rad, N·m·s/rad, N·m, s, kg, m) unless its name carries the unit
(``backlash_deg``, ``full_load_speed_rpm``): those are the few values engineers read in degrees
or rpm, converted once per parameter set into :class:`SIView` (``params.si``), which every layer
reads instead of converting again. The default set is the Ford F-150 of the seed
report (5.0 L V8, 10R80, 3.55 axle, 275/65R18); ``docs/parameters.md`` gives the source or the
reasoning behind each number.

Validation happens at construction (``__post_init__``), so a wrong value fails here with a
:class:`ParameterError` naming the field, its value and the allowed range, never deep inside an
integrator.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from torqueshape.core.errors import ParameterError
from torqueshape.core.settings import (
    Settings,
    flag,
    number,
    numbers,
)
from torqueshape.core.units import RPM_PER_RAD_S, deg_to_rad

__all__ = [
    "FORWARD_GEARS",
    "REVERSE",
    "DrivelineParams",
    "DriveshaftParams",
    "EngineParams",
    "FinalDriveParams",
    "PropshaftParams",
    "SIView",
    "TireParams",
    "TorqueConverterParams",
    "TransmissionParams",
    "VehicleParams",
    "is_reverse",
    "physical",
    "validate_gear",
]

# Gears are numbered 1..10 forward; reverse is named "R" (also accepted: "reverse", -1).
def physical(default: float, lo: float, hi: float, doc: str = "") -> float:
    """A finite real in [lo, hi]: the envelope of road vehicles from a small car to a
    medium-duty truck, with room for ±30% studies about any value inside it (the ranges and
    their reasons: docs/parameters.md)."""
    return number(default, lo, hi, doc=doc)


FORWARD_GEARS = tuple(range(1, 11))
REVERSE = "R"

@dataclass(frozen=True)
class EngineParams(Settings):
    """Engine torque actuator and crank-side inertia (seed eqs. 1-2)."""

    group = "engine"
    inertia: float = physical(
        0.25, 0.05, 3.0, "engine + flexplate + converter cover + impeller [kg·m²]")
    time_constant: float = physical(
        0.08, 0.005, 1.0, "first-order torque lag (manifold filling) [s]")
    delay: float = physical(
        0.05, 0.0, 0.3, "transport delay of the torque request (combustion) [s]")
    delay_crank_angle_deg: float = physical(
        0.0, 0.0, 1440.0,
        "extra speed-dependent delay, as crank angle: adds angle/engine speed [deg]"
    )
    motoring_torque: float = number(-10.0, -500.0, 0.0,
                                    doc="lowest delivered torque (motoring) [N·m]")
    full_load_speed_rpm: tuple[float, ...] = numbers(
        (600.0, 1000.0, 2000.0, 3000.0, 4500.0, 6000.0, 7000.0), 100.0, 12000.0, min_length=2,
        doc="full-load curve breakpoints [rpm]")
    full_load_torque: tuple[float, ...] = numbers(
        (250.0, 380.0, 470.0, 510.0, 542.0, 469.0, 380.0), 0.0, 5000.0, lo_open=True,
        min_length=2,
        doc="full-load torque at the breakpoints [N·m]")

    def check(self) -> None:
        rpm, tq = self.full_load_speed_rpm, self.full_load_torque
        if len(rpm) != len(tq):
            raise ParameterError(
                "engine.full_load_torque", tq, f"as many values as full_load_speed_rpm ({len(rpm)})"
            )
        if any(b <= a for a, b in itertools.pairwise(rpm)):
            raise ParameterError("engine.full_load_speed_rpm", rpm, "strictly increasing speeds")
        if min(tq) <= 0.0:
            raise ParameterError("engine.full_load_torque", tq, "positive torques")


@dataclass(frozen=True)
class TorqueConverterParams(Settings):
    """Hydraulic converter, lock-up clutch and lock-up damper (seed eqs. 3-9, Fig. 2.9)."""

    group = "torque_converter"
    turbine_inertia: float = physical(
        0.05, 0.005, 1.0, "turbine + transmission input shaft [kg·m²]")
    fluid_coupling: bool = flag(True, doc="include the hydraulic torque path")
    stall_k_factor_rpm_per_sqrt_nm: float = physical(
        100.0, 30.0, 500.0,
        "capacity factor K = N_impeller/sqrt(T_impeller) at stall [rpm/sqrt(N·m)]"
    )
    stall_torque_ratio: float = number(2.0, 1.0, 5.0, doc="torque ratio TR at stall [-]")
    coupling_speed_ratio: float = number(0.85, 0.3, 0.99,
                                         doc="speed ratio where TR reaches 1 [-]")
    damper_stiffness: float = physical(
        2500.0, 100.0, 1e5, "lock-up damper spring stiffness [N·m/rad]")
    damper_damping: float = physical(5.0, 0.0, 1000.0, "lock-up damper viscous damping [N·m·s/rad]")
    damper_clearance_deg: float = physical(
        10.0, 0.0, 60.0, "damper travel before the stop (rotary clearance), each side [deg]"
    )
    damper_stop_stiffness: float = physical(20000.0, 0.0, 1e7, "damper stop stiffness [N·m/rad]")
    hysteresis_torque: float = physical(
        8.0, 0.0, 200.0, "damper friction hysteresis, half loop height [N·m]")
    hysteresis_stiffness: float = physical(
        1500.0, 0.0, 1e6, "initial slope of the Dahl hysteresis loop [N·m/rad]"
    )


@dataclass(frozen=True)
class TransmissionParams(Settings):
    """10R80 gear set with its backlash at the input side (seed eq. 11)."""

    group = "transmission"
    ratios: tuple[float, ...] = numbers(
        (4.696, 2.985, 2.146, 1.769, 1.520, 1.275, 1.000, 0.854, 0.689, 0.636),
        0.2, 10.0, length=len(FORWARD_GEARS),
        doc="forward gear ratios, 1st..10th [-]")
    reverse_ratio: float = physical(4.866, 0.2, 10.0, "reverse gear ratio (magnitude) [-]")
    input_inertia: float = physical(0.03, 0.001, 1.0, "gear-node inertia on the input side [kg·m²]")
    output_inertia: float = physical(
        0.04, 0.001, 1.0, "gear-node inertia at the output shaft [kg·m²]")
    backlash_deg: float = physical(
        5.0, 0.0, 30.0, "half gap at the input side: flanks at ±backlash [deg]")
    stiffness: float = physical(
        15000.0, 500.0, 1e6, "input shaft + mesh stiffness at the input [N·m/rad]")
    damping: float = physical(
        2.0, 0.0, 1000.0, "input shaft + mesh damping at the input [N·m·s/rad]")
    drag_torque: float = physical(
        3.0, 0.0, 100.0, "spin loss, speed-independent part, at the input [N·m]")
    drag_damping: float = physical(
        0.01, 0.0, 1.0, "spin loss, viscous part, at the input [N·m·s/rad]")


@dataclass(frozen=True)
class PropshaftParams(Settings):
    """Propeller shaft as a damped torsional flexibility with inertia (seed eq. 12)."""

    group = "propshaft"
    inertia: float = physical(0.03, 0.001, 1.0, "propshaft (output half) + pinion [kg·m²]")
    stiffness: float = physical(30000.0, 500.0, 1e6, "torsional stiffness [N·m/rad]")
    damping: float = physical(5.0, 0.0, 1000.0, "torsional damping [N·m·s/rad]")


@dataclass(frozen=True)
class FinalDriveParams(Settings):
    """Axle: ratio, backlash at the output, locked differential (seed eqs. 13-15)."""

    group = "final_drive"
    ratio: float = physical(3.55, 1.0, 10.0, "axle ratio [-]")
    backlash_deg: float = physical(
        2.0, 0.0, 20.0, "half gap at the output: flanks at ±backlash [deg]")
    stiffness: float = physical(
        200000.0, 1000.0, 1e7, "mesh/spline contact stiffness at the output [N·m/rad]")
    damping: float = physical(20.0, 0.0, 10000.0, "contact damping at the output [N·m·s/rad]")
    output_inertia: float = physical(
        0.15, 0.01, 5.0, "ring gear + differential case + side gears [kg·m²]")
    bearing_damping: float = physical(0.02, 0.0, 1.0, "pinion bearing viscous loss [N·m·s/rad]")


@dataclass(frozen=True)
class DriveshaftParams(Settings):
    """Two axle half-shafts, each a damped torsional flexibility (seed eq. 16)."""

    group = "driveshaft"
    stiffness_left: float = physical(18500.0, 500.0, 1e6, "left half-shaft stiffness [N·m/rad]")
    stiffness_right: float = physical(18500.0, 500.0, 1e6, "right half-shaft stiffness [N·m/rad]")
    damping: float = physical(30.0, 0.0, 1000.0, "half-shaft damping, each [N·m·s/rad]")
    hub_inertia: float = physical(1.0, 0.05, 20.0, "hub + rotor + rim, each side [kg·m²]")


@dataclass(frozen=True)
class TireParams(Settings):
    """Tires as torsional spring-dampers between hub and road (seed eq. 17)."""

    group = "tire"
    stiffness: float = physical(
        100000.0, 1000.0, 1e7, "torsional (carcass) stiffness, each [N·m/rad]")
    damping: float = physical(200.0, 0.0, 10000.0, "torsional damping, each [N·m·s/rad]")
    tread_inertia: float = physical(
        1.5, 0.05, 20.0, "tread + belt inertia, each, moves with the road [kg·m²]")
    rolling_radius: float = physical(0.386, 0.2, 0.7, "effective rolling radius [m]")


@dataclass(frozen=True)
class VehicleParams(Settings):
    """Longitudinal vehicle and road load (seed eqs. 18-22)."""

    group = "vehicle"
    mass: float = physical(2400.0, 500.0, 20000.0, "vehicle mass [kg]")
    rolling_resistance: float = physical(
        0.010, 0.0, 0.05, "rolling coefficient a in m·g·(a + b·v²) [-]")
    rolling_resistance_quadratic: float = physical(
        4.0e-6, 0.0, 1e-4, "rolling coefficient b in m·g·(a + b·v²) [s²/m²]"
    )
    drag_coefficient: float = physical(0.40, 0.0, 1.5, "aerodynamic drag coefficient Cd [-]")
    frontal_area: float = physical(3.4, 0.5, 15.0, "frontal area [m²]")
    air_density: float = physical(1.2, 0.5, 1.6, "air density [kg/m³]")
    gravity: float = physical(9.81, 9.7, 9.9, "gravitational acceleration [m/s²]")


@dataclass(frozen=True)
class DrivelineParams(Settings):
    """The full parameter set, one field per component group.

    ``from_dict``/``load`` take nested ``{group: {field: value}}`` tables (TOML ``[group]``);
    missing fields keep their defaults, unknown names are errors naming them.

    Examples
    --------
    >>> p = DrivelineParams().with_overrides({"vehicle.mass": 4800.0})
    >>> p.vehicle.mass, p.gear_ratio(5), round(p.total_ratio(5), 3)
    (4800.0, 1.52, 5.396)
    >>> DrivelineParams.from_dict({"vehicle": {"mass": -1}})
    Traceback (most recent call last):
    ...
    torqueshape.core.errors.ParameterError: vehicle.mass = -1 is invalid: expected ... [500, 20000]
    """

    engine: EngineParams = field(default_factory=EngineParams)
    torque_converter: TorqueConverterParams = field(default_factory=TorqueConverterParams)
    transmission: TransmissionParams = field(default_factory=TransmissionParams)
    propshaft: PropshaftParams = field(default_factory=PropshaftParams)
    final_drive: FinalDriveParams = field(default_factory=FinalDriveParams)
    driveshaft: DriveshaftParams = field(default_factory=DriveshaftParams)
    tire: TireParams = field(default_factory=TireParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)

    def check(self) -> None:
        for f in fields(self):
            if not isinstance(getattr(self, f.name), f.default_factory):
                raise ParameterError(f.name, getattr(self, f.name),
                                     f"a {f.default_factory.__name__}")

    def with_overrides(self, overrides: dict[str, Any]) -> DrivelineParams:
        """Return a copy with fields replaced by dotted name, e.g. ``{"vehicle.mass": 2500}``."""
        updated: dict[str, dict[str, Any]] = {}
        groups = {f.name for f in fields(self)}
        for dotted, value in overrides.items():
            gname, _, fname = dotted.partition(".")
            if gname not in groups or not fname:
                raise ParameterError(dotted, value, f"'group.field' with group in {sorted(groups)}")
            grp = getattr(self, gname)
            if fname not in {f.name for f in fields(grp)}:
                known = sorted(f.name for f in fields(grp))
                raise ParameterError(dotted, value, f"a field of {gname}: {known}")
            updated.setdefault(gname, {})[fname] = value
        new = {g: dataclasses.replace(getattr(self, g), **kv) for g, kv in updated.items()}
        return dataclasses.replace(self, **new)

    # ---- derived values -----------------------------------------------------------------
    @functools.cached_property
    def si(self) -> SIView:
        """The fields with a unit in their name, in SI, computed once for this set."""
        return SIView.of(self)

    def gear_ratio(self, gear: int | str) -> float:
        """Signed transmission ratio ω_in/ω_out of ``gear`` (1..10, or "R": negative)."""
        g = validate_gear(gear)
        if g == REVERSE:
            return -self.transmission.reverse_ratio
        return self.transmission.ratios[g - 1]

    def total_ratio(self, gear: int | str) -> float:
        """Signed ratio engine → wheels, i_t·i_fd, of ``gear`` [-]."""
        return self.gear_ratio(gear) * self.final_drive.ratio

    def table(self) -> list[tuple[str, Any, str]]:
        """(dotted name, value, description) for every field: the ``params`` table."""
        out = []
        for g in fields(self):
            grp = getattr(self, g.name)
            for f in fields(grp):
                out.append((f"{g.name}.{f.name}", getattr(grp, f.name), f.metadata.get("doc", "")))
        return out


@dataclass(frozen=True)
class SIView:
    """The SI values derived from a :class:`DrivelineParams`' unit-named fields.

    φ [rad] = φ_deg·π/180, ω [rad/s] = N_rpm·π/30 (:mod:`torqueshape.core.units`); the
    converter's capacity factor K = N/√T goes to (rad/s)/√(N·m) the same way.

    >>> si = DrivelineParams().si
    >>> round(si.transmission_half_gap, 5), round(si.final_drive_half_gap, 5)
    (0.08727, 0.03491)
    >>> from torqueshape.core.units import rpm_to_rad_s
    >>> round(si.full_load_torque_at(rpm_to_rad_s(2000.0)), 1)
    470.0
    """

    transmission_half_gap: float  # rad, flanks at ± this at the transmission's input side
    final_drive_half_gap: float  # rad, flanks at ± this at the final drive's output
    damper_clearance: float  # rad, lock-up damper travel before its stop, each side
    delay_crank_angle: float  # rad, the speed-dependent part of the engine's delay
    stall_k_factor: float  # (rad/s)/√(N·m), the converter's capacity factor at stall
    full_load_speed: tuple[float, ...]  # rad/s, the full-load curve's breakpoints
    full_load_torque: tuple[float, ...]  # N·m at those breakpoints

    @classmethod
    def of(cls, params: DrivelineParams) -> SIView:
        e, tc = params.engine, params.torque_converter
        return cls(
            transmission_half_gap=deg_to_rad(params.transmission.backlash_deg),
            final_drive_half_gap=deg_to_rad(params.final_drive.backlash_deg),
            damper_clearance=deg_to_rad(tc.damper_clearance_deg),
            delay_crank_angle=deg_to_rad(e.delay_crank_angle_deg),
            # the curve and K divide by 30/π (the plant's conversion from its first version),
            # which differs from ·π/30 in the last bit for some values; the golden outputs pin it
            stall_k_factor=tc.stall_k_factor_rpm_per_sqrt_nm / RPM_PER_RAD_S,
            full_load_speed=tuple(s / RPM_PER_RAD_S for s in e.full_load_speed_rpm),
            full_load_torque=e.full_load_torque,
        )

    def full_load_torque_at(self, engine_speed: float) -> float:
        """Full-load torque [N·m] at ``engine_speed`` [rad/s], linear between breakpoints and
        held beyond them."""
        return float(np.interp(engine_speed, self.full_load_speed, self.full_load_torque))




def validate_gear(gear: Any) -> int | str:
    """Return a canonical gear (1..10 or "R"), or raise naming the field ``gear``."""
    if isinstance(gear, str):
        if gear.strip().lower() in ("r", "reverse"):
            return REVERSE
        try:
            gear = int(gear)
        except ValueError:
            raise ParameterError("gear", gear, "1..10 or 'R' (reverse)") from None
    if isinstance(gear, bool) or not isinstance(gear, (int, float)) or not math.isfinite(gear):
        raise ParameterError("gear", gear, "1..10 or 'R' (reverse)")
    if gear == -1:
        return REVERSE
    if float(gear) != int(gear) or int(gear) not in FORWARD_GEARS:
        raise ParameterError("gear", gear, "1..10 or 'R' (reverse)")
    return int(gear)


def is_reverse(gear: int | str) -> bool:
    return validate_gear(gear) == REVERSE

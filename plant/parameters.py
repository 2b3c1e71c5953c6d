"""Driveline parameters: typed, grouped by component, SI units inside.

Every field is SI (kg·m², N·m/rad, N·m·s/rad, N·m, s, kg, m) unless its name carries the unit
(``backlash_deg``, ``full_load_speed_rpm``): those are the few values engineers read in degrees
or rpm, converted once in :func:`parameter_vector`. The default set is the Ford F-150 of the seed
report (5.0 L V8, 10R80, 3.55 axle, 275/65R18); ``docs/parameters.md`` gives the source or the
reasoning behind each number.

Validation happens at construction (``__post_init__``), so a wrong value fails here with a
:class:`ParameterError` naming the field, its value and the allowed range, never deep inside an
integrator.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import tomli_w

from plant.atomic import atomic_write_bytes
from plant.errors import ParameterError

# Gears are numbered 1..10 forward; reverse is named "R" (also accepted: "reverse", -1).
FORWARD_GEARS = tuple(range(1, 11))
REVERSE = "R"

_NONNEGATIVE = "[0, inf)"
_POSITIVE = "(0, inf)"


def _check_number(name: str, value: Any, allowed: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, value, f"a number in {allowed}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(name, value, f"a finite number in {allowed}")
    if allowed == _POSITIVE and not v > 0.0:
        raise ParameterError(name, value, _POSITIVE)
    if allowed == _NONNEGATIVE and not v >= 0.0:
        raise ParameterError(name, value, _NONNEGATIVE)
    return v


class _Validated:
    """Mixin: each float field declares its range in ``metadata['range']``; checked on build."""

    _group = ""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            rng = f.metadata.get("range")
            name = f"{self._group}.{f.name}" if self._group else f.name
            value = getattr(self, f.name)
            if rng is None:
                continue
            if rng == "curve":
                seq = tuple(value)
                if len(seq) < 2:
                    raise ParameterError(name, value, "a list of at least 2 numbers")
                for i, item in enumerate(seq):
                    _check_number(f"{name}[{i}]", item, "(-inf, inf)")
                object.__setattr__(self, f.name, tuple(float(v) for v in seq))
                continue
            if rng == "ratios":
                seq = tuple(value)
                if len(seq) != len(FORWARD_GEARS):
                    raise ParameterError(name, value, "a list of exactly 10 gear ratios")
                object.__setattr__(
                    self,
                    f.name,
                    tuple(_check_number(f"{name}[{i}]", r, _POSITIVE) for i, r in enumerate(seq)),
                )
                continue
            if rng == "bool":
                if not isinstance(value, bool):
                    raise ParameterError(name, value, "true or false")
                continue
            if isinstance(rng, tuple):
                lo, hi = rng
                v = _check_number(name, value, f"[{lo}, {hi}]")
                if not (lo <= v <= hi):
                    raise ParameterError(name, value, f"[{lo}, {hi}]")
                object.__setattr__(self, f.name, v)
                continue
            object.__setattr__(self, f.name, _check_number(name, value, rng))


def _pos(default: float, doc: str) -> Any:
    return field(default=default, metadata={"range": _POSITIVE, "doc": doc})


def _nonneg(default: float, doc: str) -> Any:
    return field(default=default, metadata={"range": _NONNEGATIVE, "doc": doc})


def _bounded(default: float, lo: float, hi: float, doc: str) -> Any:
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True)
class EngineParams(_Validated):
    """Engine torque actuator and crank-side inertia (seed eqs. 1-2)."""

    _group = "engine"
    inertia: float = _pos(0.25, "engine + flexplate + converter cover + impeller [kg·m²]")
    time_constant: float = _pos(0.08, "first-order torque lag (manifold filling) [s]")
    delay: float = _nonneg(0.05, "transport delay of the torque request (combustion) [s]")
    delay_crank_angle_deg: float = _nonneg(
        0.0, "extra speed-dependent delay, as crank angle: adds angle/engine speed [deg]"
    )
    motoring_torque: float = field(
        default=-10.0,
        metadata={"range": (-500.0, 0.0), "doc": "lowest delivered torque (motoring) [N·m]"},
    )
    full_load_speed_rpm: tuple[float, ...] = field(
        default=(600.0, 1000.0, 2000.0, 3000.0, 4500.0, 6000.0, 7000.0),
        metadata={"range": "curve", "doc": "full-load curve breakpoints [rpm]"},
    )
    full_load_torque: tuple[float, ...] = field(
        default=(250.0, 380.0, 470.0, 510.0, 542.0, 469.0, 380.0),
        metadata={"range": "curve", "doc": "full-load torque at the breakpoints [N·m]"},
    )

    def __post_init__(self) -> None:
        super().__post_init__()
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
class TorqueConverterParams(_Validated):
    """Hydraulic converter, lock-up clutch and lock-up damper (seed eqs. 3-9, Fig. 2.9)."""

    _group = "torque_converter"
    turbine_inertia: float = _pos(0.05, "turbine + transmission input shaft [kg·m²]")
    fluid_coupling: bool = field(
        default=True, metadata={"range": "bool", "doc": "include the hydraulic torque path"}
    )
    stall_k_factor_rpm_per_sqrt_nm: float = _pos(
        100.0, "capacity factor K = N_impeller/sqrt(T_impeller) at stall [rpm/sqrt(N·m)]"
    )
    stall_torque_ratio: float = field(
        default=2.0, metadata={"range": (1.0, 5.0), "doc": "torque ratio TR at stall [-]"}
    )
    coupling_speed_ratio: float = field(
        default=0.85,
        metadata={"range": (0.3, 0.99), "doc": "speed ratio where TR reaches 1 [-]"},
    )
    damper_stiffness: float = _pos(2500.0, "lock-up damper spring stiffness [N·m/rad]")
    damper_damping: float = _nonneg(5.0, "lock-up damper viscous damping [N·m·s/rad]")
    damper_clearance_deg: float = _nonneg(
        10.0, "damper travel before the stop (rotary clearance), each side [deg]"
    )
    damper_stop_stiffness: float = _nonneg(20000.0, "damper stop stiffness [N·m/rad]")
    hysteresis_torque: float = _nonneg(8.0, "damper friction hysteresis, half loop height [N·m]")
    hysteresis_stiffness: float = _nonneg(
        1500.0, "initial slope of the Dahl hysteresis loop [N·m/rad]"
    )


@dataclass(frozen=True)
class TransmissionParams(_Validated):
    """10R80 gear set with its backlash at the input side (seed eq. 11)."""

    _group = "transmission"
    ratios: tuple[float, ...] = field(
        default=(4.696, 2.985, 2.146, 1.769, 1.520, 1.275, 1.000, 0.854, 0.689, 0.636),
        metadata={"range": "ratios", "doc": "forward gear ratios, 1st..10th [-]"},
    )
    reverse_ratio: float = _pos(4.866, "reverse gear ratio (magnitude) [-]")
    input_inertia: float = _pos(0.03, "gear-node inertia on the input side [kg·m²]")
    output_inertia: float = _pos(0.04, "gear-node inertia at the output shaft [kg·m²]")
    backlash_deg: float = _nonneg(5.0, "half gap at the input side: flanks at ±backlash [deg]")
    stiffness: float = _pos(15000.0, "input shaft + mesh stiffness at the input [N·m/rad]")
    damping: float = _nonneg(2.0, "input shaft + mesh damping at the input [N·m·s/rad]")
    drag_torque: float = _nonneg(3.0, "spin loss, speed-independent part, at the input [N·m]")
    drag_damping: float = _nonneg(0.01, "spin loss, viscous part, at the input [N·m·s/rad]")


@dataclass(frozen=True)
class PropshaftParams(_Validated):
    """Propeller shaft as a damped torsional flexibility with inertia (seed eq. 12)."""

    _group = "propshaft"
    inertia: float = _pos(0.03, "propshaft (output half) + pinion [kg·m²]")
    stiffness: float = _pos(30000.0, "torsional stiffness [N·m/rad]")
    damping: float = _nonneg(5.0, "torsional damping [N·m·s/rad]")


@dataclass(frozen=True)
class FinalDriveParams(_Validated):
    """Axle: ratio, backlash at the output, locked differential (seed eqs. 13-15)."""

    _group = "final_drive"
    ratio: float = _pos(3.55, "axle ratio [-]")
    backlash_deg: float = _nonneg(2.0, "half gap at the output: flanks at ±backlash [deg]")
    stiffness: float = _pos(200000.0, "mesh/spline contact stiffness at the output [N·m/rad]")
    damping: float = _nonneg(20.0, "contact damping at the output [N·m·s/rad]")
    output_inertia: float = _pos(0.15, "ring gear + differential case + side gears [kg·m²]")
    bearing_damping: float = _nonneg(0.02, "pinion bearing viscous loss [N·m·s/rad]")


@dataclass(frozen=True)
class DriveshaftParams(_Validated):
    """Two axle half-shafts, each a damped torsional flexibility (seed eq. 16)."""

    _group = "driveshaft"
    stiffness_left: float = _pos(18500.0, "left half-shaft stiffness [N·m/rad]")
    stiffness_right: float = _pos(18500.0, "right half-shaft stiffness [N·m/rad]")
    damping: float = _nonneg(30.0, "half-shaft damping, each [N·m·s/rad]")
    hub_inertia: float = _pos(1.0, "hub + rotor + rim, each side [kg·m²]")


@dataclass(frozen=True)
class TireParams(_Validated):
    """Tires as torsional spring-dampers between hub and road (seed eq. 17)."""

    _group = "tire"
    stiffness: float = _pos(100000.0, "torsional (carcass) stiffness, each [N·m/rad]")
    damping: float = _nonneg(200.0, "torsional damping, each [N·m·s/rad]")
    tread_inertia: float = _pos(1.5, "tread + belt inertia, each, moves with the road [kg·m²]")
    rolling_radius: float = _pos(0.386, "effective rolling radius [m]")


@dataclass(frozen=True)
class VehicleParams(_Validated):
    """Longitudinal vehicle and road load (seed eqs. 18-22)."""

    _group = "vehicle"
    mass: float = _pos(2400.0, "vehicle mass [kg]")
    rolling_resistance: float = _nonneg(0.010, "rolling coefficient a in m·g·(a + b·v²) [-]")
    rolling_resistance_quadratic: float = _nonneg(
        4.0e-6, "rolling coefficient b in m·g·(a + b·v²) [s²/m²]"
    )
    drag_coefficient: float = _nonneg(0.40, "aerodynamic drag coefficient Cd [-]")
    frontal_area: float = _pos(3.4, "frontal area [m²]")
    air_density: float = _pos(1.2, "air density [kg/m³]")
    gravity: float = _pos(9.81, "gravitational acceleration [m/s²]")


@dataclass(frozen=True)
class DrivelineParams:
    """The full parameter set, one field per component group."""

    engine: EngineParams = field(default_factory=EngineParams)
    torque_converter: TorqueConverterParams = field(default_factory=TorqueConverterParams)
    transmission: TransmissionParams = field(default_factory=TransmissionParams)
    propshaft: PropshaftParams = field(default_factory=PropshaftParams)
    final_drive: FinalDriveParams = field(default_factory=FinalDriveParams)
    driveshaft: DriveshaftParams = field(default_factory=DriveshaftParams)
    tire: TireParams = field(default_factory=TireParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DrivelineParams:
        """Build from nested ``{group: {field: value}}``; unknown names are errors."""
        if not isinstance(data, dict):
            raise ParameterError("<root>", data, "a table of component groups")
        groups = {f.name: f.type for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for gname, gdata in data.items():
            if gname not in groups:
                raise ParameterError(gname, gdata, f"one of the groups {sorted(groups)}")
            gcls = _GROUP_CLASSES[gname]
            if not isinstance(gdata, dict):
                raise ParameterError(gname, gdata, "a table of fields")
            known = {f.name for f in fields(gcls)}
            for k in gdata:
                if k not in known:
                    raise ParameterError(f"{gname}.{k}", gdata[k], f"one of {sorted(known)}")
            kwargs[gname] = gcls(**gdata)
        return cls(**kwargs)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for g in fields(self):
            grp = getattr(self, g.name)
            out[g.name] = {
                f.name: (list(v) if isinstance(v := getattr(grp, f.name), tuple) else v)
                for f in fields(grp)
            }
        return out

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> DrivelineParams:
        """Read a TOML file of ``[group]`` tables; missing fields keep their defaults."""
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(str(path), "<file>", f"valid TOML ({exc})") from None
        return cls.from_dict(data)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write every field to TOML, atomically (temp file, then rename)."""
        atomic_write_bytes(Path(path), tomli_w.dumps(self.to_dict()).encode())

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
    def gear_ratio(self, gear: int | str) -> float:
        """Signed transmission ratio ω_in/ω_out of ``gear`` (1..10, or "R": negative)."""
        g = validate_gear(gear)
        if g == REVERSE:
            return -self.transmission.reverse_ratio
        return self.transmission.ratios[g - 1]

    def rows(self) -> list[tuple[str, Any, str]]:
        """(dotted name, value, description) for every field: the ``params`` table."""
        out = []
        for g in fields(self):
            grp = getattr(self, g.name)
            for f in fields(grp):
                out.append((f"{g.name}.{f.name}", getattr(grp, f.name), f.metadata.get("doc", "")))
        return out


_GROUP_CLASSES = {
    "engine": EngineParams,
    "torque_converter": TorqueConverterParams,
    "transmission": TransmissionParams,
    "propshaft": PropshaftParams,
    "final_drive": FinalDriveParams,
    "driveshaft": DriveshaftParams,
    "tire": TireParams,
    "vehicle": VehicleParams,
}


def validate_gear(gear: Any) -> int | str:
    """Return a canonical gear (1..10 or "R"), or raise naming the field ``gear``."""
    if isinstance(gear, str):
        if gear.strip().lower() in ("r", "reverse"):
            return REVERSE
        try:
            gear = int(gear)
        except ValueError:
            raise ParameterError("gear", gear, "1..10 or 'R' (reverse)") from None
    if isinstance(gear, bool) or not isinstance(gear, (int, float)):
        raise ParameterError("gear", gear, "1..10 or 'R' (reverse)")
    if gear == -1:
        return REVERSE
    if float(gear) != int(gear) or int(gear) not in FORWARD_GEARS:
        raise ParameterError("gear", gear, "1..10 or 'R' (reverse)")
    return int(gear)


def is_reverse(gear: int | str) -> bool:
    return validate_gear(gear) == REVERSE

"""Scenario files: a manoeuvre in a small TOML file, validated on load (the public contract).

```toml
name = "tip-in-traversal-500"
description = "..."
gear = 5
duration_s = 4.0
[initial]
engine_speed_rpm = 2090      # the pre-loaded steady state is solved from these
contact = "negative"         # "positive" or "negative" flank for both backlashes
[request]                    # engine torque request, piecewise linear: [time_s, torque_nm]
points = [[0.0, -30.0], [1.0, -30.0], [1.5, 220.0], [4.0, 220.0]]
[tcc]
capacity_nm = 700.0          # constant, or points = [[t, capacity], ...]
[road]
grade_percent = 0.0
wind_mps = 0.0
[parameters]                 # optional: any plant parameter by dotted name
"final_drive.backlash_deg" = 3.0
[metrics]                    # optional: evaluation window
start_s = 1.0
end_s = 4.0
```

Every problem is a :class:`ScenarioError` naming the key and the reason; nothing is simulated
before the whole file has passed.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from torqueshape.core.errors import ParameterError
from torqueshape.core.tomlfile import TomlFileError, load_toml_file
from torqueshape.core.units import rpm_to_rad_s
from torqueshape.plant.parameters import DrivelineParams, validate_gear
from torqueshape.plant.sensors import SensorSettings
from torqueshape.plant.simulate import PiecewiseLinear

__all__ = [
    "LIBRARY_DIR",
    "SCENARIO_DIR",
    "Scenario",
    "ScenarioError",
    "library_scenarios",
    "load_scenario",
    "scenario_by_name",
    "scenario_from_dict",
    "scenario_to_dict",
    "seed_scenarios",
    "sensors_setting",
]

SCENARIO_DIR = Path(__file__).parent / "scenarios"
LIBRARY_DIR = SCENARIO_DIR / "library"

_ALLOWED = {
    "": {"name", "description", "gear", "duration_s", "initial", "request", "tcc", "road",
         "parameters", "metrics", "sensors", "controller"},
    "controller": {"parameters"},
    "initial": {"engine_speed_rpm", "contact"},
    "request": {"points"},
    "tcc": {"capacity_nm", "points"},
    "road": {"grade_percent", "wind_mps"},
    "metrics": {"start_s", "end_s"},
}
_REQUIRED = {"": ("name", "gear", "duration_s", "initial", "request"),
             "initial": ("engine_speed_rpm", "contact"), "request": ("points",)}


class ScenarioError(ValueError):
    """A scenario file problem: ``key`` (dotted) and ``reason``; ``source`` is the file."""

    def __init__(self, key: str, reason: str, source: str = "") -> None:
        self.key, self.reason, self.source = key, reason, source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}'{key}': {reason}")


@dataclass(frozen=True)
class Scenario:
    """A validated manoeuvre. Times in s, torques in N·m, speeds in rad/s inside."""

    name: str
    gear: int | str
    duration: float
    engine_speed: float  # rad/s
    contact: str
    request_points: tuple[tuple[float, float], ...]
    tcc_points: tuple[tuple[float, float], ...]
    grade_percent: float = 0.0
    wind_speed: float = 0.0
    description: str = ""
    parameter_overrides: dict[str, Any] = field(default_factory=dict)
    metrics_window: tuple[float, float] | None = None
    source: str = ""
    # what a non-oracle controller reads ([sensors]; None: the harness's own setting)
    sensors: SensorSettings | None = None
    # the controllers' own model: the F-150 with [controller.parameters], never the truck's
    controller_overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def engine_speed_rpm(self) -> float:
        return self.engine_speed * 30.0 / math.pi

    def request(self) -> PiecewiseLinear:
        return PiecewiseLinear(self.request_points, "request.points")

    def tcc_capacity(self) -> PiecewiseLinear:
        return PiecewiseLinear(self.tcc_points, "tcc.points")

    def params(self, base: DrivelineParams | None = None) -> DrivelineParams:
        """The truck: ``base`` (default: the F-150) with this scenario's ``[parameters]``; the
        default one is built once per scenario and shared by every layer that asks."""
        if base is None:
            return self._default_params
        return base.with_overrides(self.parameter_overrides)

    @functools.cached_property
    def _default_params(self) -> DrivelineParams:
        return DrivelineParams().with_overrides(self.parameter_overrides)

    def controller_params(self) -> DrivelineParams:
        """The controllers' nominal model: the F-150 with ``[controller.parameters]`` (or
        :meth:`with_controller_model`'s set). The truck's ``[parameters]`` do not reach it: a
        controller knows its own model, not the truck it is on."""
        return self._controller_params

    @functools.cached_property
    def _controller_params(self) -> DrivelineParams:
        return DrivelineParams().with_overrides(self.controller_overrides)

    def with_controller_model(self, base: DrivelineParams) -> Scenario:
        """The same scenario with the controllers' model on another base set (the scenario's
        own ``[controller.parameters]`` still win)."""
        return _replace(self, controller_overrides=_flat(base) | self.controller_overrides)

    def with_model(self, model: DrivelineParams) -> Scenario:
        """The same scenario with exactly ``model`` as the controllers' own model (its
        ``[controller.parameters]`` replaced), the truck left as it is."""
        return _replace(self, controller_overrides=_flat(model))

    def request_change_time(self) -> float:
        """First time the request leaves its initial value [s]."""
        t, v = np.array(self.request_points).T
        moved = np.flatnonzero(np.abs(v - v[0]) > 1e-12)
        return float(t[moved[0] - 1]) if moved.size else 0.0

    def final_change_time(self) -> float:
        """Where the request's last monotone run of change begins [s]: the last tip of a pedal
        tap or of a series of tip-ins; :meth:`request_change_time` when it changes once."""
        t, v = np.array(self.request_points).T
        steps = np.sign(np.diff(v))  # per segment: +1 rising, −1 falling, 0 held
        moving = np.flatnonzero(steps != 0)
        if not moving.size:
            return 0.0
        against = np.flatnonzero(steps == -steps[moving[-1]])
        after = moving[moving > against[-1]] if against.size else moving
        return float(t[after[0]])

    def with_parameters(self, base: DrivelineParams) -> Scenario:
        """The same scenario on another base parameter set (its own overrides still win)."""
        return _replace(self, parameter_overrides=_flat(base) | self.parameter_overrides)

    def with_truck(self, truck: DrivelineParams) -> Scenario:
        """The same scenario on exactly ``truck`` (its own overrides replaced)."""
        return _replace(self, parameter_overrides=_flat(truck))

    def with_request(self, points, name: str | None = None) -> Scenario:
        """The same scenario with another request (validated like a file's)."""
        pts = _points(points, "request.points", self.source, self.duration)
        return _replace(self, request_points=pts, name=name or self.name)


def sensors_setting(value: str) -> SensorSettings:
    """``--sensors``: ``ideal``, ``production`` or a TOML file of sensor settings (its
    ``[sensors]`` table, or the fields at its top level); a bad one is a ParameterError."""
    from torqueshape.core.settings import read_toml

    if value == "ideal":
        return SensorSettings.ideal()
    if value == "production":
        return SensorSettings.production()
    table = read_toml(value)
    return SensorSettings.from_dict(table.get("sensors", table))


def _flat(params: DrivelineParams) -> dict[str, Any]:
    """Every parameter as a ``"group.field"`` override."""
    return {f"{g}.{k}": v for g, fields_ in params.to_dict().items() for k, v in fields_.items()}


def _replace(s: Scenario, **kw: Any) -> Scenario:
    from dataclasses import replace

    return replace(s, **kw)


def _number(value: Any, key: str, source: str, lo: float = -math.inf, hi: float = math.inf,
            open_lo: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(key, f"expected a number, got {value!r}", source)
    v = float(value)
    if not math.isfinite(v):
        raise ScenarioError(key, f"must be finite, got {value!r}", source)
    if v < lo or v > hi or (open_lo and v == lo):
        lb = "(" if open_lo else "["
        raise ScenarioError(key, f"{v:g} is outside {lb}{lo:g}, {hi:g}]", source)
    return v


def _points(value: Any, key: str, source: str, duration: float) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(key, "expected a non-empty list of [time_s, value] pairs", source)
    pts = []
    for i, pair in enumerate(value):
        if not isinstance(pair, list) or len(pair) != 2:
            raise ScenarioError(f"{key}[{i}]", f"expected [time_s, value], got {pair!r}", source)
        t = _number(pair[0], f"{key}[{i}][0]", source, 0.0, duration)
        v = _number(pair[1], f"{key}[{i}][1]", source, -1e5, 1e5)
        if pts and t < pts[-1][0]:
            raise ScenarioError(
                f"{key}[{i}]", f"time {t:g} s goes back from {pts[-1][0]:g} s: times must not "
                "decrease", source)
        pts.append((t, v))
    return tuple(pts)


def _check_keys(table: dict, section: str, source: str) -> None:
    allowed = _ALLOWED[section]
    for k in table:
        if k not in allowed:
            key = f"{section}.{k}" if section else k
            raise ScenarioError(key, f"unknown key; allowed: {', '.join(sorted(allowed))}", source)
    for k in _REQUIRED.get(section, ()):
        if k not in table:
            key = f"{section}.{k}" if section else k
            raise ScenarioError(key, "missing required key", source)


def _section(data: dict, name: str, source: str) -> dict:
    sec = data.get(name, {})
    if not isinstance(sec, dict):
        raise ScenarioError(name, "expected a table", source)
    _check_keys(sec, name, source)
    return sec


def scenario_from_dict(data: dict[str, Any], source: str = "") -> Scenario:
    """Validate a parsed scenario table; raise :class:`ScenarioError` on the first problem."""
    if not isinstance(data, dict):
        raise ScenarioError("<root>", "expected a table", source)
    _check_keys(data, "", source)
    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError("name", "expected a non-empty string", source)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError("description", "expected a string", source)
    try:
        gear = validate_gear(data["gear"])
    except ParameterError:
        raise ScenarioError("gear", f"{data['gear']!r} is not a gear: use 1..10 or 'R'",
                            source) from None
    duration = _number(data["duration_s"], "duration_s", source, 0.0, 600.0, open_lo=True)
    initial = _section(data, "initial", source)
    rpm = _number(initial["engine_speed_rpm"], "initial.engine_speed_rpm", source, 300.0, 7000.0)
    contact = initial["contact"]
    if contact not in ("positive", "negative"):
        raise ScenarioError("initial.contact", f"{contact!r}: use 'positive' or 'negative'", source)
    request = _section(data, "request", source)
    req = _points(request["points"], "request.points", source, duration)
    tcc = _section(data, "tcc", source)
    if "capacity_nm" in tcc and "points" in tcc:
        raise ScenarioError("tcc", "give either capacity_nm or points, not both", source)
    if "points" in tcc:
        tcc_pts = _points(tcc["points"], "tcc.points", source, duration)
        if min(v for _, v in tcc_pts) < 0:
            raise ScenarioError("tcc.points", "capacities must be ≥ 0 N·m", source)
    else:
        cap = _number(tcc.get("capacity_nm", 700.0), "tcc.capacity_nm", source, 0.0, 1e5)
        tcc_pts = ((0.0, cap),)
    road = _section(data, "road", source)
    grade = _number(road.get("grade_percent", 0.0), "road.grade_percent", source, -30.0, 30.0)
    wind = _number(road.get("wind_mps", 0.0), "road.wind_mps", source, -50.0, 50.0)
    overrides = _overrides(data.get("parameters", {}), "parameters", source)
    window = None
    if "metrics" in data:
        met = _section(data, "metrics", source)
        start = _number(met.get("start_s", 0.0), "metrics.start_s", source, 0.0, duration)
        end = _number(met.get("end_s", duration), "metrics.end_s", source, 0.0, duration)
        if end <= start:
            raise ScenarioError("metrics.end_s",
                                f"{end:g} s must be after metrics.start_s = {start:g} s", source)
        window = (start, end)
    return Scenario(
        name=name.strip(), gear=gear, duration=duration, engine_speed=rpm_to_rad_s(rpm),
        contact=contact, request_points=req, tcc_points=tcc_pts, grade_percent=grade,
        wind_speed=wind, description=description, parameter_overrides=dict(overrides),
        metrics_window=window, source=source, sensors=_sensors(data, source),
        controller_overrides=_overrides(_section(data, "controller", source).get(
            "parameters", {}), "controller.parameters", source),
    )


def _toml_value(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """``s`` as a scenario file's table (:func:`scenario_from_dict` reads it back): a sweep's
    run, re-runnable alone with ``torqueshape compare``."""
    out: dict[str, Any] = {
        "name": s.name, "description": s.description, "gear": s.gear, "duration_s": s.duration,
        "initial": {"engine_speed_rpm": s.engine_speed_rpm, "contact": s.contact},
        "request": {"points": [list(p) for p in s.request_points]},
        "tcc": {"points": [list(p) for p in s.tcc_points]},
        "road": {"grade_percent": s.grade_percent, "wind_mps": s.wind_speed}}
    if s.parameter_overrides:
        out["parameters"] = {k: _toml_value(v) for k, v in s.parameter_overrides.items()}
    if s.metrics_window is not None:
        out["metrics"] = {"start_s": s.metrics_window[0], "end_s": s.metrics_window[1]}
    if s.sensors is not None:
        out["sensors"] = s.sensors.to_dict()
    if s.controller_overrides:
        out["controller"] = {"parameters": {k: _toml_value(v)
                                            for k, v in s.controller_overrides.items()}}
    return out


def _overrides(table: Any, key: str, source: str) -> dict[str, Any]:
    """A ``"group.field" = value`` table, each checked against the parameter set."""
    if not isinstance(table, dict):
        raise ScenarioError(key, "expected a table of \"group.field\" = value", source)
    try:
        DrivelineParams().with_overrides(table)
    except ParameterError as exc:
        raise ScenarioError(f'{key}."{exc.field}"',
                            f"{exc.value!r} is invalid: expected {exc.allowed}", source) from None
    return dict(table)


def _sensors(data: dict, source: str) -> SensorSettings | None:
    """The ``[sensors]`` table, validated (None without one)."""
    if "sensors" not in data:
        return None
    try:
        return SensorSettings.from_dict(data["sensors"])
    except ParameterError as exc:
        raise ScenarioError(exc.field, f"{exc.value!r} is invalid: expected {exc.allowed}",
                            source) from None


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read and validate a scenario file."""
    source = str(path)
    try:
        data = load_toml_file(path)
    except TomlFileError as exc:
        raise ScenarioError("<file>", exc.reason, source) from None
    return scenario_from_dict(data, source)


def seed_scenarios() -> list[Scenario]:
    """The seven runs of the seed report's Chapter 3, as shipped."""
    return [load_scenario(p) for p in sorted(SCENARIO_DIR.glob("seed-*.toml"))]


def library_scenarios() -> list[Scenario]:
    """The scenario library (``scenarios/library/``): tip-outs in 3rd and 8th, a pedal tap,
    three tip-ins in a row, a towing truck, a slipping lock-up clutch."""
    return [load_scenario(p) for p in sorted(LIBRARY_DIR.glob("*.toml"))]


def scenario_by_name(name: str) -> Scenario:
    """A shipped scenario (the seed's, ours, the library's) by its ``name`` or file stem."""
    for p in [*sorted(SCENARIO_DIR.glob("*.toml")), *sorted(LIBRARY_DIR.glob("*.toml"))]:
        s = load_scenario(p)
        if s.name == name or p.stem == name:
            return s
    raise ScenarioError("<name>", f"no shipped scenario named {name!r}")

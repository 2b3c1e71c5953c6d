"""One sweep point on a truck: the factors applied to a scenario, and its closed-loop runs.

:func:`point_scenario` applies a point's factor values to a scenario:

- ``plant.G.F[i]``: the truck's parameter (×nominal for a ``scale`` factor);
- ``model.G.F[i]``: the controllers' own nominal model, the truck left as it is;
- ``sensors.PATH``: one sensor setting (the noise seed is the point's unless a factor sets it);
- ``scenario.gear``, ``grade_percent``, ``wind_mps``, ``engine_speed_rpm`` (rpm),
  ``tcc_capacity_nm`` (a constant lock-up capacity) and, on a request that changes once,
  ``ramp_rate_nm_s`` and ``final_torque_nm``: the ramp from the held value at its start time to
  the final torque at that rate (N·m/s), held to the end.

Every value is validated as a parameter file or scenario file is (a ParameterError naming the
field and its range). :func:`evaluate_unit` runs every controller on one point's truck (the
ideal lash-free truck and the reference computed once for them all) and gives one row per
controller: the run id, the factor values, every metric, ``stalled``, ``fallbacks``,
``failed`` with its ``error``, the seeds, the toolkit version and the run's wall time
(``run_time_s``, the one column that differs between identical sweeps).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, replace
from typing import Any

from torqueshape.core.errors import ParameterError
from torqueshape.experiments.scenario import Scenario, sensors_setting
from torqueshape.plant.parameters import DrivelineParams, validate_gear
from torqueshape.plant.sensors import SensorSettings

__all__ = ["TIMING_COLUMNS", "Unit", "evaluate_unit", "ishigami", "point_scenario", "run_id",
           "run_row"]

#: Columns that measure the machine, not the truck: left out when two sweeps are compared.
TIMING_COLUMNS = ("run_time_s",)
_INDEXED = re.compile(r"^([a-z_]+)\.([a-z_]+)(?:\[(\d+)\])?$")
_SCENARIO_RANGES = {"grade_percent": (-30.0, 30.0), "wind_mps": (-50.0, 50.0),
                    "engine_speed_rpm": (300.0, 7000.0), "tcc_capacity_nm": (0.0, 1e5),
                    "ramp_rate_nm_s": (1.0, 1e5), "final_torque_nm": (-1e4, 1e4)}


def _param(params: DrivelineParams, dotted: str, value: float, relative: bool,
           name: str) -> DrivelineParams:
    """``params`` with ``group.field[i]`` set to ``value`` (× its nominal when relative)."""
    m = _INDEXED.match(dotted)
    if m is None:
        raise ParameterError(name, value, "GROUP.FIELD or GROUP.FIELD[i]")
    group, fname, index = m.group(1), m.group(2), m.group(3)
    try:
        current = getattr(getattr(params, group), fname)
    except AttributeError:
        raise ParameterError(name, value, "a parameter of the plant (torqueshape params)") from None
    if isinstance(current, bool) or not isinstance(current, (int, float, tuple)):
        raise ParameterError(name, value, "a numeric parameter")
    if index is not None:
        if not isinstance(current, tuple) or int(index) >= len(current):
            n = len(current) if isinstance(current, tuple) else 0
            raise ParameterError(name, value, f"an index in [0, {n - 1}] of a list parameter")
        i = int(index)
        new = list(current)
        new[i] = current[i] * value if relative else value
        return params.with_overrides({f"{group}.{fname}": tuple(new)})
    if isinstance(current, tuple):
        raise ParameterError(name, value, f"an index: {dotted}[i]")
    return params.with_overrides({f"{group}.{fname}": current * value if relative else value})


def _sensors(base: SensorSettings, items: dict[str, Any], seed: int) -> SensorSettings:
    table = base.to_dict() | {"seed": seed}
    for path, value in items.items():
        node, keys = table, path.split(".")
        for k in keys[:-1]:
            if not isinstance(node.get(k), dict):
                raise ParameterError(f"sensors.{path}", value, "a sensor setting's path")
            node = node[k]
        if keys[-1] not in node or isinstance(node[keys[-1]], dict):
            raise ParameterError(f"sensors.{path}", value, "a sensor setting's path")
        node[keys[-1]] = value
    return SensorSettings.from_dict(table)


def _ramp(s: Scenario, rate: float | None, final: float | None) -> Scenario:
    """The request as one ramp from the held value at its start to ``final`` at ``rate``."""
    if s.final_change_time() != s.request_change_time():
        raise ParameterError("scenario.ramp_rate_nm_s", rate,
                             f"a scenario whose request changes once ({s.name}'s does not)")
    t, v = zip(*s.request_points, strict=True)
    t0, v0 = s.request_change_time(), v[0]
    reached = next(ti for ti, vi in zip(t, v, strict=True) if ti > t0 and vi == v[-1])
    rate = rate if rate is not None else abs(v[-1] - v0) / max(reached - t0, 1e-9)
    final = v[-1] if final is None else final
    end = t0 + abs(final - v0) / rate
    if end > s.duration:
        raise ParameterError("scenario.ramp_rate_nm_s", rate,
                             f"a ramp that ends within duration_s = {s.duration:g} s "
                             f"(this one ends at {end:g} s)")
    return s.with_request([[0.0, v0], [t0, v0], [end, final], [s.duration, final]])


def _scenario_fields(s: Scenario, items: dict[str, Any]) -> Scenario:
    for name, value in items.items():
        if name == "gear":
            s = replace(s, gear=validate_gear(value))
            continue
        lo, hi = _SCENARIO_RANGES[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                lo <= value <= hi):
            raise ParameterError(f"scenario.{name}", value, f"a number in [{lo:g}, {hi:g}]")
        if name == "grade_percent":
            s = replace(s, grade_percent=float(value))
        elif name == "wind_mps":
            s = replace(s, wind_speed=float(value))
        elif name == "engine_speed_rpm":
            s = replace(s, engine_speed=float(value) * math.pi / 30.0)
        elif name == "tcc_capacity_nm":
            s = replace(s, tcc_points=((0.0, float(value)),))
    if "ramp_rate_nm_s" in items or "final_torque_nm" in items:
        s = _ramp(s, items.get("ramp_rate_nm_s"), items.get("final_torque_nm"))
    return s


def point_scenario(base: Scenario, factors, values: dict[str, Any], sensors: str,
                   sensor_seed: int, draw=None) -> Scenario:
    """``base`` with ``values`` (factor name → value) applied (module docstring); ``draw``
    (a :class:`~torqueshape.experiments.draws.Draw`) first, when the design is ``draws``."""
    by_name = {f.name: f for f in factors}
    groups: dict[str, dict[str, Any]] = {"plant": {}, "model": {}, "sensors": {}, "scenario": {}}
    for name, value in values.items():
        ns, _, rest = name.partition(".")
        groups[ns][rest] = value
    s = draw.apply(base) if draw is not None else replace(
        base, sensors=_sensors(sensors_setting(sensors), {}, sensor_seed))
    if groups["plant"]:
        truck = s.params()
        for rest, v in groups["plant"].items():
            truck = _param(truck, rest, v, by_name[f"plant.{rest}"].relative, f"plant.{rest}")
        s = s.with_truck(truck)
    if groups["model"]:
        model = s.controller_params()
        for rest, v in groups["model"].items():
            model = _param(model, rest, v, by_name[f"model.{rest}"].relative, f"model.{rest}")
        s = s.with_model(model)
    if groups["sensors"]:
        s = replace(s, sensors=_sensors(s.sensors, groups["sensors"], s.sensors.seed))
    return _scenario_fields(s, groups["scenario"])


@dataclass(frozen=True)
class Unit:
    """What a worker needs for one point on one scenario: everything by value."""

    stage: str
    point: int
    scenario_index: int
    scenario: Scenario
    values: dict[str, Any]
    controllers: tuple[str, ...]
    factors: tuple
    sensors: str
    seed: int
    evaluate: str = "closed-loop"
    draw: Any = None  # a Draw, for the draws design
    version: str = ""

    @property
    def sensor_seed(self) -> int:
        stage = 0 if self.stage == "main" else 1
        return int((self.seed * 1_000_003 + stage * 100_000_007 + self.point) % 2**32)


def run_id(stage: str, point: int, scenario_index: int, controller: str) -> str:
    """A run's identity in the sweep (its row's key in the journal and the table)."""
    return f"{stage}:{point:06d}:{scenario_index}:{controller}"


def ishigami(x1: float, x2: float, x3: float, a: float = 7.0, b: float = 0.1) -> float:
    """y = sin x1 + a·sin² x2 + b·x3⁴·sin x1 (Ishigami & Homma 1990), on [−π, π]³."""
    return math.sin(x1) + a * math.sin(x2) ** 2 + b * x3**4 * math.sin(x1)


def run_row(unit: Unit, controller: str) -> dict[str, Any]:
    """The columns of ``controller``'s row on ``unit`` before it runs: its id, the factors,
    the seeds, the version."""
    return {"run_id": run_id(unit.stage, unit.point, unit.scenario_index, controller),
            "stage": unit.stage, "point": unit.point,
            "scenario": unit.scenario.name if unit.scenario else "", "controller": controller,
            **unit.values, **(_draw_columns(unit.draw) if unit.draw is not None else {}),
            "seed": unit.seed, "sensor_seed": unit.sensor_seed, "version": unit.version}


def _draw_columns(draw) -> dict[str, Any]:
    return {"draw": draw.index, **{f"draw.{k}": v for k, v in draw.factors.items()}}


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _closed_loop_rows(unit: Unit) -> list[dict[str, Any]]:
    from torqueshape.controllers import registry
    from torqueshape.experiments.closed_loop import run_closed_loop
    from torqueshape.experiments.compare import metrics_row, reference_acceleration
    from torqueshape.experiments.deviation import ideal_reference

    start = time.perf_counter()
    rows = [run_row(unit, c) for c in unit.controllers]
    try:
        s = point_scenario(unit.scenario, unit.factors, unit.values, unit.sensors,
                           unit.sensor_seed, unit.draw)
        ideal = ideal_reference(s)
        ref = reference_acceleration(s, slipping=ideal.window.final)
    except Exception as exc:  # the truck itself cannot be run: every controller's row fails
        elapsed = (time.perf_counter() - start) / len(rows)
        return [r | {"failed": True, "error": _why(exc), "run_time_s": elapsed} for r in rows]
    share = (time.perf_counter() - start) / len(rows)  # the ideal truck, shared by them all
    for row, name in zip(rows, unit.controllers, strict=True):
        t = time.perf_counter()
        try:
            res = run_closed_loop(s, registry.make(name))
            row.update(metrics_row(res, ref, ideal=ideal).metrics, failed=False, error="")
        except Exception as exc:  # one failed run must not lose the others
            row.update(failed=True, error=_why(exc))
        row["run_time_s"] = share + time.perf_counter() - t
    return rows


def evaluate_unit(unit: Unit) -> list[dict[str, Any]]:
    """One row per controller of ``unit`` (module docstring). Never raises for a run's own
    failure: the row has ``failed = True`` and the error."""
    if unit.evaluate == "ishigami":
        t = time.perf_counter()
        row = run_row(unit, "ishigami")
        try:
            row |= {"y": ishigami(*(unit.values[k] for k in ("x1", "x2", "x3"))),
                    "failed": False, "error": ""}
        except Exception as exc:
            row |= {"failed": True, "error": _why(exc)}
        return [row | {"run_time_s": time.perf_counter() - t}]
    return _closed_loop_rows(unit)

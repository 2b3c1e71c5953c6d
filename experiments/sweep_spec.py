"""Sweep specifications: a parameter study in one TOML file, validated on load.

An example, every kind of factor once::

    name = "smoke"
    scenarios = ["tip-in-traversal-500"]   # shipped names, or files (relative to this file)
    controllers = ["none", "mpc"]
    seed = 2026
    sensors = "production"                 # ideal | production | FILE.toml (default production)

    [design]
    method = "lhs"          # grid | lhs | sobol | saltelli | morris | draws
    samples = 4             # grid: levels per continuous factor; lhs, sobol: points;
                            # saltelli: N (N·(k+2) points); morris: trajectories (r·(k+1));
                            # draws: trucks of the Monte Carlo draw generator
    morris_levels = 4       # morris: grid levels p

    [design.refine]         # optional, after a morris screen: Sobol on the most influential
    method = "saltelli"
    samples = 256
    keep = 6
    metrics = ["clunk_rad_s", "shuffle_dev_p2p_m_s2"]

    [factors]               # each: range = [lo, hi] | scale = [lo, hi] (× nominal) | levels = [...]
    "plant.transmission.backlash_deg" = { scale = [0.7, 1.3] }
    "plant.transmission.ratios[4]" = { range = [1.4, 1.6] }
    "model.vehicle.mass" = { scale = [0.9, 1.1] }        # the controllers' own model (mismatch)
    "sensors.torque.noise_nm" = { range = [0.5, 2.0] }
    "scenario.gear" = { levels = [3, 5, 8] }             # discrete: crossed with the design
    "scenario.ramp_rate_nm_s" = { range = [250, 1000] }


Factor names: ``plant.GROUP.FIELD[i]`` (the truck), ``model.GROUP.FIELD[i]`` (the controllers'
nominal model), ``sensors.PATH`` (a sensor setting), and the scenario's ``gear``,
``grade_percent``, ``wind_mps``, ``engine_speed_rpm``, ``tcc_capacity_nm`` and, for a scenario
whose request is one ramp, ``ramp_rate_nm_s`` and ``final_torque_nm``. Each factor's extreme
values are applied to every scenario at load, so a value the toolkit refuses is refused here,
naming ``factors."NAME"`` and what is allowed. ``evaluate = "ishigami"`` replaces the closed
loop with the Ishigami function of factors ``x1``, ``x2``, ``x3`` (the analytic check of the
sensitivity path). Every problem is a :class:`SweepSpecError`.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torqueshape.core.errors import OperatingPointError, ParameterError
from torqueshape.core.tomlfile import TomlFileError, load_toml_file
from torqueshape.experiments.scenario import Scenario, ScenarioError

__all__ = [
    "DESIGNS",
    "SCENARIO_FACTORS",
    "Design",
    "Factor",
    "Refine",
    "SweepSpec",
    "SweepSpecError",
    "load_sweep_spec",
    "sweep_spec_from_dict",
]

DESIGNS = ("grid", "lhs", "sobol", "saltelli", "morris", "draws")
#: The scenario's own fields a factor may set, and each one's unit as it appears in files.
SCENARIO_FACTORS = ("gear", "grade_percent", "wind_mps", "engine_speed_rpm", "tcc_capacity_nm",
                    "ramp_rate_nm_s", "final_torque_nm")
ISHIGAMI_FACTORS = ("x1", "x2", "x3")
_KEYS = {"name", "description", "scenarios", "controllers", "seed", "sensors", "design",
         "factors", "evaluate"}
_DESIGN_KEYS = {"method", "samples", "morris_levels", "refine"}
_REFINE_KEYS = {"method", "samples", "keep", "metrics"}
_FACTOR_KEYS = ("range", "scale", "levels")
_NAME = re.compile(r"^(plant|model)\.[a-z_]+\.[a-z_]+(\[\d+\])?$|^sensors(\.[a-z_]+)+$|"
                   r"^scenario\.[a-z_]+$|^x[123]$")
MAX_RUNS = 1_000_000


class SweepSpecError(ValueError):
    """A sweep-spec problem: ``key`` (dotted) and ``reason``; ``source`` is the file."""

    def __init__(self, key: str, reason: str, source: str = "") -> None:
        self.key, self.reason, self.source = key, reason, source
        super().__init__(f"{source + ': ' if source else ''}'{key}': {reason}")


@dataclass(frozen=True)
class Factor:
    """One factor: continuous on [low, high] (× the nominal value when ``relative``), or
    discrete on ``levels`` (crossed with the continuous design)."""

    name: str
    low: float = math.nan
    high: float = math.nan
    relative: bool = False
    levels: tuple[Any, ...] = ()

    @property
    def continuous(self) -> bool:
        return not self.levels

    @property
    def nominal(self) -> float:
        """The centre of the range (1 for a relative factor: the nominal value itself)."""
        return 1.0 if self.relative else 0.5 * (self.low + self.high)

    def at(self, unit: float) -> float:
        """The factor's design value at ``unit`` ∈ [0, 1] of its range."""
        return self.low + unit * (self.high - self.low)


@dataclass(frozen=True)
class Refine:
    """A second stage after a Morris screen: ``method`` on the ``keep`` factors of largest
    normalized μ* over ``metrics``, the others at their nominal."""

    method: str
    samples: int
    keep: int
    metrics: tuple[str, ...]


@dataclass(frozen=True)
class Design:
    method: str
    samples: int
    morris_levels: int = 4
    refine: Refine | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep. ``digest`` identifies the spec's content (the journal checks it)."""

    name: str
    scenarios: tuple[Scenario, ...]
    controllers: tuple[str, ...]
    factors: tuple[Factor, ...]
    design: Design
    seed: int
    evaluate: str = "closed-loop"
    description: str = ""
    source: str = ""
    digest: str = ""
    sensors: str = "production"

    @property
    def continuous(self) -> tuple[Factor, ...]:
        return tuple(f for f in self.factors if f.continuous)

    @property
    def discrete(self) -> tuple[Factor, ...]:
        return tuple(f for f in self.factors if not f.continuous)


def _fail(key: str, reason: str, source: str):
    raise SweepSpecError(key, reason, source)


def _int(value: Any, key: str, source: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        _fail(key, f"{value!r}: expected an integer in [{lo}, {hi}]", source)
    return value


def _pair(value: Any, key: str, source: str) -> tuple[float, float]:
    ok = (isinstance(value, list) and len(value) == 2
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
          and all(math.isfinite(v) for v in value))
    if not ok or not value[0] < value[1]:
        _fail(key, f"{value!r}: expected [low, high], finite numbers with low < high", source)
    return float(value[0]), float(value[1])


def _factor(name: str, table: Any, source: str) -> Factor:
    key = f'factors."{name}"'
    if not _NAME.match(name):
        _fail(key, "not a factor name: plant.GROUP.FIELD[i], model.GROUP.FIELD[i], "
              f"sensors.PATH, scenario.FIELD ({', '.join(SCENARIO_FACTORS)}) or x1..x3", source)
    if name.startswith("scenario.") and name.split(".", 1)[1] not in SCENARIO_FACTORS:
        _fail(key, f"not a scenario factor: use one of {', '.join(SCENARIO_FACTORS)}", source)
    if not isinstance(table, dict) or len(set(table) & set(_FACTOR_KEYS)) != 1 or (
            set(table) - set(_FACTOR_KEYS)):
        _fail(key, "expected one of { range = [lo, hi] }, { scale = [lo, hi] } or "
              "{ levels = [...] }", source)
    if "levels" in table:
        levels = table["levels"]
        if not isinstance(levels, list) or not levels or len(set(map(repr, levels))) < len(levels):
            _fail(f"{key}.levels", f"{levels!r}: expected a non-empty list of distinct values",
                  source)
        return Factor(name, levels=tuple(levels))
    if name == "scenario.gear":
        _fail(key, "the gear is discrete: give levels = [...]", source)
    which = "range" if "range" in table else "scale"
    lo, hi = _pair(table[which], f"{key}.{which}", source)
    if which == "scale" and not (name.startswith(("plant.", "model.")) and lo > 0):
        _fail(f"{key}.scale", "a scale multiplies a plant or model parameter's nominal value: "
              "plant./model. names only, with 0 < low", source)
    return Factor(name, lo, hi, relative=which == "scale")


def _refine(table: Any, source: str) -> Refine:
    if not isinstance(table, dict) or set(table) - _REFINE_KEYS:
        _fail("design.refine", f"expected a table of {sorted(_REFINE_KEYS)}", source)
    method = table.get("method", "saltelli")
    if method not in ("saltelli", "lhs", "sobol"):
        _fail("design.refine.method", f"{method!r}: use saltelli, lhs or sobol", source)
    metrics = table.get("metrics", ["clunk_rad_s", "shuffle_dev_p2p_m_s2"])
    if not (isinstance(metrics, list) and metrics and all(isinstance(m, str) for m in metrics)):
        _fail("design.refine.metrics", "expected a non-empty list of metric names", source)
    return Refine(method, _int(table.get("samples", 64), "design.refine.samples", source, 2,
                               100_000),
                  _int(table.get("keep", 6), "design.refine.keep", source, 1, 100),
                  tuple(metrics))


def _design(table: Any, source: str) -> Design:
    if not isinstance(table, dict) or set(table) - _DESIGN_KEYS:
        _fail("design", f"expected a table of {sorted(_DESIGN_KEYS)}", source)
    method = table.get("method", "lhs")
    if method not in DESIGNS:
        _fail("design.method", f"{method!r}: use one of {', '.join(DESIGNS)}", source)
    samples = _int(table.get("samples", 8), "design.samples", source, 1, 100_000)
    if method == "sobol" and samples & (samples - 1):
        _fail("design.samples", f"{samples}: a Sobol sequence needs a power of two", source)
    if method in ("saltelli", "morris") and samples < 2:
        _fail("design.samples", f"{samples}: {method} needs at least 2", source)
    levels = _int(table.get("morris_levels", 4), "design.morris_levels", source, 2, 64)
    refine = None
    if "refine" in table:
        if method != "morris":
            _fail("design.refine", "a refine stage follows a morris screen only", source)
        refine = _refine(table["refine"], source)
    return Design(method, samples, levels, refine)


def _scenarios(value: Any, source: str) -> tuple[Scenario, ...]:
    from torqueshape.experiments.scenario import load_scenario, scenario_by_name

    if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
        _fail("scenarios", "expected a non-empty list of shipped names or scenario files",
              source)
    out = []
    for i, item in enumerate(value):
        path = Path(source).parent / item if source else Path(item)
        try:
            out.append(load_scenario(path) if item.endswith(".toml") else scenario_by_name(item))
        except ScenarioError as exc:
            _fail(f"scenarios[{i}]", str(exc), source)
    names = [s.name for s in out]
    if len(set(names)) < len(names):
        _fail("scenarios", "each scenario once (two of one name)", source)
    return tuple(out)


def _controllers(value: Any, source: str, evaluate: str) -> tuple[str, ...]:
    from torqueshape.controllers import registry

    if evaluate == "ishigami":
        return ("ishigami",)
    if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
        _fail("controllers", "expected a non-empty list of controller names", source)
    if len(set(value)) < len(value):
        _fail("controllers", "each controller once", source)
    for i, name in enumerate(value):
        if name not in registry.names():
            _fail(f"controllers[{i}]", f"{name!r}: use one of {', '.join(registry.names())}",
                  source)
    return tuple(value)


def _check_factors(spec: SweepSpec) -> None:
    """Every factor's extreme values (or each level) applied to every scenario; a refusal
    names the factor."""
    from torqueshape.experiments.sweep_runs import point_scenario

    if spec.evaluate == "ishigami":
        bad = [f.name for f in spec.factors if f.name not in ISHIGAMI_FACTORS]
        if bad or not spec.factors:
            _fail(f'factors."{bad[0]}"' if bad else "factors",
                  "the ishigami evaluation takes factors x1, x2, x3 only", spec.source)
        return
    for f in spec.factors:
        if f.name in ISHIGAMI_FACTORS:
            _fail(f'factors."{f.name}"', "x1..x3 are for evaluate = \"ishigami\"", spec.source)
        values = f.levels or (f.low, f.high)
        for s in spec.scenarios:
            for v in values:
                try:
                    point_scenario(s, spec.factors, {f.name: v}, spec.sensors, 0)
                except (ParameterError, ScenarioError, OperatingPointError, TypeError,
                        ValueError) as exc:
                    _fail(f'factors."{f.name}"', f"{v!r} on {s.name}: {exc}", spec.source)


def sweep_spec_from_dict(data: dict[str, Any], source: str = "",
                         digest: str = "") -> SweepSpec:
    """Validate a parsed spec; the first problem is a :class:`SweepSpecError`."""
    if not isinstance(data, dict):
        _fail("<root>", "expected a table", source)
    for k in data:
        if k not in _KEYS:
            _fail(k, f"unknown key; allowed: {', '.join(sorted(_KEYS))}", source)
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        _fail("name", "expected a non-empty string", source)
    evaluate = data.get("evaluate", "closed-loop")
    if evaluate not in ("closed-loop", "ishigami"):
        _fail("evaluate", f"{evaluate!r}: use closed-loop or ishigami", source)
    sensors = data.get("sensors", "production")
    if not isinstance(sensors, str):
        _fail("sensors", "expected ideal, production or a sensor settings file", source)
    if sensors not in ("ideal", "production"):
        sensors = str(Path(source).parent / sensors if source else Path(sensors))
        from torqueshape.experiments.scenario import sensors_setting
        try:
            sensors_setting(sensors)
        except (ParameterError, OSError) as exc:
            _fail("sensors", str(exc), source)
    factors_table = data.get("factors", {})
    if not isinstance(factors_table, dict):
        _fail("factors", "expected a table of factors", source)
    factors = tuple(_factor(k, v, source) for k, v in factors_table.items())
    design = _design(data.get("design", {}), source)
    ishigami = evaluate == "ishigami"
    if design.method == "draws" and any(f.continuous for f in factors):
        _fail("design.method", "draws sets its own factors (the Monte Carlo spread): "
              "give only discrete factors beside it", source)
    if design.method in ("saltelli", "morris") and not any(f.continuous for f in factors):
        _fail("factors", f"{design.method} needs at least one continuous factor", source)
    spec = SweepSpec(
        name=name.strip(), scenarios=() if ishigami else _scenarios(data.get("scenarios"),
                                                                     source),
        controllers=_controllers(data.get("controllers"), source, evaluate), factors=factors,
        design=design, seed=_int(data.get("seed", 0), "seed", source, 0, 2**32 - 1),
        evaluate=evaluate, description=str(data.get("description", "")), source=source,
        digest=digest, sensors=sensors)
    _check_factors(spec)
    from torqueshape.experiments.sweep_design import planned_runs

    if planned_runs(spec) > MAX_RUNS:
        _fail("design.samples", f"{planned_runs(spec)} runs: at most {MAX_RUNS}", source)
    return spec


def load_sweep_spec(path: str | os.PathLike[str]) -> SweepSpec:
    """Read and validate a sweep spec; its ``digest`` is the SHA-256 of the file's bytes and
    of the scenario files it names."""
    source = str(path)
    try:
        data = load_toml_file(path)
    except TomlFileError as exc:
        raise SweepSpecError("<file>", exc.reason, source) from None
    h = hashlib.sha256(Path(path).read_bytes())
    spec = sweep_spec_from_dict(data, source)
    for s in spec.scenarios:
        if s.source:
            h.update(Path(s.source).read_bytes())
    from dataclasses import replace

    return replace(spec, digest=h.hexdigest())

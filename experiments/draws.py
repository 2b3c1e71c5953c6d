"""Seeded Monte Carlo draws of trucks and sensors, and the paired runs over them.

:func:`draws` returns ``n`` trucks, each drawn independently and uniformly (Latin hypercube,
``scipy.stats.qmc``, so that a few hundred draws cover every factor's range evenly) from
:data:`SPREAD`:

- both backlashes × (1 ± 0.3), the same factor for both (wear);
- the half-shaft stiffnesses × (1 ± 0.2), one factor for both;
- the vehicle mass × (1 ± 0.15);
- the ECU torque signal's bias ±10 N·m and gain error ±5%;
- the torque signal's noise, 1 σ in [0.5, 2] N·m, with the draw's own noise seed.

A draw changes the truck and the sensors, never the controllers' own model: each controller
keeps its nominal F-150 (``Scenario.controller_params``). The same ``seed`` gives the same
draws on any machine. :func:`paired_runs` runs each controller with ``none`` on every drawn
truck, so each controller is compared against ``none`` on the same truck.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import qmc

from torqueshape.controllers import registry
from torqueshape.core.errors import ParameterError
from torqueshape.experiments.closed_loop import HarnessSettings, run_closed_loop
from torqueshape.experiments.compare import metrics_row, reference_acceleration
from torqueshape.experiments.deviation import ideal_reference
from torqueshape.experiments.scenario import Scenario
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.sensors import SensorSettings, TorqueSignal

__all__ = ["SPREAD", "Draw", "draws", "paired_runs"]

#: Each factor's range: (low, high), a factor on the F-150's value or (torque) an absolute.
SPREAD = {
    "backlash": (0.7, 1.3),
    "half_shaft_stiffness": (0.8, 1.2),
    "mass": (0.85, 1.15),
    "torque_bias_nm": (-10.0, 10.0),
    "torque_gain_error": (-0.05, 0.05),
    "torque_noise_nm": (0.5, 2.0),
}


@dataclass(frozen=True)
class Draw:
    """One drawn truck: its factors and its sensor settings."""

    index: int
    factors: dict[str, float]
    sensors: SensorSettings

    def truck(self, params: DrivelineParams) -> DrivelineParams:
        """``params`` with this draw's factors applied to its backlashes, half-shaft
        stiffnesses and mass."""
        f, ds = self.factors, params.driveshaft
        return params.with_overrides({
            "transmission.backlash_deg": params.transmission.backlash_deg * f["backlash"],
            "final_drive.backlash_deg": params.final_drive.backlash_deg * f["backlash"],
            "driveshaft.stiffness_left": ds.stiffness_left * f["half_shaft_stiffness"],
            "driveshaft.stiffness_right": ds.stiffness_right * f["half_shaft_stiffness"],
            "vehicle.mass": params.vehicle.mass * f["mass"],
        })

    def apply(self, scenario: Scenario, base: DrivelineParams | None = None) -> Scenario:
        """``scenario``'s truck (``base`` with its ``[parameters]``) with this draw's factors
        and sensors; the controllers' own model is left as it is."""
        on_truck = scenario.with_truck(self.truck(scenario.params(base)))
        return replace(on_truck, sensors=self.sensors, name=f"{scenario.name}#{self.index}")


def draws(n: int, seed: int, sensors: SensorSettings | None = None) -> list[Draw]:
    """``n`` seeded draws (module docstring), with ``sensors`` (production by default) as the
    sensor set the torque-signal factors change."""
    if not (isinstance(n, int) and 1 <= n <= 100_000):
        raise ParameterError("draws.n", n, "an integer in [1, 100000]")
    if not (isinstance(seed, int) and 0 <= seed < 2**32):
        raise ParameterError("draws.seed", seed, "an integer in [0, 2**32)")
    sensors = sensors or SensorSettings.production()
    names = list(SPREAD)
    unit = qmc.LatinHypercube(d=len(names), seed=np.random.default_rng(seed)).random(n)
    lo, hi = np.array([SPREAD[k] for k in names]).T
    values = qmc.scale(unit, lo, hi)
    out = []
    for i, row in enumerate(values):
        f = dict(zip(names, (float(v) for v in row), strict=True))
        torque = TorqueSignal(**(sensors.torque.to_dict() | {
            "bias_nm": f["torque_bias_nm"], "gain_error": f["torque_gain_error"],
            "noise_nm": f["torque_noise_nm"]}))
        out.append(Draw(i, f, replace(sensors, torque=torque,
                                      seed=int((seed * 1_000_003 + i) % 2**32))))
    return out


def paired_runs(scenario: Scenario, controllers: tuple[str, ...], sample: list[Draw],
                settings: HarnessSettings | None = None,
                progress: Callable[[str], None] | None = None,
                failures: list[dict] | None = None) -> list[dict]:
    """One row per draw and controller, ``none`` included: the draw's factors, the
    controller's metrics on that truck, and the ratio of its clunk to ``none``'s there.

    With ``failures``, a run that raises is left out and appended there as {"draw",
    "controller", "error"} (a draw whose ``none`` fails loses its other runs too: they have
    nothing to be paired with), and the other runs go on; without it, the error propagates."""
    progress = progress or (lambda _msg: None)
    rows = []
    names = ("none", *(c for c in controllers if c != "none"))
    for d in sample:
        try:
            s = d.apply(scenario)
            ideal = ideal_reference(s)
            ref = reference_acceleration(s, slipping=ideal.window.final)
        except Exception as exc:
            if failures is None:
                raise
            failures += [{"draw": d.index, "controller": n, "error": _why(exc)} for n in names]
            progress(f"{scenario.name}: draw {d.index + 1}/{len(sample)} failed")
            continue
        base = None
        for name in names:
            try:
                res = run_closed_loop(s, registry.make(name), settings)
                m = metrics_row(res, ref, ideal=ideal).metrics
            except Exception as exc:  # one failed run must not lose the others
                if failures is None:
                    raise
                failures.append({"draw": d.index, "controller": name, "error": _why(exc)})
                if name == "none":
                    failures += [{"draw": d.index, "controller": n,
                                  "error": "not run: none failed on this truck"}
                                 for n in names[1:]]
                    break
                continue
            if name == "none":
                base = m
            rows.append({"draw": d.index, "controller": name, **d.factors, **m,
                         "clunk_vs_none": m["clunk_rad_s"] / base["clunk_rad_s"]
                         if base["clunk_rad_s"] > 0 else float("nan")})
        progress(f"{scenario.name}: draw {d.index + 1}/{len(sample)}")
    return rows


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"

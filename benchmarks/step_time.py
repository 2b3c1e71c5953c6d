"""Wall time of one controller step against the 10 ms period, measured in the closed loop.

    python benchmarks/step_time.py

Each registered controller runs the seed's 500 and 1000 N·m/s traversal tip-ins and its
tip-out with production sensors. Every ``step`` call is timed (after a first run that does
the JIT compilation). p50 / p99 / max [ms] are printed, with p99 as a share of the period.
Goal (issue 20): p99 of the controller's step, estimator included, within 20% of the
period. The sensor models are timed beside it: they run on the simulator's side (an ECU gets
its edge times from hardware), so they count for the harness's cost, not the budget.
"""

from __future__ import annotations

import time

import numpy as np

from torqueshape.controllers import registry
from torqueshape.controllers.base import Controller
from torqueshape.experiments.closed_loop import HarnessSettings, run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.plant.sensors import SensorSettings, SensorSuite

SCENARIOS = ("tip-in-traversal-500", "tip-in-traversal-1000", "tip-out-traversal-150")
SHARE = 0.2


class Timed(Controller):
    """Delegates to ``inner`` and records each step's wall time [ms]."""

    def __init__(self, inner: Controller) -> None:
        self.inner, self.times = inner, []
        self.name, self.uses_oracle = inner.name, inner.uses_oracle
        self.reference_row, self.estimator_name = inner.reference_row, inner.estimator_name

    def reset(self, context) -> None:
        super().reset(context)
        self.inner.reset(context)

    def step(self, t, measurement, driver_request):
        start = time.perf_counter()
        out = self.inner.step(t, measurement, driver_request)
        self.times.append(1e3 * (time.perf_counter() - start))
        self.mode = self.inner.mode
        return out

    def applied(self, command, own):
        self.inner.applied(command, own)

    def own_fallbacks(self):
        return self.inner.own_fallbacks()

    def sensor_faults(self):
        return self.inner.sensor_faults()

    def describe(self):
        return self.inner.describe()

    def solve_times_ms(self):
        return self.inner.solve_times_ms()


def _sensor_times(settings: HarnessSettings) -> dict[str, list[float]]:
    """The sensor models' wall time per period [ms], feeding and sampling, on a tip-in."""
    orig = {"advance": SensorSuite.advance, "sample": SensorSuite.sample}
    times: dict[str, list[float]] = {k: [] for k in orig}

    def timed(key):
        def call(self, *args):
            start = time.perf_counter()
            out = orig[key](self, *args)
            times[key].append(1e3 * (time.perf_counter() - start))
            return out
        return call

    SensorSuite.advance, SensorSuite.sample = timed("advance"), timed("sample")
    try:
        run_closed_loop(scenario_by_name(SCENARIOS[0]), registry.make("none"), settings)
    finally:
        SensorSuite.advance, SensorSuite.sample = orig["advance"], orig["sample"]
    return times


def _row(label: str, times: list[float], period_ms: float) -> str:
    p50, p99, top = np.percentile(times, 50), np.percentile(times, 99), max(times)
    verdict = "met" if p99 <= SHARE * period_ms else "NOT met"
    return (f"{label:28s} p50 {p50:7.3f}  p99 {p99:7.3f}  max {top:7.3f} ms   p99 = "
            f"{100 * p99 / period_ms:5.1f}% of the period ({verdict}: goal ≤ {SHARE:.0%})")


def main() -> int:
    settings = HarnessSettings(sensors=SensorSettings.production())
    period_ms = 1e3 * settings.period
    print(f"controller period {period_ms:g} ms; production sensors; scenarios: "
          + ", ".join(SCENARIOS))
    for name in registry.names():
        run_closed_loop(scenario_by_name(SCENARIOS[0]), registry.make(name), settings)  # JIT
        times: list[float] = []
        for scn in SCENARIOS:
            ctrl = Timed(registry.make(name))
            run_closed_loop(scenario_by_name(scn), ctrl, settings)
            times += ctrl.times
        print(_row(f"{name} step", times, period_ms))
    for key, times in _sensor_times(settings).items():
        print(_row(f"sensor models: {key}", times, period_ms))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

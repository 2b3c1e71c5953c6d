"""The production baselines in both directions: ``lashzone`` lowers clunk against ``none`` at
every gear, on tip-ins and tip-outs, at pedal rates no shipped scenario uses."""

from __future__ import annotations

import pytest

from torqueshape.controllers.baselines import LashZone, PassThrough
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.compare import metrics_row, reference_acceleration
from torqueshape.experiments.deviation import ideal_reference
from torqueshape.experiments.scenario import scenario_from_dict


def _ramp(gear: int, rising: bool, rate: float):
    """−30 ↔ 200 N·m at ``rate`` [N·m/s] from 1 s, starting on the flank the start torque
    presses, at 2000 rpm (2500 in 1st)."""
    a, b = (-30.0, 200.0) if rising else (200.0, -30.0)
    end = 1.0 + abs(b - a) / rate
    return scenario_from_dict({
        "name": f"gear{gear}-{'in' if rising else 'out'}-{rate:g}", "gear": gear,
        "duration_s": end + 1.0,
        "initial": {"engine_speed_rpm": 2500 if gear == 1 else 2000,
                    "contact": "negative" if rising else "positive"},
        "request": {"points": [[0.0, a], [1.0, a], [end, b], [end + 1.0, b]]}})


def _clunks(scenario, *controllers) -> list[float]:
    """The harness's own clunk column (``compare``'s metrics row), the ideal built once."""
    ideal = ideal_reference(scenario)
    ref = reference_acceleration(scenario, slipping=ideal.window.final)
    return [metrics_row(run_closed_loop(scenario, c), ref, None, ideal).metrics["clunk_rad_s"]
            for c in controllers]


@pytest.mark.slow
@pytest.mark.parametrize("gear", range(1, 11))
@pytest.mark.parametrize(("rising", "rate"), [(True, 300.0), (False, 100.0)])
def test_lashzone_lowers_clunk_at_every_gear_both_ways(gear, rising, rate):
    lashzone, none = _clunks(_ramp(gear, rising, rate), LashZone(), PassThrough())
    assert lashzone < none


def test_lashzone_uses_each_directions_band_and_rate():
    """Rising inside ``band`` at ``slow_rate``; falling inside ``band_tip_out`` at
    ``slow_rate_tip_out``; full rate outside, stopping at the band's edge first."""
    from torqueshape.controllers.base import ControllerContext
    from torqueshape.plant.parameters import DrivelineParams

    ctrl = LashZone(band=40.0, slow_rate=100.0, band_tip_out=10.0, slow_rate_tip_out=20.0,
                    fast_rate=1e4)
    ctrl.reset(ControllerContext(gear=5, sample_time=0.01, params=DrivelineParams(),
                                 initial_request=-100.0))
    step = lambda r: ctrl.step(0.0, None, r)  # noqa: E731  (the baselines read no sensor)
    assert step(100.0) == pytest.approx(-40.0)  # fast, but stops at the rising band's edge
    assert step(100.0) == pytest.approx(-39.0)  # then 100 N·m/s × 10 ms
    ctrl.reset(ControllerContext(gear=5, sample_time=0.01, params=DrivelineParams(),
                                 initial_request=100.0))
    assert step(-100.0) == pytest.approx(10.0)  # the falling band's edge
    assert step(-100.0) == pytest.approx(9.8)  # 20 N·m/s × 10 ms
    assert ctrl.mode == "slow"

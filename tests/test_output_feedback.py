"""The output-feedback targets: controllers on production sensors through their estimator, on
their own nominal model, against their reference rows (exact signals, the truck's own model),
`none` on the same truck, and the request.

- keeping the reference's gains, from the recorded comparison (``tests/golden/``);
- the Monte Carlo, from the recorded ``monte-carlo.json``;
- the steady torque as the controller's own torque signal reports it, in every gear, and the
  start from a settled coast, run here on trucks and torque signals not in the repository.

A target met is a test; a shortfall is a strict xfail whose reason comes from the recorded
rows or names the cause (``python -m pytest tests/test_output_feedback.py -rx``).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from torqueshape.controllers import registry
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name, scenario_from_dict
from torqueshape.experiments.targets import OUTPUT_FEEDBACK
from torqueshape.plant.sensors import SensorSettings, TorqueSignal

GOLDEN = Path(__file__).resolve().parent / "golden"

#: The seed traversals, the 3rd- and 8th-gear tip-ins and the tip-outs.
SCENARIOS = ("tip-in-traversal-500", "tip-in-traversal-1000", "tip-out-traversal-150",
             "tip-in-gear3-500", "tip-in-gear8-500", "tip-out-gear3-150", "tip-out-gear8-150")
METRICS = ("clunk_rad_s", "shuffle_dev_p2p_m_s2")
#: (controller, scenario, metric) whose recorded share of the reference's gain is short.
SHORT: set[tuple[str, str, str]] = set()


def _rows() -> dict[tuple[str, str], dict[str, float]]:
    out = {}
    for name in ("metrics.csv", "library-metrics.csv"):
        with open(GOLDEN / name, newline="") as fh:
            for r in csv.DictReader(fh):
                out[(r["scenario"], r["controller"])] = {k: float(r[k]) for k in METRICS} | {
                    "stalled": float(r["stalled"]), "measurement": r["measurement"]}
    return out


ROWS = _rows()


def kept_share(ctrl: str, scenario: str, metric: str) -> float:
    """(none − ctrl)/(none − reference) on ``metric``: the share of the reference row's
    reduction the controller keeps on sensors (NaN where the reference reduces nothing)."""
    none, own = ROWS[(scenario, "none")][metric], ROWS[(scenario, ctrl)][metric]
    ref = ROWS[(scenario, f"{ctrl}-oracle")][metric]
    return (none - own) / (none - ref) if none - ref > 0 else math.nan


def _cases():
    for ctrl in ("mpc", "pid"):
        for scenario in SCENARIOS:
            for metric in METRICS:
                marks = ()
                if (ctrl, scenario, metric) in SHORT:
                    marks = pytest.mark.xfail(strict=True, reason=(
                        f"recorded: keeps {kept_share(ctrl, scenario, metric):.0%} of "
                        f"{ctrl}-oracle's reduction (target "
                        f"{OUTPUT_FEEDBACK.kept_share:.0%})"))
                yield pytest.param(ctrl, scenario, metric, marks=marks,
                                   id=f"{ctrl}-{scenario}-{metric}")


def test_the_recorded_rows_are_on_production_sensors_and_the_references_on_exact_signals():
    for scenario in SCENARIOS:
        for ctrl in ("mpc", "pid"):
            assert ROWS[(scenario, ctrl)]["measurement"] == "production sensors"
        assert ROWS[(scenario, "pid-oracle")]["measurement"] == "ideal signals"
        assert ROWS[(scenario, "mpc-oracle")]["measurement"] == "oracle (full state)"


@pytest.mark.parametrize(("ctrl", "scenario", "metric"), list(_cases()))
def test_a_controller_on_sensors_keeps_most_of_its_references_gain(ctrl, scenario, metric):
    assert not ROWS[(scenario, ctrl)]["stalled"]
    share = kept_share(ctrl, scenario, metric)
    assert math.isnan(share) or share >= OUTPUT_FEEDBACK.kept_share


# -- the Monte Carlo --------------------------------------------------------------------------

MONTE_CARLO = json.loads((GOLDEN / "monte-carlo.json").read_text())
#: (controller, figure) the recorded Monte Carlo misses.
MC_SHORT: set[tuple[str, str]] = set()


def _mc_cases():
    for ctrl in ("mpc", "pid"):
        for figure in ("stalled", "below_none", "clunk_reduction_median"):
            s = MONTE_CARLO["controllers"][ctrl]
            marks = ()
            if (ctrl, figure) in MC_SHORT:
                marks = pytest.mark.xfail(strict=True, reason=f"recorded {figure} = "
                                                              f"{s[figure]:.3g}")
            yield pytest.param(ctrl, figure, marks=marks, id=f"{ctrl}-{figure}")


def test_the_recorded_monte_carlo_is_the_issues_study():
    assert MONTE_CARLO["draws"] >= 200 and MONTE_CARLO["scenario"] == "tip-in-traversal-500"


@pytest.mark.parametrize(("ctrl", "figure"), list(_mc_cases()))
def test_the_monte_carlo_target(ctrl, figure):
    s = MONTE_CARLO["controllers"][ctrl]
    if figure == "stalled":
        assert s["stalled"] == 0
    elif figure == "below_none":
        assert s["below_none"] >= OUTPUT_FEEDBACK.below_none
    else:
        assert s["clunk_reduction_median"] >= OUTPUT_FEEDBACK.median_clunk_reduction[ctrl]


# -- steady torque and the start, run here ----------------------------------------------------

#: A torque signal the repository's scenarios do not have: biased and with a gain error.
OFF_SIGNAL = replace(SensorSettings.production(),
                     torque=TorqueSignal(bias_nm=7.0, gain_error=0.04, noise_nm=1.5), seed=3)


@pytest.mark.slow
@pytest.mark.parametrize("gear", range(1, 11))
def test_the_mpcs_torque_signal_settles_on_the_request_in_every_gear(gear):
    """After a tip-in with the pedal held, the torque signal the MPC reads settles within
    max(1%, 2 N·m) of the request clipped to the engine's range, although the signal is
    7 N·m and 4% off the delivered torque."""
    rpm = 2090.0 if gear <= 5 else 1800.0
    s = scenario_from_dict({
        "name": f"settle-gear{gear}", "gear": gear, "duration_s": 4.0,
        "initial": {"engine_speed_rpm": rpm, "contact": "negative"},
        "request": {"points": [[0.0, -30.0], [1.0, -30.0], [1.5, 180.0], [4.0, 180.0]]}})
    tr = run_closed_loop(replace(s, sensors=OFF_SIGNAL), registry.make("mpc")).trace
    late = tr.time > 3.6
    top = s.params().si.full_load_torque_at(float(np.mean(tr["engine_speed"][late])))
    want = min(180.0, top)
    ts = OFF_SIGNAL.torque
    signal = (1.0 + ts.gain_error) * np.mean(tr["delivered_torque"][late]) + ts.bias_nm
    assert abs(signal - want) <= max(0.01 * want, 2.0)
    assert abs(np.mean(tr["delivered_torque"][late]) - want) > 5.0  # the signal, not the truth


def _start_deviation(scenario, sensors) -> float:
    """The largest distance [N·m] of a period's command from the request clipped to the
    engine's range, from the first period until the request changes."""
    res = run_closed_loop(replace(scenario, sensors=sensors), registry.make("mpc"))
    tr = res.trace
    before = (tr.time > 0.005) & (tr.time < scenario.request_change_time())
    low = scenario.params().engine.motoring_torque
    want = np.maximum(tr["driver_request"][before], low)
    return float(np.max(np.abs(tr["torque_request"][before] - want)))


@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-gear3-500",
                                  "tip-in-gear8-500"])
def test_from_a_settled_coast_the_mpc_commands_the_clipped_request_on_exact_signals(name):
    assert _start_deviation(scenario_by_name(name), SensorSettings.ideal()) <= 1.0


#: a coast the repository's scenarios do not have: 6th gear, slower, another noise seed
_OTHER_COAST = {"name": "coast-gear6", "gear": 6, "duration_s": 1.5,
                "initial": {"engine_speed_rpm": 1500.0, "contact": "negative"},
                "request": {"points": [[0.0, -40.0], [1.2, -40.0], [1.3, 120.0]]}}


@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-gear3-500",
                                  "tip-in-gear8-500", "coast-gear6"])
def test_from_a_settled_coast_the_mpc_commands_the_clipped_request_on_production_sensors(name):
    scenario = (scenario_from_dict(_OTHER_COAST) if name == "coast-gear6"
                else scenario_by_name(name))
    assert _start_deviation(scenario, replace(SensorSettings.production(), seed=11)) <= 1.0

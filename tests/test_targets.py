"""The drivability targets (issue 19) on the recorded comparison (``tests/golden/``, which
``test_golden.py`` pins to the code, figure for figure): every target a controller meets on
each target scenario is a test; each shortfall is a strict xfail with its measured figure."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from torqueshape.experiments.deviation import overdelivery_bound_nm
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.experiments.targets import DRIVABILITY_SCENARIOS, DRIVABILITY_TARGETS

GOLDEN = Path(__file__).parent / "golden"
TARGETS = ("clunk_rad_s", "shuffle_dev_p2p_m_s2", "jerk_peak_lp_m_s3", "stalled",
           "overdelivery_nm")

# the targets missed on the recorded comparison; each xfail's reason gives the recorded figure
_OVERDELIVERED = ("tip-in-traversal-500", "tip-in-gear3-500", "tip-in-gear8-500",
                  "tip-out-traversal-150", "tip-out-gear3-150", "tip-out-gear8-150")
SHORTFALLS = {
    ("mpc", "tip-in-gear3-500", "clunk_rad_s"),
    ("mpc", "tip-in-traversal-1000", "shuffle_dev_p2p_m_s2"),
    ("pid", "tip-in-gear3-500", "shuffle_dev_p2p_m_s2"),
    *(("mpc", s, "overdelivery_nm") for s in _OVERDELIVERED),
    *(("pid", s, "overdelivery_nm") for s in _OVERDELIVERED),
}


def _rows() -> dict[tuple[str, str], dict[str, float]]:
    out = {}
    for name in ("metrics.csv", "library-metrics.csv"):
        with open(GOLDEN / name, newline="") as fh:
            for r in csv.DictReader(fh):
                out[(r["scenario"], r["controller"])] = {k: float(r[k]) for k in TARGETS}
    return out


ROWS = _rows()


def _bound(scenario: str) -> float:
    """max(10 N·m, 5% of the request's change) for ``overdelivery_nm``."""
    _, v = zip(*scenario_by_name(scenario).request_points, strict=True)
    return overdelivery_bound_nm(abs(v[-1] - v[0]))


def _recorded(ctrl: str, scenario: str, metric: str) -> str:
    """The recorded figure a shortfall's reason states."""
    m, base = ROWS[(scenario, ctrl)], ROWS[(scenario, "none")]
    if metric == "overdelivery_nm":
        return f"{m[metric]:.1f} N·m above the ideal (bound {_bound(scenario):.1f} N·m)"
    cut = {"clunk_rad_s": "clunk_cut", "shuffle_dev_p2p_m_s2": "shuffle_dev_cut",
           "jerk_peak_lp_m_s3": "jerk_lp_cut"}[metric]
    return (f"{m[metric] / base[metric] - 1:+.0%} against none (target "
            f"{-getattr(DRIVABILITY_TARGETS[ctrl], cut):+.0%})")


def _cases():
    for ctrl in DRIVABILITY_TARGETS:
        for scenario in DRIVABILITY_SCENARIOS:
            for metric in TARGETS:
                short = (ctrl, scenario, metric) in SHORTFALLS
                marks = [pytest.mark.xfail(
                    strict=True, raises=AssertionError,
                    reason=f"recorded: {_recorded(ctrl, scenario, metric)}")] if short else []
                yield pytest.param(ctrl, scenario, metric, marks=marks,
                                   id=f"{ctrl}-{scenario}-{metric}")


@pytest.mark.parametrize(("ctrl", "scenario", "metric"), list(_cases()))
def test_drivability_target(ctrl, scenario, metric):
    unmet = DRIVABILITY_TARGETS[ctrl].unmet(ROWS[(scenario, ctrl)], ROWS[(scenario, "none")],
                                            _bound(scenario))
    assert metric not in unmet


def test_every_shortfall_names_a_target_case():
    """No stale entry: each listed shortfall is one of the cases above."""
    cases = {(c, s, m) for c in DRIVABILITY_TARGETS for s in DRIVABILITY_SCENARIOS
             for m in TARGETS}
    assert SHORTFALLS <= cases

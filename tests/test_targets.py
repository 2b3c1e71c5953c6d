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

# measured at the commit that recorded tests/golden (torqueshape compare on the scenario);
# ratios to none's value, overdelivery against its bound max(10 N·m, 5% of the request change)
SHORTFALLS = {
    ("mpc", "tip-in-gear3-500", "clunk_rad_s"): "−68% against none (target −80%)",
    ("mpc", "tip-in-traversal-1000", "shuffle_dev_p2p_m_s2"): "−60% (target −70%)",
    ("pid", "tip-in-gear3-500", "shuffle_dev_p2p_m_s2"): "−51% (target −60%)",
    **{("mpc", s, "overdelivery_nm"): f"{v} N·m above the ideal (bound {b} N·m)"
       for s, v, b in (("tip-in-traversal-500", 17.7, 12.5), ("tip-in-gear3-500", 17.5, 12.5),
                       ("tip-in-gear8-500", 17.8, 12.5), ("tip-out-traversal-150", 20.5, 11.5),
                       ("tip-out-gear3-150", 17.5, 11.5), ("tip-out-gear8-150", 40.9, 11.5))},
    **{("pid", s, "overdelivery_nm"): f"{v} N·m above the ideal (bound {b} N·m)"
       for s, v, b in (("tip-in-traversal-500", 57.6, 12.5), ("tip-in-gear3-500", 83.2, 12.5),
                       ("tip-in-gear8-500", 45.9, 12.5), ("tip-out-traversal-150", 26.3, 11.5),
                       ("tip-out-gear3-150", 26.8, 11.5), ("tip-out-gear8-150", 24.7, 11.5))},
}


def _rows() -> dict[tuple[str, str], dict[str, float]]:
    out = {}
    for name in ("metrics.csv", "library-metrics.csv"):
        with open(GOLDEN / name, newline="") as fh:
            for r in csv.DictReader(fh):
                out[(r["scenario"], r["controller"])] = {k: float(r[k]) for k in TARGETS}
    return out


ROWS = _rows()


def _cases():
    for ctrl in DRIVABILITY_TARGETS:
        for scenario in DRIVABILITY_SCENARIOS:
            for metric in TARGETS:
                why = SHORTFALLS.get((ctrl, scenario, metric))
                marks = [pytest.mark.xfail(strict=True, raises=AssertionError,
                                           reason=f"measured {why}")] if why else []
                yield pytest.param(ctrl, scenario, metric, marks=marks,
                                   id=f"{ctrl}-{scenario}-{metric}")


@pytest.mark.parametrize(("ctrl", "scenario", "metric"), list(_cases()))
def test_drivability_target(ctrl, scenario, metric):
    _, v = zip(*scenario_by_name(scenario).request_points, strict=True)
    bound = overdelivery_bound_nm(abs(v[-1] - v[0]))
    unmet = DRIVABILITY_TARGETS[ctrl].unmet(ROWS[(scenario, ctrl)], ROWS[(scenario, "none")],
                                            bound)
    assert metric not in unmet


def test_every_shortfall_names_a_target_case():
    """No stale entry: each listed shortfall is one of the cases above."""
    cases = {(c, s, m) for c in DRIVABILITY_TARGETS for s in DRIVABILITY_SCENARIOS
             for m in TARGETS}
    assert set(SHORTFALLS) <= cases

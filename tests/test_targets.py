"""The drivability targets (issue 19) on the recorded comparison (``tests/golden/``, which
``test_golden.py`` pins to the code, figure for figure) and the recorded frontier gaps
(``tests/golden/limits.json``, pinned by ``test_frontier.py``): every target a controller
meets on each target scenario is a test; each shortfall is a strict xfail with its measured
figure."""

from __future__ import annotations

import csv
import json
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
# (the rows are on production sensors through each controller's estimator since issue 20)
SHORTFALLS = {
    ("mpc", "tip-in-gear3-500", "clunk_rad_s"),
    ("mpc", "tip-in-traversal-500", "clunk_rad_s"),
    ("mpc", "tip-in-traversal-1000", "shuffle_dev_p2p_m_s2"),
    ("mpc", "tip-in-gear8-500", "shuffle_dev_p2p_m_s2"),
    ("mpc", "tip-out-gear8-150", "shuffle_dev_p2p_m_s2"),
    ("pid", "tip-in-gear3-500", "shuffle_dev_p2p_m_s2"),
    *(("mpc", s, "overdelivery_nm") for s in _OVERDELIVERED),
    *(("pid", s, "overdelivery_nm") for s in _OVERDELIVERED),
    # more than 20 ms behind the frontier, or no frontier point within the MPC's own figures
    *(("mpc", s, "frontier_gap_s") for s in ("tip-in-gear3-500", "tip-in-gear8-500",
                                              "tip-in-traversal-1000", "tip-out-gear8-150")),
}


def _rows() -> dict[tuple[str, str], dict[str, float]]:
    out = {}
    for name in ("metrics.csv", "library-metrics.csv"):
        with open(GOLDEN / name, newline="") as fh:
            for r in csv.DictReader(fh):
                out[(r["scenario"], r["controller"])] = {k: float(r[k]) for k in TARGETS}
    for item in json.loads((GOLDEN / "limits.json").read_text()):
        scenario = item["frontier"]["scenario"]
        for ctrl, m in item["measured"].items():
            # the limits run measures the same rows as the comparison: the same figures
            for k in ("clunk_rad_s", "shuffle_dev_p2p_m_s2"):
                assert abs(m[k] - out[(scenario, ctrl)][k]) <= 1e-5 * max(1.0, abs(m[k])), k
            gap = m["frontier_gap_s"]
            out[(scenario, ctrl)]["frontier_gap_s"] = float("nan") if gap is None else gap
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
    if metric == "frontier_gap_s":
        bound = DRIVABILITY_TARGETS[ctrl].frontier_gap_s
        gap = m[metric]
        return (f"{gap * 1e3:.0f} ms behind the frontier (target {bound * 1e3:.0f} ms)"
                if gap == gap else "no frontier point within its own clunk and shuffle")
    cut = {"clunk_rad_s": "clunk_cut", "shuffle_dev_p2p_m_s2": "shuffle_dev_cut",
           "jerk_peak_lp_m_s3": "jerk_lp_cut"}[metric]
    return (f"{m[metric] / base[metric] - 1:+.0%} against none (target "
            f"{-getattr(DRIVABILITY_TARGETS[ctrl], cut):+.0%})")


def _cases():
    for ctrl in DRIVABILITY_TARGETS:
        for scenario in DRIVABILITY_SCENARIOS:
            for metric in (*TARGETS, "frontier_gap_s"):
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
             for m in (*TARGETS, "frontier_gap_s")}
    assert SHORTFALLS <= cases

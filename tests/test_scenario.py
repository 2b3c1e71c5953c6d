"""Scenario files: the shipped seed runs load, and every malformed file names key and reason."""

from __future__ import annotations

import copy
import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from torqueshape.experiments.cli import main
from torqueshape.experiments.scenario import (
    ScenarioError,
    load_scenario,
    scenario_from_dict,
    seed_scenarios,
)

GOOD = {
    "name": "t", "gear": 5, "duration_s": 2.0,
    "initial": {"engine_speed_rpm": 2090, "contact": "negative"},
    "request": {"points": [[0.0, -30.0], [1.0, -30.0], [1.5, 220.0], [2.0, 220.0]]},
    "tcc": {"capacity_nm": 700.0},
    "road": {"grade_percent": 0.0, "wind_mps": 0.0},
}


def test_the_seven_seed_runs_ship_and_load():
    names = [s.name for s in seed_scenarios()]
    assert names == ["tip-out-positive-150", "tip-in-positive-500", "tip-out-traversal-150",
                     "tip-in-traversal-500", "tip-in-traversal-1000", "tip-in-dip-500",
                     "tip-in-dip-1000"]


@pytest.mark.parametrize("name,rate", [("tip-in-traversal-500", 500.0),
                                       ("tip-in-traversal-1000", 1000.0),
                                       ("tip-out-traversal-150", -150.0)])
def test_seed_levels_and_rates(name, rate):
    s = next(x for x in seed_scenarios() if x.name == name)
    (t0, v0), (t1, v1) = s.request_points[1], s.request_points[2]
    # reference: the seed's stated rate; the file gives the ramp's ends to 6 digits
    assert (v1 - v0) / (t1 - t0) == pytest.approx(rate, rel=1e-6)
    assert s.tcc_points == ((0.0, 700.0),) and s.gear == 5


def _mutate(path, value):
    d = copy.deepcopy(GOOD)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


_DELETE = object()
BAD = [
    (("gear",), 11, "gear"), (("gear",), "N", "gear"), (("gear",), 0, "gear"),
    (("duration_s",), -1.0, "duration_s"), (("duration_s",), math.nan, "duration_s"),
    (("duration_s",), "4", "duration_s"),
    (("initial", "contact"), "up", "initial.contact"),
    (("initial", "engine_speed_rpm"), math.inf, "initial.engine_speed_rpm"),
    (("initial", "engine_speed_rpm"), _DELETE, "initial.engine_speed_rpm"),
    (("request", "points"), [[0.0, 1.0], [2.0, 3.0], [1.0, 4.0]], "request.points[2]"),
    (("request", "points"), [[0.0, math.nan]], "request.points[0][1]"),
    (("request", "points"), [], "request.points"),
    (("request", "points"), [[0.0]], "request.points[0]"),
    (("tcc", "capacity_nm"), -5.0, "tcc.capacity_nm"),
    (("road", "grade_percent"), 80.0, "road.grade_percent"),
    (("road", "gust"), 1.0, "road.gust"),
    (("colour",), "red", "colour"),
    (("name",), _DELETE, "name"),
    (("parameters",), {"vehicle.mass": -1.0}, 'parameters."vehicle.mass"'),
    (("parameters",), {"vehicle.colour": 1.0}, 'parameters."vehicle.colour"'),
]


@pytest.mark.parametrize("path,value,key", BAD)
def test_bad_scenarios_name_the_key(path, value, key):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(_mutate(path, value), "s.toml")
    assert err.value.key == key
    assert f"'{key}'" in str(err.value) and "s.toml" in str(err.value)


@given(pts=st.lists(st.tuples(st.floats(-10, 10), st.floats(-1e3, 1e3)), min_size=1,
                    max_size=8))
def test_request_points_fuzz(pts):
    d = _mutate(("request", "points"), [list(p) for p in pts])
    times = [p[0] for p in pts]
    valid = all(t >= 0 for t in times) and all(b >= a for a, b in itertools.pairwise(times))
    if valid:
        assert scenario_from_dict(d).request_points == tuple(pts)
    else:
        with pytest.raises(ScenarioError, match=r"request\.points"):
            scenario_from_dict(d)


def test_overrides_and_metrics_window(tmp_path):
    d = _mutate(("parameters",), {"final_drive.backlash_deg": 3.0})
    d["metrics"] = {"start_s": 0.5, "end_s": 2.0}
    s = scenario_from_dict(d)
    assert s.params().final_drive.backlash_deg == 3.0
    assert s.metrics_window == (0.5, 2.0)
    d["metrics"] = {"start_s": 1.5, "end_s": 1.0}
    with pytest.raises(ScenarioError, match=r"metrics\.end_s"):
        scenario_from_dict(d)


def test_broken_toml_and_missing_file(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "missing.toml")


def test_cli_simulate_scenario_file_and_bad_file(tmp_path, capsys):
    import tomli_w

    good = tmp_path / "good.toml"
    good.write_bytes(tomli_w.dumps(GOOD).encode())
    assert main(["simulate", str(good), "--out", str(tmp_path / "ok")]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_bytes(tomli_w.dumps(_mutate(("gear",), 12)).encode())
    out = tmp_path / "never"
    assert main(["simulate", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "'gear'" in err and "bad.toml" in err and "Traceback" not in err
    assert not out.exists()


def test_positive_torque_against_negative_contact_is_a_clean_cli_error(tmp_path, capsys):
    import tomli_w

    d = _mutate(("request", "points"), [[0.0, 150.0], [2.0, 150.0]])
    p = tmp_path / "s.toml"
    p.write_bytes(tomli_w.dumps(d).encode())
    assert main(["simulate", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "against the requested 'negative' contact" in capsys.readouterr().err


# (path into the table, lowest, highest, lowest excluded): every validated number's range
_RANGES = [
    (("duration_s",), 0.0, 600.0, True),
    (("initial", "engine_speed_rpm"), 300.0, 7000.0, False),
    (("tcc", "capacity_nm"), 0.0, 1e5, False),
    (("road", "grade_percent"), -30.0, 30.0, False),
    (("road", "wind_mps"), -50.0, 50.0, False),
    (("request", "points", 1, 1), -1e5, 1e5, False),
    (("metrics", "start_s"), 0.0, 2.0, False),
    (("metrics", "end_s"), 0.0, 2.0, False),
]


def _with(path, value):
    data = copy.deepcopy(GOOD)
    if path[0] == "duration_s":  # a request inside any duration
        data["request"]["points"] = [[0.0, -30.0]]
    if path[0] == "metrics":  # the other end of the window well inside
        data["metrics"] = {"start_s": 0.0} if path[1] == "end_s" else {"end_s": 2.0}
    node = data
    for key in path[:-1]:
        node = node.setdefault(key, {}) if isinstance(key, str) else node[key]
    node[path[-1]] = value
    return data


def _key(path):
    return ".".join(p for p in path if isinstance(p, str))


@pytest.mark.parametrize(("path", "lo", "hi", "open_lo"), _RANGES, ids=str)
def test_every_boundary_of_every_validated_number(path, lo, hi, open_lo):
    """At each end: the end itself accepted (refused where the range excludes it), the next
    float outside refused naming the key, the next float inside accepted."""
    inside_lo, outside_lo = math.nextafter(lo, math.inf), math.nextafter(lo, -math.inf)
    inside_hi, outside_hi = math.nextafter(hi, -math.inf), math.nextafter(hi, math.inf)
    accepted = [inside_lo, inside_hi, hi] + ([] if open_lo else [lo])
    refused = [outside_lo, outside_hi] + ([lo] if open_lo else [])
    if path == ("metrics", "end_s"):  # the window must also end after it starts
        accepted.remove(lo)
        refused.append(lo)
    if path == ("metrics", "start_s"):
        accepted.remove(hi)
        refused.append(hi)
    for v in accepted:
        scenario_from_dict(_with(path, v))
    for v in refused:
        with pytest.raises(ScenarioError, match=_key(path).replace(".", r"\.")):
            scenario_from_dict(_with(path, v))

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
    SCENARIO_DIR,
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
    valid = all(0 <= t <= GOOD["duration_s"] for t in times) and all(
        b >= a for a, b in itertools.pairwise(times))
    if valid:
        assert scenario_from_dict(d).request_points == tuple(pts)
    else:
        with pytest.raises(ScenarioError, match=r"request\.points"):
            scenario_from_dict(d)


@pytest.mark.parametrize(("points", "first", "last"), [
    ([[0.0, -30.0], [1.0, -30.0], [1.5, 220.0], [2.0, 220.0]], 1.0, 1.0),  # one tip-in
    ([[0.0, 5.0], [2.0, 5.0]], 0.0, 0.0),  # no change
    # a staircase rises throughout: one run, holds and all
    ([[0.0, -30.0], [0.5, -30.0], [0.8, 50.0], [1.2, 50.0], [1.5, 220.0], [2.0, 220.0]], 0.5,
     0.5),
    ([[0.0, -30.0], [1.0, -30.0], [1.2, 70.0], [1.4, -30.0], [2.0, -30.0]], 1.0, 1.2),  # a tap
    # tip-in, lift, tip-in: the last run begins where the second rise does
    ([[0.0, -30.0], [0.4, -30.0], [0.6, 220.0], [0.9, 220.0], [1.1, -30.0], [1.3, -30.0],
      [1.5, 100.0], [1.6, 100.0], [1.8, 220.0], [2.0, 220.0]], 0.4, 1.3),
])
def test_the_requests_first_and_last_changes(points, first, last):
    s = scenario_from_dict(_mutate(("request", "points"), points))
    assert (s.request_change_time(), s.final_change_time()) == (first, last)


def test_overrides_and_metrics_window(tmp_path):
    d = _mutate(("parameters",), {"final_drive.backlash_deg": 3.0})
    d["metrics"] = {"start_s": 0.5, "end_s": 2.0}
    s = scenario_from_dict(d)
    assert s.params().final_drive.backlash_deg == 3.0
    assert s.metrics_window == (0.5, 2.0)
    d["metrics"] = {"start_s": 1.5, "end_s": 1.0}
    with pytest.raises(ScenarioError, match=r"metrics\.end_s"):
        scenario_from_dict(d)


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


# Each refusal in full: the file, the dotted key, and a reason that says what is allowed.
_MESSAGES = [
    (("gear",), True, "'gear': True is not a gear: use 1..10 or 'R'"),
    (("duration_s",), True, "'duration_s': expected a number, got True"),
    (("duration_s",), 0.0, "'duration_s': 0 is outside (0, 600]"),
    (("duration_s",), 700, "'duration_s': 700 is outside (0, 600]"),
    (("duration_s",), math.inf, "'duration_s': must be finite, got inf"),
    (("initial", "engine_speed_rpm"), 200.0,
     "'initial.engine_speed_rpm': 200 is outside [300, 7000]"),
    (("request", "points"), "x",
     "'request.points': expected a non-empty list of [time_s, value] pairs"),
    (("request", "points"), [[0.0, 1.0, 2.0]],
     "'request.points[0]': expected [time_s, value], got [0.0, 1.0, 2.0]"),
    (("request", "points"), [(0.0, 1.0)],
     "'request.points[0]': expected [time_s, value], got (0.0, 1.0)"),
    (("request", "points"), [[-1.0, 1.0]], "'request.points[0][0]': -1 is outside [0, 2]"),
    (("request", "points"), [[0.0, 1.0], [2.5, 1.0]],
     "'request.points[1][0]': 2.5 is outside [0, 2]"),
    (("tcc",), {"points": [[0.0, 1.0], [3.0, 1.0]]}, "'tcc.points[1][0]': 3 is outside [0, 2]"),
    (("tcc",), {"points": [[0.0]]}, "'tcc.points[0]': expected [time_s, value], got [0.0]"),
    (("tcc",), {"points": []},
     "'tcc.points': expected a non-empty list of [time_s, value] pairs"),
    (("tcc", "colour"), 1, "'tcc.colour': unknown key; allowed: capacity_nm, points"),
    (("road", "wind_mps"), 60.0, "'road.wind_mps': 60 is outside [-50, 50]"),
    (("road", "grade_percent"), -31.0, "'road.grade_percent': -31 is outside [-30, 30]"),
    (("metrics",), {"start_s": 3.0}, "'metrics.start_s': 3 is outside [0, 2]"),
    (("metrics",), {"start_s": -1.0}, "'metrics.start_s': -1 is outside [0, 2]"),
    (("metrics",), {"end_s": 2.5}, "'metrics.end_s': 2.5 is outside [0, 2]"),
    (("request", "points"), [[0.0, 2e5]],
     "'request.points[0][1]': 200000 is outside [-100000, 100000]"),
    (("request", "points"), [[1.0, 0.0], [0.5, 1.0]],
     "'request.points[1]': time 0.5 s goes back from 1 s: times must not decrease"),
    (("request",), {}, "'request.points': missing required key"),
    (("initial",), 5, "'initial': expected a table"),
    (("initial", "contact"), "up", "'initial.contact': 'up': use 'positive' or 'negative'"),
    (("initial", "colour"), 1,
     "'initial.colour': unknown key; allowed: contact, engine_speed_rpm"),
    (("initial", "contact"), _DELETE, "'initial.contact': missing required key"),
    (("colour",), 1, ("'colour': unknown key; allowed: controller, description, duration_s, gear, "
                      "initial, metrics, name, parameters, request, road, sensors, tcc")),
    (("duration_s",), _DELETE, "'duration_s': missing required key"),
    (("name",), 3, "'name': expected a non-empty string"),
    (("name",), "  ", "'name': expected a non-empty string"),
    (("description",), 3, "'description': expected a string"),
    (("gear",), 11, "'gear': 11 is not a gear: use 1..10 or 'R'"),
    (("tcc", "points"), [[0.0, 10.0]], "'tcc': give either capacity_nm or points, not both"),
    (("tcc",), {"points": [[0.0, -1.0]]}, "'tcc.points': capacities must be ≥ 0 N·m"),
    (("tcc",), {"points": [[0.0, 1.0], [1.0, -1e-9]]},
     "'tcc.points': capacities must be ≥ 0 N·m"),
    (("parameters",), 5, "'parameters': expected a table of \"group.field\" = value"),
    (("parameters",), {"vehicle.mass": -1.0},
     "'parameters.\"vehicle.mass\"': -1.0 is invalid: expected a number in [500, 20000]"),
    (("metrics",), {"start_s": 1.5, "end_s": 1.0},
     "'metrics.end_s': 1 s must be after metrics.start_s = 1.5 s"),
    (("metrics",), {"start_s": 2.0}, "'metrics.end_s': 2 s must be after metrics.start_s = 2 s"),
    (("metrics",), {"end_s": 0.0}, "'metrics.end_s': 0 s must be after metrics.start_s = 0 s"),
    (("metrics",), [1.0], "'metrics': expected a table"),
]


# (ids by position and key: a value's repr may hold a memory address, which would change the
# test's id between collections)
@pytest.mark.parametrize(("path", "value", "message"), _MESSAGES,
                         ids=[f"{i}-{m.partition(':')[0]}" for i, (*_, m) in enumerate(_MESSAGES)])
def test_every_refusal_reads_in_full(path, value, message):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(_mutate(path, value), "s.toml")
    assert str(err.value) == f"s.toml: {message}"
    key, _, reason = message.partition(": ")
    assert (err.value.key, err.value.reason, err.value.source) == (key.strip("'"), reason,
                                                                   "s.toml")
    # without a file the message is the key and the reason alone
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(_mutate(path, value))
    assert str(err.value) == message and err.value.source == ""


def test_a_root_that_is_not_a_table_is_refused():
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict([GOOD], "s.toml")
    assert str(err.value) == "s.toml: '<root>': expected a table"


def test_what_a_file_leaves_out_takes_its_documented_default():
    """No [tcc], [road], [metrics], description or [parameters]: the clutch holds 700 N·m from
    t = 0, flat road, no wind, no window, no overrides; the name is stripped; 'R' is reverse."""
    d = copy.deepcopy(GOOD)
    for k in ("tcc", "road"):
        del d[k]
    d["name"] = "  padded  "
    s = scenario_from_dict(d, "s.toml")
    assert s.tcc_points == ((0.0, 700.0),)
    assert (s.grade_percent, s.wind_speed) == (0.0, 0.0)
    assert s.metrics_window is None and s.parameter_overrides == {} and s.description == ""
    assert s.name == "padded" and s.source == "s.toml" and s.gear == 5
    assert s.duration == 2.0 and s.contact == "negative"
    # reference: 2090 rpm · 2π/60
    assert s.engine_speed == pytest.approx(2090 * 2 * math.pi / 60, rel=1e-15)
    assert s.request_points == tuple(tuple(p) for p in GOOD["request"]["points"])
    assert scenario_from_dict(_mutate(("gear",), "R")).gear == "R"
    # a window with one end given runs to the other end of the run
    assert scenario_from_dict(_mutate(("metrics",), {"start_s": 0.5})).metrics_window == \
        (0.5, 2.0)
    assert scenario_from_dict(_mutate(("metrics",), {"end_s": 1.5})).metrics_window == \
        (0.0, 1.5)


def test_what_a_file_gives_is_kept():
    d = _mutate(("tcc",), {"points": [[0.0, 700.0], [1.0, 0.0]]})
    d["road"] = {"grade_percent": -4.5, "wind_mps": 3.0}
    d["description"] = "a test"
    d["parameters"] = {"vehicle.mass": 3000.0}
    s = scenario_from_dict(d)
    assert s.tcc_points == ((0.0, 700.0), (1.0, 0.0))
    assert (s.grade_percent, s.wind_speed, s.description) == (-4.5, 3.0, "a test")
    assert s.parameter_overrides == {"vehicle.mass": 3000.0}
    assert scenario_from_dict(_mutate(("tcc",), {"capacity_nm": 0.0})).tcc_points == \
        ((0.0, 0.0),)


def test_a_file_that_is_missing_or_not_toml_names_itself(tmp_path):
    p = tmp_path / "x.toml"
    p.write_text("name = \n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(p)
    assert (err.value.key, err.value.source) == ("<file>", str(p))
    assert err.value.reason.startswith("not valid TOML: ")
    missing = tmp_path / "missing.toml"
    with pytest.raises(ScenarioError) as err:
        load_scenario(missing)
    assert str(err.value) == f"{missing}: '<file>': no such file"
    good = tmp_path / "good.toml"
    good.write_text('name = "g"\ngear = 5\nduration_s = 2.0\n[initial]\nengine_speed_rpm = 2090\n'
                    'contact = "negative"\n[request]\npoints = [[0.0, -30.0]]\n')
    assert load_scenario(good).source == str(good)


def test_a_shipped_scenario_is_found_by_its_name_or_its_file_and_nothing_else():
    from torqueshape.experiments.scenario import SCENARIO_DIR, scenario_by_name

    by_name = scenario_by_name("tip-in-traversal-500")
    assert by_name.name == "tip-in-traversal-500"
    stem = next(p.stem for p in SCENARIO_DIR.glob("*.toml")
                if load_scenario(p).name == "tip-in-traversal-500")
    assert scenario_by_name(stem).name == by_name.name
    with pytest.raises(ScenarioError) as err:
        scenario_by_name("no-such-run")
    assert str(err.value) == "'<name>': no shipped scenario named 'no-such-run'"


def test_a_scenario_changed_is_a_new_scenario_and_the_old_one_stands():
    from torqueshape.plant.parameters import DrivelineParams

    s = scenario_from_dict(GOOD)
    t = s.with_request([[0.0, 10.0], [2.0, 10.0]], name="other")
    assert (t.name, t.request_points) == ("other", ((0.0, 10.0), (2.0, 10.0)))
    assert (s.name, s.request_points) == ("t", tuple(tuple(p) for p in GOOD["request"]["points"]))
    assert t.gear == s.gear and t.duration == s.duration
    base = DrivelineParams().with_overrides({"vehicle.mass": 3000.0})
    u = s.with_parameters(base)
    assert u.params().vehicle.mass == 3000.0 and s.params().vehicle.mass != 3000.0


def test_the_controllers_model_is_its_own_not_the_trucks(tmp_path):
    """[parameters] changes the truck only; [controller.parameters] the controllers' model,
    which is what the harness hands them (a towing truck the controller does not know of)."""
    from torqueshape.controllers.baselines import PassThrough
    from torqueshape.experiments.closed_loop import run_closed_loop

    text = (SCENARIO_DIR / "seed-3.1.1.2-tip-in-positive-500.toml").read_text()
    path = tmp_path / "s.toml"
    path.write_text(text + '\n[parameters]\n"vehicle.mass" = 5000.0\n'
                    '[controller.parameters]\n"vehicle.mass" = 3000.0\n')
    s = load_scenario(path)
    assert s.params().vehicle.mass == 5000.0
    assert s.controller_params().vehicle.mass == 3000.0

    class Spy(PassThrough):
        def reset(self, context):
            super().reset(context)
            self.seen_mass = context.params.vehicle.mass

    spy = Spy()
    run_closed_loop(s.with_request([[0.0, 50.0], [0.2, 50.0]]), spy)
    assert spy.seen_mass == 3000.0
    bare = load_scenario(SCENARIO_DIR / "seed-3.1.1.2-tip-in-positive-500.toml")
    assert bare.with_parameters(s.params()).controller_params().vehicle.mass == (
        bare.params().vehicle.mass)
    path.write_text(text + '\n[controller.parameters]\n"vehicle.mass" = -1.0\n')
    with pytest.raises(ScenarioError, match=r'controller\.parameters\."vehicle\.mass"'):
        load_scenario(path)

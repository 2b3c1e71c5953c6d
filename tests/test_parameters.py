"""Parameter sets: defaults, TOML round trip, overrides by name, one clear error per bad value."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from torqueshape.core.errors import ParameterError
from torqueshape.plant.parameters import DrivelineParams, validate_gear

# (dotted name, spec) for every real-valued field: each has a physical range
_SPECS = [
    (f"{g.name}.{f.name}", f.metadata["spec"])
    for g in dataclasses.fields(DrivelineParams)
    for f in dataclasses.fields(g.default_factory())
    if f.metadata["spec"].kind == "number"
]
# (dotted name, allowed-range text) for every field bounded below at 0
_RANGED = [(n, sp.interval()) for n, sp in _SPECS if sp.lo == 0.0]


def test_defaults_are_the_seed_truck(params):
    assert params.transmission.ratios[4] == 1.520
    assert params.gear_ratio(5) == 1.520
    assert params.gear_ratio("R") == -4.866
    assert params.final_drive.ratio == 3.55
    assert params.transmission.backlash_deg == 5.0
    assert params.final_drive.backlash_deg == 2.0
    assert 2350 <= params.vehicle.mass <= 2450
    # reference: the seed's tire, P265/70R17 (0.39 m to the nearest cm in the report)
    assert params.tire.rolling_radius == pytest.approx(0.39, abs=0.01)


def test_toml_round_trip(tmp_path, params):
    changed = params.with_overrides({"vehicle.mass": 2450.0, "final_drive.backlash_deg": 3.0,
                                     "torque_converter.fluid_coupling": False})
    path = tmp_path / "truck.toml"
    changed.save(path)
    assert DrivelineParams.load(path) == changed
    assert DrivelineParams.load(path) != params


def test_partial_file_keeps_defaults(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[vehicle]\nmass = 2000.0\n")
    loaded = DrivelineParams.load(path)
    assert loaded.vehicle.mass == 2000.0
    assert loaded.engine == DrivelineParams().engine


def test_override_by_dotted_name(params):
    p2 = params.with_overrides({"driveshaft.stiffness_left": 15000})
    assert p2.driveshaft.stiffness_left == 15000.0
    assert p2.driveshaft.stiffness_right == params.driveshaft.stiffness_right


@pytest.mark.parametrize("bad", ["nope.mass", "vehicle.weight", "vehicle"])
def test_unknown_names_are_rejected(params, bad):
    with pytest.raises(ParameterError) as err:
        params.with_overrides({bad: 1.0})
    assert bad in str(err.value)


@given(
    field=st.sampled_from(_RANGED),
    bad=st.one_of(
        st.sampled_from([math.nan, math.inf, -math.inf, "12", None]),
        st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False),
    ),
)
def test_every_invalid_value_names_its_field_value_and_range(field, bad):
    name, rng = field
    with pytest.raises(ParameterError) as err:
        DrivelineParams().with_overrides({name: bad})
    msg = str(err.value)
    assert err.value.field == name and name in msg
    assert rng in msg


def test_every_real_parameter_has_a_finite_physical_range_holding_its_default_and_studies():
    """Both ends finite; the default inside, and ±30% about it (the sensitivity studies'
    spread) too, except where physics pins the value (gravity, the coupling point's ratio)."""
    defaults = DrivelineParams()
    for name, sp in _SPECS:
        group, field = name.split(".")
        v = getattr(getattr(defaults, group), field)
        assert sp.lo is not None and sp.hi is not None and math.isfinite(sp.hi), name
        assert sp.lo <= v <= sp.hi, name
        if name not in ("vehicle.gravity", "torque_converter.coupling_speed_ratio"):
            assert sp.lo <= 0.7 * v and 1.3 * v <= sp.hi, name


@pytest.mark.parametrize(("name", "value"), [("transmission.backlash_deg", 1e9),
                                             ("vehicle.mass", 1e-9),
                                             ("final_drive.stiffness", 1e12),
                                             ("tire.rolling_radius", 40.0)])
def test_a_value_far_out_of_physics_is_refused_naming_the_field_and_its_range(name, value):
    """Before: a backlash of 1e9° or a mass of 1e-9 kg ran into the solver ("Newton did not
    converge") without naming the field."""
    with pytest.raises(ParameterError) as err:
        DrivelineParams().with_overrides({name: value})
    spec = dict(_SPECS)[name]
    assert err.value.field == name and spec.interval() in str(err.value)


@given(data=st.data())
def test_just_outside_either_end_of_a_range_is_refused(data):
    name, sp = data.draw(st.sampled_from(_SPECS))
    span = sp.hi - sp.lo
    bad = data.draw(st.sampled_from([sp.lo - 1e-3 * span - 1e-12, sp.hi + 1e-3 * span]))
    with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
        DrivelineParams().with_overrides({name: bad})
    for ok in (sp.lo if not sp.lo_open else sp.lo + 1e-3 * span, sp.hi):
        DrivelineParams().with_overrides({name: ok})


@given(field=st.sampled_from([n for n, sp in _SPECS if sp.lo > 0.0 or sp.lo_open]))
def test_zero_is_invalid_where_a_positive_value_is_needed(field):
    with pytest.raises(ParameterError, match=field.replace(".", r"\.")):
        DrivelineParams().with_overrides({field: 0.0})


def test_zero_damping_and_backlash_are_allowed(params):
    p2 = params.with_overrides({"tire.damping": 0.0, "final_drive.backlash_deg": 0.0})
    assert p2.tire.damping == 0.0


def test_gear_ratio_list_must_hold_ten_positive_ratios(params):
    with pytest.raises(ParameterError, match=r"transmission\.ratios"):
        params.with_overrides({"transmission.ratios": [4.0, 3.0]})
    with pytest.raises(ParameterError, match=r"transmission.ratios\[2\]"):
        params.with_overrides({"transmission.ratios": [4, 3, -2, 1.7, 1.5, 1.2, 1, 0.8, 0.7, 0.6]})


def test_full_load_curve_must_be_consistent(params):
    with pytest.raises(ParameterError, match="full_load_speed_rpm"):
        params.with_overrides({"engine.full_load_speed_rpm": [1000, 900, 2000, 3000, 4500, 6000,
                                                              7000]})
    with pytest.raises(ParameterError, match="full_load_torque"):
        params.with_overrides({"engine.full_load_torque": [100.0, 200.0]})


@given(gear=st.one_of(st.integers(-5, 20), st.sampled_from(["R", "reverse", "x", "11", 2.5])))
def test_gear_outside_one_to_ten_or_reverse_is_rejected(gear):
    ok = gear in ("R", "reverse", -1) or (isinstance(gear, int) and 1 <= gear <= 10)
    if ok:
        assert validate_gear(gear) in (*range(1, 11), "R")
    else:
        with pytest.raises(ParameterError, match="gear"):
            validate_gear(gear)
    if isinstance(gear, int) and not ok:
        with pytest.raises(ParameterError, match=r"1\.\.10 or 'R'"):
            DrivelineParams().gear_ratio(gear)


def test_bad_toml_file_names_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[vehicle\nmass = 1")
    with pytest.raises(ParameterError, match=r"broken\.toml"):
        DrivelineParams.load(path)

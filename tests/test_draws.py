"""The Monte Carlo draws: seeded, inside their ranges, stratified, applied to the truck and
the sensors only, and paired with `none` on the same truck."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torqueshape.core.errors import ParameterError
from torqueshape.experiments.draws import SPREAD, draws, paired_runs
from torqueshape.experiments.scenario import LIBRARY_DIR, load_scenario, scenario_by_name


def test_the_same_seed_gives_the_same_draws_and_another_seed_others():
    a, b, c = draws(10, 5), draws(10, 5), draws(10, 6)
    assert [d.factors for d in a] == [d.factors for d in b]
    assert [d.sensors for d in a] == [d.sensors for d in b]
    assert [d.factors for d in a] != [d.factors for d in c]
    assert len({d.sensors.seed for d in a}) == 10  # each draw its own noise


def test_every_factor_covers_its_range_once_per_stratum():
    n = 40
    sample = draws(n, 11)
    for name, (lo, hi) in SPREAD.items():
        v = np.array([d.factors[name] for d in sample])
        assert np.all((v >= lo) & (v <= hi)), name
        strata = np.floor((v - lo) / (hi - lo) * n).astype(int)
        assert sorted(strata) == list(range(n)), name  # Latin hypercube: one per stratum


def test_a_draw_changes_the_truck_and_the_sensors_not_the_controllers_model():
    towing = load_scenario(LIBRARY_DIR / "tip-in-towing-500.toml")
    d = draws(1, 3)[0]
    s = d.apply(towing)
    f = d.factors
    assert s.params().vehicle.mass == pytest.approx(towing.params().vehicle.mass * f["mass"])
    assert s.params().final_drive.backlash_deg == pytest.approx(
        towing.params().final_drive.backlash_deg * f["backlash"])
    assert s.params().driveshaft.stiffness_left == pytest.approx(
        towing.params().driveshaft.stiffness_left * f["half_shaft_stiffness"])
    assert s.controller_params() == towing.controller_params()
    assert s.sensors.kind == "production"
    assert s.sensors.torque.bias_nm == pytest.approx(f["torque_bias_nm"])
    assert s.name == "tip-in-towing-500#0"


def test_bad_draw_settings_are_refused():
    with pytest.raises(ParameterError, match=r"draws\.n"):
        draws(0, 1)
    with pytest.raises(ParameterError, match=r"draws\.seed"):
        draws(3, -1)


@pytest.mark.slow
def test_each_controller_is_paired_with_none_on_the_same_truck():
    rows = paired_runs(scenario_by_name("tip-in-traversal-500"), ("pid",), draws(2, 9))
    assert [(r["draw"], r["controller"]) for r in rows] == [
        (0, "none"), (0, "pid"), (1, "none"), (1, "pid")]
    for i in (0, 2):
        none, pid = rows[i], rows[i + 1]
        assert none["clunk_vs_none"] == 1.0
        assert pid["clunk_vs_none"] == pytest.approx(pid["clunk_rad_s"] / none["clunk_rad_s"])
        assert none["backlash"] == pid["backlash"]
        assert math.isfinite(pid["response_loss_s"])
    # two trucks: `none`'s clunk differs between them
    assert rows[0]["clunk_rad_s"] != rows[2]["clunk_rad_s"]

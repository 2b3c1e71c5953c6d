"""The best rise from a run's last closure: replay, model, linear program, plant replay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torqueshape.controllers import registry
from torqueshape.core.errors import ParameterError
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.compare import metrics_row, reference_acceleration
from torqueshape.experiments.rise_limits import (
    CommandReplay,
    rise_floor,
    rise_problem,
    run_commands,
    solve_rise,
)
from torqueshape.experiments.scenario import SCENARIO_DIR, load_scenario, scenario_by_name
from torqueshape.reduced.two_inertia import build_reduced


@pytest.fixture(scope="module")
def gear8():
    s = load_scenario(SCENARIO_DIR / "tip-in-gear8-500.toml")
    ref = reference_acceleration(s)
    none = metrics_row(run_closed_loop(s, registry.make("none")), ref).metrics
    pid = run_closed_loop(s, registry.make("pid"))
    return s, none, pid, rise_problem(s, pid)


@pytest.mark.slow
def test_a_replay_of_a_runs_commands_is_the_run(gear8):
    """The floor starts from the run's own state: sending its commands back reproduces it."""
    s, _, pid, _ = gear8
    rep = run_closed_loop(s, CommandReplay(run_commands(pid)))
    assert [(e.time, e.element, e.kind) for e in rep.trace.events] == [
        (e.time, e.element, e.kind) for e in pid.trace.events]
    np.testing.assert_array_equal(rep.trace["vehicle_acceleration"],
                                  pid.trace["vehicle_acceleration"])


@pytest.mark.slow
def test_the_rise_model_follows_the_full_plant_from_the_closure(gear8):
    """Under the run's own commands the reduced model's acceleration stays within 0.08 m/s² of
    the full plant's for 0.4 s after the closure (about a tenth of the rise)."""
    *_, P = gear8
    assert P.t_start >= P.t_closure > P.t_start - 0.01
    assert P.model_error < 0.08
    own = P.acceleration(P.own)
    # reference: the run's final acceleration; the model's error against the plant (< 0.08 m/s²
    # above) is at most 2% of the rise at its end, where the shafts have settled
    assert own[-1] == pytest.approx(P.a_final, abs=0.02 * (P.a_final - P.a_start))


@pytest.mark.slow
def test_the_runs_own_rise_is_a_candidate_and_more_time_never_costs(gear8):
    """The constraints are never tighter than the run's own: with the response limit at the
    model's own 90% crossing the floor is at most the own rise's shuffle on the model, and is
    the shuffle of the commands it returns; a later limit gives no higher floor, a limit before
    the closure none."""
    s, _, _, P = gear8
    L = build_reduced(s.params(), s.gear).lumped
    limits = (L.motoring_torque, L.max_torque)
    own = P.acceleration(P.own)
    target = P.a_start + 0.9 * (P.a_final - P.a_start)
    k = P.acting[np.argmax(own[P.acting] >= target)]
    assert own[k] >= target
    limit = P.time[k] - P.t_change
    floor, commands, *_ = solve_rise(P, limit, 20.0, limits)
    assert commands and floor <= P.shuffle(P.own) + 1e-9
    # the floor is the shuffle of its own commands, and they meet the 90% line in time
    best = np.array(commands)
    # reference: the LP's own objective, recomputed: the solver's optimality tolerance 1e-9
    assert floor == pytest.approx(P.shuffle(best), abs=1e-6)
    reach = P.acceleration(best)[P.acting]
    assert np.any(reach[P.time[P.acting] <= P.t_change + limit + 1e-9] >= target - 1e-9)
    later = solve_rise(P, limit + 0.03, 20.0, limits).floor
    assert later <= floor + 1e-9
    early, none_, *_ = solve_rise(P, P.t_start - P.t_change - 0.01, 20.0, limits)
    assert math.isnan(early) and none_ == ()


@pytest.mark.slow
def test_the_best_rise_keeps_the_limits_and_the_lash_closed_on_the_plant(gear8):
    """At `none` + 150 ms in 8th gear: the optimum's commands keep the torque range and the
    rate limit from the run's last command; replayed on the full plant the lash stays closed
    (the same last closure and clunk) and the response is met."""
    s, none, pid, _ = gear8
    limit = none["response_time_s"] + 0.15
    rf = rise_floor(s, pid, limit, corrections=1)
    L = build_reduced(s.params(), s.gear).lumped
    u = np.array(rf.commands)
    assert u.size and L.motoring_torque - 1e-6 <= u.min() and u.max() <= L.max_torque + 1e-6
    cmds = run_commands(pid)
    ks = round((rf.start_s + reference_acceleration(s)[0]) / 0.01)
    assert np.abs(np.diff(np.r_[cmds[ks - 1], u])).max() <= 50.0 + 1e-6
    own = metrics_row(pid, reference_acceleration(s)).metrics
    rep = rf.replayed
    assert rep["clunk_rad_s"] == pytest.approx(own["clunk_rad_s"])
    assert rep["last_closure_s"] == pytest.approx(pid.trace.closures()[-1].time
                                                  - reference_acceleration(s)[0])
    assert rep["response_time_s"] <= limit + 1e-9
    assert rf.contact_margin == pytest.approx(20.0) and 0.02 <= rf.overshoot < 0.5


@pytest.mark.slow
def test_bad_settings_and_runs_are_refused(gear8):
    s, _, pid, _ = gear8
    with pytest.raises(ParameterError, match=r"limits\.contact_margin"):
        rise_floor(s, pid, 0.45, contact_margin=-1.0)
    with pytest.raises(ParameterError, match=r"limits\.corrections"):
        rise_floor(s, pid, 0.45, corrections=1.5)
    positive = scenario_by_name("tip-in-positive-500")
    run = run_closed_loop(positive, registry.make("none"))
    assert not run.trace.closures()
    with pytest.raises(ParameterError, match=r"limits\.result"):
        rise_floor(positive, run, 0.45)

"""The MPC prototype (issue 7, work in progress): sound closed loop and state mapping."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.mpc import LinearMpc, MpcSettings, reduced_state
from experiments.closed_loop import run_closed_loop
from experiments.scenario import scenario_by_name
from plant.errors import ParameterError
from plant.model import build_model
from plant.steady_state import solve_operating_point
from reduced.validate import build_reduced

from conftest import RPM


def test_full_state_maps_onto_the_reduced_state(params):
    op = solve_operating_point(params, 5, 2090 * RPM, 120.0, contact="positive")
    z = reduced_state(build_model(7).state_names, op.x, params, 5)
    red = build_reduced(params, 5)
    want = red.steady_state(2090 * RPM, 120.0, "positive")
    assert z[0] == pytest.approx(want[0]) and z[1] == pytest.approx(want[1], rel=1e-9)
    a = red.lumped.half_gap
    # the twist beyond the lumped flank: the same series compliance, within the Dahl share
    assert (z[2] - a) == pytest.approx(want[2] - a, rel=0.5)
    assert z[2] > a


def test_mpc_closed_loop_respects_its_hard_constraints():
    s = scenario_by_name("tip-in-traversal-500")
    ctrl = LinearMpc()
    res = run_closed_loop(s, ctrl)
    assert res.fallbacks == 0
    cmd = res.trace["torque_request"]
    p = s.params()
    assert cmd[1:].min() >= p.engine.motoring_torque - 1e-6  # [0]: the request held before
    rate = np.abs(np.diff(cmd[::10]))  # one value per 10 ms period on the 1 ms trace
    assert rate.max() <= MpcSettings().torque_rate_limit * 0.01 + 1e-6
    assert len(res.solve_times_ms) == round(s.duration / 0.01)


def test_mpc_settings_are_validated():
    with pytest.raises(ParameterError, match=r"mpc\.horizon"):
        MpcSettings(horizon=2)
    with pytest.raises(ParameterError, match=r"mpc\.solver"):
        MpcSettings(solver="gurobi")

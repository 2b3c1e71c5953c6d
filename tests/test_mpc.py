"""The MPC: state mapping, hard constraints, settings, a changed plant, the condensed QP."""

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

from conftest import RPM, perturbed_plant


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


def _robustness_run(params, backlash, stiffness, mass):
    """none and mpc on the seed tip-in with the plant changed; the MPC keeps its nominal
    model (its context carries the nominal parameters)."""
    from dataclasses import replace

    from controllers.baselines import PassThrough
    from experiments.compare import reference_acceleration
    from experiments.metrics import drivability_metrics, oscillation

    plant = perturbed_plant(params, backlash, stiffness, mass)
    s = scenario_by_name("tip-in-traversal-500").with_parameters(plant)

    class Nominal(LinearMpc):
        def reset(self, context):
            super().reset(replace(context, params=params))

    t0, a_final = reference_acceleration(s)
    out = {}
    for name, ctrl in (("none", PassThrough()), ("mpc", Nominal())):
        res = run_closed_loop(s, ctrl)
        m = drivability_metrics(res.trace, t_change=t0, a_final=a_final, gear_ratio=1.52)
        osc = oscillation(res.trace.time, res.trace["vehicle_acceleration"])
        out[name] = (m["clunk_rad_s"], float(np.ptp(osc[res.trace.time > 2.5])), res.fallbacks)
    return out


@pytest.mark.parametrize(("backlash", "stiffness", "mass"), [(0.7, 0.8, 0.85), (1.3, 1.2, 1.15)])
def test_mpc_stays_stable_on_a_changed_plant(params, backlash, stiffness, mass):
    out = _robustness_run(params, backlash, stiffness, mass)
    assert out["mpc"][2] == 0 and out["mpc"][1] < 0.05  # no fallback, settled: no instability
    assert out["mpc"][0] < out["none"][0]


@pytest.mark.xfail(strict=True, reason="measured on the four +30%-backlash corners: the MPC "
                   "cuts clunk by only 16-20% (4.1-4.2 -> 3.4 rad/s; target 60%): the real flank "
                   "comes after the predicted contact, past the soft landing")
def test_mpc_cuts_clunk_60_percent_with_more_backlash(params):
    out = _robustness_run(params, 1.3, 1.0, 1.0)
    assert out["mpc"][0] <= 0.4 * out["none"][0]


def test_condensed_prediction_equals_rolling_the_pwa_model(params):
    """The QP's Δω rows, applied to the plan itself, reproduce the PWA roll-out under it: an
    independent NumPy simulation of the same modes."""
    import casadi as ca

    from controllers.mpc import MpcSettings, build_problem
    from controllers.mpc_qp import qp_data_function

    pr = build_problem(MpcSettings(), params, 5, 0.01)
    N = pr.shape.horizon
    rng = np.random.default_rng(3)
    z0 = np.concatenate([[220.0, 219.0, -0.29, -10.0], np.full(pr.pwa.delay_steps, -10.0)])
    plan = np.clip(np.cumsum(rng.uniform(-5, 30, N)), -10, 400)
    out = qp_data_function(pr.shape)(z0, plan, np.full(N, 100.0), -10.0, *pr.model, pr.p)
    A, uba, modes = (np.array(ca.densify(out[i])) for i in (2, 4, 7))
    z, dws = z0.copy(), []
    for u in plan:
        z = pr.pwa.step(z, u)
        dws.append(z[0] - z[1])
    code = {"positive": 1, "gap": 0, "negative": -1}
    want_modes = [code[pr.pwa.mode_of(z0)]]
    zz = z0.copy()
    for u in plan:
        zz = pr.pwa.step(zz, u)
        want_modes.append(code[pr.pwa.mode_of(zz)])
    assert modes.ravel().tolist() == want_modes
    assert 1 in want_modes and 0 in want_modes  # the plan crosses the gap: a real test
    # landing rows: R·U − s ≤ ω − off  ⇒  R·U + off = Δω predicted; with U = plan it is exact
    rows = A[N:2 * N, :N]
    land = np.isfinite(uba[N:2 * N].ravel())
    assert land.any()
    pred = rows @ plan + (0.0 - (uba[N:2 * N].ravel() - MpcSettings().landing_speed))
    np.testing.assert_allclose(pred[land], np.array(dws)[land], rtol=1e-9, atol=1e-9)

"""The MPC: state mapping, hard constraints, settings, a changed plant, the condensed QP."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from torqueshape.controllers import mpc_qp
from torqueshape.controllers.mpc import MpcSettings, OracleMpc, reduced_state
from torqueshape.controllers.mpc_qp import MODE_ORDER
from torqueshape.core.errors import ParameterError
from torqueshape.core.units import REFERENCE_ENGINE_SPEED
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name, scenario_from_dict
from torqueshape.experiments.targets import ALL_METRICS, TARGETS
from torqueshape.plant.model import build_model
from torqueshape.plant.steady_state import solve_operating_point
from torqueshape.reduced.two_inertia import build_reduced

from conftest import perturbed_plant


def test_full_state_maps_onto_the_reduced_state(params):
    op = solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, 120.0, contact="positive")
    z = reduced_state(build_model(7).state_names, op.x, params, 5)
    red = build_reduced(params, 5)
    want = red.steady_state(REFERENCE_ENGINE_SPEED, 120.0, "positive")
    # reference: the reduced model's own steady state: both are closed forms, round-off only
    assert z[0] == pytest.approx(want[0]) and z[1] == pytest.approx(want[1], rel=1e-9)
    a = red.lumped.half_gap
    # the twist beyond the lumped flank: the same series compliance but for the damper's Dahl
    # hysteresis, which the reduced model lumps as a spring k_h in parallel with k_d. Settled
    # from rest, the full plant's hysteresis torque is 0 and its damper twists by T/k_d, so
    # the lumped twist is short, by at most T·(1/k_d − 1/(k_d + k_h)) (part of T takes the
    # fluid path)
    tc = params.torque_converter
    k_d, k_h = tc.damper_stiffness, tc.hysteresis_stiffness
    short = (z[2] - a) - (want[2] - a)
    assert 0.0 < short <= 120.0 * (1.0 / k_d - 1.0 / (k_d + k_h))
    assert z[2] > a


@pytest.mark.slow
def test_mpc_closed_loop_respects_its_hard_constraints():
    s = scenario_by_name("tip-in-traversal-500")
    ctrl = OracleMpc()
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
    with pytest.raises(ParameterError, match=r"mpc\.approach_stages"):
        MpcSettings(approach_stages=2.5)
    with pytest.raises(ParameterError, match=r"mpc\.max_solves"):
        MpcSettings(max_solves=0)
    with pytest.raises(ParameterError, match=r"mpc\.seed_departure"):
        MpcSettings(seed_departure="yes")
    with pytest.raises(ParameterError, match=r"mpc\.landing_speed_final_drive"):
        MpcSettings(landing_speed_final_drive=-1.0)


def _robustness_run(params, backlash, stiffness, mass):
    """none and mpc on the seed tip-in with the plant changed; the MPC keeps its nominal
    model (the harness hands it the scenario's controller model, not the truck's)."""
    from torqueshape.controllers.baselines import PassThrough
    from torqueshape.experiments.compare import reference_acceleration
    from torqueshape.experiments.metrics import drivability_metrics, oscillation

    plant = perturbed_plant(params, backlash, stiffness, mass)
    s = scenario_by_name("tip-in-traversal-500").with_parameters(plant)

    t0, a_final = reference_acceleration(s)
    out = {}
    for name, ctrl in (("none", PassThrough()), ("mpc", OracleMpc())):
        res = run_closed_loop(s, ctrl)
        m = drivability_metrics(res.trace, t_change=t0, a_final=a_final, gear_ratio=1.52)
        osc = oscillation(res.trace.time, res.trace["vehicle_acceleration"])
        out[name] = (m["clunk_rad_s"], float(np.ptp(osc[res.trace.time > 2.5])), res.fallbacks)
    return out


@pytest.mark.slow
@pytest.mark.parametrize(("backlash", "stiffness", "mass"), [(0.7, 0.8, 0.85), (1.3, 1.2, 1.15),
                                                             (0.7, 1.2, 0.85)])
def test_mpc_stays_stable_on_a_changed_plant(params, backlash, stiffness, mass):
    """Stable on every corner, the (0.7, 1.2, 0.85) one included: there it misses the 60% cut
    (docs/mpc.md, 'Open defects': a lash smaller than the model's)."""
    out = _robustness_run(params, backlash, stiffness, mass)
    assert out["mpc"][2] == 0 and out["mpc"][1] < 0.05  # no fallback, settled: no instability
    assert out["mpc"][0] < out["none"][0]


@pytest.mark.slow
@pytest.mark.parametrize(("backlash", "stiffness", "mass"), [(1.3, 0.8, 0.85), (1.3, 1.2, 1.15)])
def test_mpc_cuts_clunk_60_percent_on_a_changed_plant(params, backlash, stiffness, mass):
    """The issue's robustness bound on the +30% backlash corners that were hardest: the real
    flank comes after the nominal one, and the MPC holds the approach until the lashes, not the
    nominal angle, say contact. (The −30% corner with stiff shafts misses it: docs/mpc.md,
    'Open defects'.)"""
    out = _robustness_run(params, backlash, stiffness, mass)
    assert out["mpc"][0] <= 0.4 * out["none"][0]


def _pwa_rollout(pr, z0, plan, direction):
    """An independent NumPy roll-out of the four-mode model: modes by φ, never back against
    ``direction``, the plastic impact where a step crosses φ_f upwards."""
    pwa = pr.pwa
    a, flank = pwa.half_gap, pwa.sub_gap_flank
    order = {"negative": -2, "gap_transmission": -1, "gap_final_drive": 1, "positive": 2}
    names = {v: k for k, v in order.items()}

    def code(phi):
        return 2 if phi > a else -2 if phi < -a else (-1 if phi < flank else 1)

    L = pr.lumped
    ratio = L.inertia_upstream_transmission / L.inertia_upstream_final_drive
    z, m = np.array(z0, float), code(z0[pwa.lash_index])
    modes, states = [m], []
    for u in plan:
        name = names[m]
        mode = pwa.modes[name] if name in pwa.modes else pwa.sub_gap_modes[name]
        z = mode.A @ z + mode.B.ravel() * u + mode.f
        raw = code(z[pwa.lash_index])
        m_next = max(m, raw) if direction > 0 else min(m, raw)
        if m < 0 and m_next > 0:
            z[0] = z[1] + ratio * (z[0] - z[1])
        m = m_next
        modes.append(m)
        states.append(z.copy())
    return np.array(modes), np.array(states)


def test_condensed_prediction_equals_rolling_the_pwa_model(params):
    """The QP's condensed model, applied to the plan itself, reproduces a NumPy roll-out of the
    same four modes under it (schedule, Δω, φ, T), through both sub-gaps and the contact."""
    from torqueshape.controllers.mpc import build_problem
    from torqueshape.controllers.mpc_qp import prediction_function, qp_data_function

    pr = build_problem(MpcSettings(), params, 5, 0.01)
    N = pr.shape.horizon
    rng = np.random.default_rng(3)
    z0 = np.concatenate([[220.0, 219.0, -0.29, -10.0], np.full(pr.pwa.delay_steps, -10.0)])
    plan = np.clip(np.cumsum(rng.uniform(-5, 30, N)), -10, 400)
    request = np.full(N, 100.0)
    args = (request, -10.0, *pr.model, pr.p)
    modes = np.array(qp_data_function(pr.shape)(z0, plan, *args)[7]).ravel()
    dw, phi, T = (np.array(x).ravel()
                  for x in prediction_function(pr.shape)(z0, plan, plan, *args))
    want_modes, states = _pwa_rollout(pr, z0, plan, +1)
    assert modes.tolist() == want_modes.tolist()
    assert {-2, -1, 1, 2} <= set(want_modes.tolist())  # a real test: every mode on the way
    # reference: an independent NumPy roll-out of the same matrices: round-off over N stages
    np.testing.assert_allclose(dw, states[:, 0] - states[:, 1], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(phi, states[:, pr.pwa.lash_index], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(T, states[:, 3], rtol=1e-9, atol=1e-9)


def _synthetic_pwa(sub_gap: bool):
    """A 3-state model whose modes each have their own non-zero (mode i at (i, 0)), with or
    without the gap's sub-gap split."""
    from torqueshape.reduced.discretize import DiscreteMode, DiscretePWA

    def mode(name, i):
        A = np.eye(3)
        A[i, 0] += 0.5
        return DiscreteMode(name, A, np.full((3, 1), float(i)), np.full(3, float(i)))

    modes = {"positive": mode("positive", 1), "gap": mode("gap", 2),
             "negative": mode("negative", 0)}
    sub = {"gap_final_drive": mode("gap_final_drive", 2),
           "gap_transmission": mode("gap_transmission", 1)} if sub_gap else {}
    return DiscretePWA(0.01, 1, modes, ("omega_1", "lash_angle", "delivered_torque"),
                       ("u",), 0.1, 1, sub, -0.05)


def test_the_qp_sparsity_is_every_modes_pattern_and_a_model_without_sub_gaps_uses_the_gap():
    """A's sparsity is the union over the four modes (a non-zero of any one mode is kept); a
    model without the sub-gap split feeds its lumped gap mode to both halves."""
    pwa = _synthetic_pwa(sub_gap=False)
    shape = mpc_qp.shape_of(pwa, 4)
    want = {(i, i) for i in range(3)} | {(1, 0), (2, 0)}  # the diagonal, positive's, gap's
    assert set(shape.a_pattern) == want
    assert shape.sparsity().nnz() == len(want)
    args = mpc_qp.model_arguments(pwa)  # A per MODE_ORDER, then B, then f
    order = dict(zip(MODE_ORDER, range(4), strict=True))
    for half in ("gap_final_drive", "gap_transmission"):
        np.testing.assert_array_equal(args[order[half]], pwa.modes["gap"].A)
        np.testing.assert_array_equal(args[8 + order[half]], pwa.modes["gap"].f)
    split = mpc_qp.model_arguments(_synthetic_pwa(sub_gap=True))
    assert split[4 + order["gap_transmission"]][0] == 1.0  # its own B, not the gap's


def _along(pr, z0, U, modes):
    """z_1 … z_N under commands U along a fixed schedule ``modes`` (stages 0 … N), the impact
    where a stage crosses φ_f upwards: the model the condensed QP is affine in."""
    pwa, L = pr.pwa, pr.lumped
    ratio = L.inertia_upstream_transmission / L.inertia_upstream_final_drive
    names = {2: "positive", 1: "gap_final_drive", -1: "gap_transmission", -2: "negative"}
    z, out = np.array(z0, float), []
    for k, u in enumerate(U):
        name = names[modes[k]]
        mode = pwa.modes[name] if name in pwa.modes else pwa.sub_gap_modes[name]
        z = mode.A @ z + mode.B.ravel() * u + mode.f
        if modes[k] < 0 and modes[k + 1] > 0:
            z[0] = z[1] + ratio * (z[0] - z[1])
        out.append(z.copy())
    return np.array(out)


def _numpy_qp(pr, z0, plan, r, last):
    """The MPC's QP written out again in NumPy from the module docstring, for one (z0, plan,
    r, u₋₁): the cost J(U, S) and, per stage, the bound rows as callables of (U, S) with their
    bounds. Flags are decided on the plan's roll-out, as the QP does."""
    from torqueshape.controllers.mpc_qp import PARAMETERS

    P = dict(zip(PARAMETERS, np.asarray(pr.p, float), strict=True))
    pwa, N = pr.pwa, pr.shape.horizon
    d, li = pwa.delay_steps, pwa.lash_index
    a, flank, ratio = P["half_gap"], P["flank"], P["impact_ratio"]
    v_tx, v_fd, a_b = (P["landing_speed_transmission"], P["landing_speed_final_drive"],
                       P["approach_deceleration"])
    direction = 1 if r[-1] >= 0 else -1
    modes, rolled = _pwa_rollout(pr, z0, plan, direction)
    rows = []  # (stage, kind, lhs(U, S), lower, upper)
    for k in range(N):
        m0, m1 = modes[k], modes[k + 1]
        phi_bar, dw_bar = rolled[k, li], rolled[k, 0] - rolled[k, 1]
        reach = k >= d
        near = reach and k < d + P["approach_stages"]
        in_gap = m0 in (1, -1)
        land_pos, land_neg = reach and in_gap and m1 == 2, reach and in_gap and m1 == -2
        up = reach and m0 == -1 and m1 in (1, 2)
        down = reach and m0 == 1 and m1 in (-1, -2)
        closes = land_pos or land_neg or up or down
        low_next = m1 == -1
        approach = m1 in (1, -1) and near and not closes
        if closes:
            rising, c = land_pos or up, 0.0
            bound = ratio * v_tx if up else v_tx if land_neg else v_fd
        elif approach:
            rising = dw_bar > 0
            ahead = ((flank if low_next else a) - phi_bar if rising
                     else phi_bar - (-a if low_next else flank))
            bound = math.sqrt((v_tx if low_next else v_fd) ** 2 + 2 * a_b * max(ahead, 0.0))
            c = a_b / bound
        if closes or approach:
            sign = 1.0 if rising else -1.0
            value = sign * bound + c * phi_bar

            def lhs(U, S, k=k, c=c, sign=sign):
                z = _along(pr, z0, U, modes)[k]
                return (z[0] - z[1]) + c * z[li] - sign * S[k]

            rows.append((k, "speed", lhs, -math.inf if rising else value,
                         value if rising else math.inf))
        if land_pos:
            rows.append((k, "arrival", lambda U, S, k=k: _along(pr, z0, U, modes)[k][li] + S[k],
                         a, math.inf))
        if land_neg:
            rows.append((k, "arrival", lambda U, S, k=k: _along(pr, z0, U, modes)[k][li] - S[k],
                         -math.inf, -a))
    contact = np.isin(modes[1:], (2, -2))

    def cost(U, S):
        z = _along(pr, z0, U, modes)
        du = np.diff(np.concatenate([[last], U]))
        return float(np.sum(P["w_request"] * (U - r) ** 2 + P["w_delivered"] * (z[:, 3] - r) ** 2
                            + P["w_rate"] * du**2
                            + contact * P["w_twist_rate"] * (z[:, 0] - z[:, 1]) ** 2
                            + P["slack_penalty"] * S + S**2))

    return modes, rows, cost, P


@pytest.mark.parametrize("direction", [+1, -1])
def test_the_qp_is_the_mpc_problem_written_out_in_numpy(params, direction):
    """H, g, A and every bound of the condensed QP against an independent NumPy statement of the
    same problem (cost, rate rows, landing, braking-curve and arrival rows, bounds on U and S),
    on a tip-in and its tip-out mirror that pass every mode: the QP's cost differences and each
    row's value at random (U, S) agree with the NumPy ones (round-off only)."""
    from torqueshape.controllers.mpc import build_problem
    from torqueshape.controllers.mpc_qp import qp_data_function

    # weights away from 1 (w_delivered's default): a factor 2·w and 2/w would agree there
    settings = MpcSettings(w_request=0.07, w_delivered=2.5, w_rate=0.03, w_twist_rate=300.0)
    pr = build_problem(settings, params, 5, 0.01)
    N = pr.shape.horizon
    rng = np.random.default_rng(11)
    s = float(direction)
    z0 = np.concatenate([[220.0 + s, 220.0, -s * 0.29, -10.0 * s],
                         np.full(pr.pwa.delay_steps, -10.0 * s)])
    plan = s * np.clip(np.cumsum(rng.uniform(-5, 30, N)), -10, 400)
    r = np.full(N, 100.0 * s)
    last = -10.0 * s
    H, g, A, lba, uba, lbx, ubx, modes = (np.array(x) for x in qp_data_function(pr.shape)(
        z0, plan, r, last, *pr.model, pr.p))
    want_modes, rows, cost, P = _numpy_qp(pr, z0, plan, r, last)
    assert modes.ravel().tolist() == want_modes.tolist()
    kinds = {kind for _, kind, *_ in rows}
    assert kinds == {"speed", "arrival"}  # a real test: closures, approach and arrival rows
    # the bounds act in the direction of travel: upper bounds going up, lower going down
    assert any((lo == -math.inf) == (direction > 0) for _, kind, _, lo, _ in rows
               if kind == "speed")

    def qp_cost(x):
        return 0.5 * x @ H @ x + g.ravel() @ x

    xs = [np.concatenate([plan + rng.normal(0, 20, N), rng.uniform(0, 3, N)]) for _ in range(4)]
    for x1, x2 in itertools.pairwise(xs):
        # reference: the NumPy cost; the QP drops only the constant, so differences agree to
        # round-off of sums of ~1e6 (the torque terms at 100–400 N·m)
        assert qp_cost(x1) - qp_cost(x2) == pytest.approx(
            cost(x1[:N], x1[N:]) - cost(x2[:N], x2[N:]), rel=1e-8, abs=1e-6)
    # the hard bounds and the rate rows
    np.testing.assert_array_equal(lbx.ravel(), np.r_[np.full(N, P["torque_min"]), np.zeros(N)])
    np.testing.assert_array_equal(ubx.ravel(), np.r_[np.full(N, P["torque_max"]),
                                                     np.full(N, np.inf)])
    step = P["rate_step"]
    for x in xs:
        du = np.diff(np.concatenate([[0.0], x[:N]]))
        np.testing.assert_allclose((A @ x)[:N], du, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(lba.ravel()[:N], -step + last * (np.arange(N) == 0))
    np.testing.assert_allclose(uba.ravel()[:N], step + last * (np.arange(N) == 0))
    # every speed and arrival row: the QP's row minus its bound is the NumPy row minus its bound
    blocks = {"speed": N, "arrival": 2 * N}
    bounded = {(kind, k) for k, kind, *_ in rows}
    for k, kind, lhs, lo, hi in rows:
        i = blocks[kind] + k
        assert (lba.ravel()[i] == -np.inf) == (lo == -math.inf)
        assert (uba.ravel()[i] == np.inf) == (hi == math.inf)
        for x in xs:
            got, want = (A @ x)[i], lhs(x[:N], x[N:])
            bound_qp, bound = (uba.ravel()[i], hi) if hi < math.inf else (lba.ravel()[i], lo)
            # reference: the NumPy roll-out; speeds of ~10 rad/s, round-off over N stages
            assert got - bound_qp == pytest.approx(want - bound, rel=1e-9, abs=1e-9), (kind, k)
    for kind, base in blocks.items():
        for k in range(N):
            if (kind, k) not in bounded:  # no bound: an empty row, both sides open
                assert not np.any(A[base + k]) and lba.ravel()[base + k] == -np.inf
                assert uba.ravel()[base + k] == np.inf


def test_a_step_from_negative_contact_past_the_flank_is_the_transmissions_impact(params):
    """A stage that leaves negative contact and passes φ_f in one step crosses the
    transmission's flank too: its Δω after the step is r·Δω (the plastic impact of the engine
    group on the gear set, docs/mpc.md), as the NumPy roll-out says, not the contact mode's."""
    from torqueshape.controllers.mpc import build_problem
    from torqueshape.controllers.mpc_qp import prediction_function

    pr = build_problem(MpcSettings(), params, 5, 0.01)
    pwa, N = pr.pwa, pr.shape.horizon
    # 40 rad/s of Δω at the engine carries φ from just inside negative contact past φ_f
    z0 = np.concatenate([[260.0, 220.0, -pwa.half_gap - 1e-3, -10.0],
                         np.full(pwa.delay_steps, -10.0)])
    plan = np.full(N, -10.0)
    dw = np.array(prediction_function(pr.shape)(z0, plan, plan, np.full(N, 100.0), -10.0,
                                                *pr.model, pr.p)[0]).ravel()
    modes, states = _pwa_rollout(pr, z0, plan, +1)
    assert modes[0] == -2 and modes[1] > 0  # the case: one step from contact past φ_f
    m = pwa.modes["negative"]
    z1 = m.A @ z0 + m.B.ravel() * plan[0] + m.f
    L = pr.lumped
    ratio = L.inertia_upstream_transmission / L.inertia_upstream_final_drive
    assert ratio < 0.9  # the impact changes Δω: the two cases differ
    # reference: the impact map on the contact mode's own step, evaluated in NumPy (round-off)
    assert dw[0] == pytest.approx(ratio * (z1[0] - z1[1]), rel=1e-9)
    np.testing.assert_allclose(dw, states[:, 0] - states[:, 1], rtol=1e-9, atol=1e-9)


def test_speed_bounds_sit_where_the_schedule_closes_a_lash(params):
    """Closure rows bound Δω, in the direction of travel, by each lash's landing speed seen
    from the engine (×i_t for the transmission, after the impact ratio; ×i_t·i_fd for the final
    drive); none inside the delay."""
    import casadi as ca

    from torqueshape.controllers.mpc import build_problem
    from torqueshape.controllers.mpc_qp import PARAMETERS, prediction_function, qp_data_function

    st = MpcSettings()
    pr = build_problem(st, params, 5, 0.01)
    N, d = pr.shape.horizon, pr.pwa.delay_steps
    z0 = np.concatenate([[220.0, 219.0, -0.29, -10.0], np.full(d, -10.0)])
    plan = np.clip(-10 + 12.0 * np.arange(N), -10, 400)
    args = (np.full(N, 100.0), -10.0, *pr.model, pr.p)
    out = qp_data_function(pr.shape)(z0, plan, *args)
    uba, lba, modes = (np.array(ca.densify(out[i])).ravel() for i in (4, 3, 7))
    hi, lo = uba[N:2 * N], lba[N:2 * N]
    off_dw = np.array(prediction_function(pr.shape)(z0, plan, np.zeros(N), *args)[0]).ravel()
    P = dict(zip(PARAMETERS, pr.p, strict=True))
    i_t = params.gear_ratio(5)
    assert P["landing_speed_transmission"] == pytest.approx(st.landing_speed * i_t)
    assert P["landing_speed_final_drive"] == pytest.approx(
        st.landing_speed_final_drive * i_t * params.final_drive.ratio)
    assert np.all(np.isinf(hi[:d])) and np.all(np.isinf(lo[:d]))
    up = [k for k in range(N) if modes[k] == -1 and modes[k + 1] > 0]
    land = [k for k in range(N) if abs(modes[k]) == 1 and modes[k + 1] == 2]
    assert up and land and up[0] < land[0]
    # closing upwards: an upper bound only, on Δω itself (row R·U ≤ v − off)
    assert np.isinf(lo[up[0]]) and np.isinf(lo[land[0]])
    assert hi[up[0]] + off_dw[up[0]] == pytest.approx(P["impact_ratio"]
                                                      * P["landing_speed_transmission"])
    assert hi[land[0]] + off_dw[land[0]] == pytest.approx(P["landing_speed_final_drive"])


def test_four_mode_prediction_follows_the_full_plant_through_both_sub_gaps(params):
    """From the state at the start of the seed tip-in, the MPC's model rolled forward 300 ms
    under the commands then applied follows the full plant's Δω through both sub-gaps and the
    transmission's impact; the lumped gap mode does not."""
    from torqueshape.controllers.mpc_qp import prediction_function

    # the commands of the settings this bound was measured on (no rise shaping, final drive
    # landing at 0.6): on the defaults' commands the step after the impact is 0.48 rad/s (13%
    # of the peak) — the model's gear set leaves the final drive's flank at the impact, the
    # plant's 20 ms later, and the harder the push in between the larger the step
    ctrl = OracleMpc(MpcSettings(rise_rate=0.0, landing_speed_final_drive=0.6), record=True)
    run_closed_loop(scenario_by_name("tip-in-traversal-500"), ctrl)
    pr, N, k0 = ctrl.problem, ctrl.settings.horizon, 105
    z0, _, req, last = ctrl.recorded[k0][0]
    applied = np.array([u for _, u in ctrl.recorded[k0:k0 + N]])
    dw = np.array(prediction_function(pr.shape)(z0, applied, applied, req, last, *pr.model,
                                                pr.p)[0]).ravel()
    actual = np.array([ctrl.recorded[k0 + j][0][0][:2] for j in range(1, N + 1)])
    actual_dw = actual[:, 0] - actual[:, 1]
    assert actual_dw.max() > 2.0  # a real crossing, not a creep
    z, lumped = np.array(z0, float), []
    for u in applied:
        z = pr.pwa.step(z, u)
        lumped.append(z[0] - z[1])
    # the sub-gap modes follow the plant within 10% of its peak speed; the lumped one strays 30%+
    assert np.abs(dw - actual_dw).max() < 0.1 * actual_dw.max()
    assert np.abs(np.array(lumped) - actual_dw).max() > 0.3 * actual_dw.max()


def test_re_solving_on_the_solutions_schedule_stops_when_it_holds(params):
    """With ``max_solves`` > 1 the step poses the QP again on its solution's own schedule: a
    step that took k < max QPs returned commands whose roll-out follows the schedule they were
    solved on; with one QP the step never re-solves."""
    from torqueshape.controllers.mpc import step_function
    from torqueshape.controllers.mpc_qp import schedule_function

    ctrl = OracleMpc(record=True)
    run_closed_loop(scenario_by_name("tip-in-traversal-500"), ctrl)
    pr = ctrl.problem
    assert set(ctrl.solves) == {1}
    step3 = step_function(pr.shape, "daqp", False, 3)
    schedule = schedule_function(pr.shape)
    counts = []
    for (z0, plan, ref, last), _ in ctrl.recorded[95:140]:
        U, modes, solves = step3(z0, plan, ref, last, *pr.model, pr.p)
        k = round(float(solves))
        counts.append(k)
        own = np.array(schedule(z0, U, ref, *pr.model, pr.p)).ravel()
        if k < 3:
            assert own.tolist() == np.array(modes).ravel().tolist()
    assert max(counts) > 1 and min(counts) == 1  # the traversal re-poses some steps, not all


@pytest.mark.slow
def test_a_tip_in_starts_on_the_schedule_of_the_request_when_it_leaves_sooner(params):
    """On the flank the driver asks to leave, a contact-only previous plan would hide the gap
    from the first QPs; the step poses them on the request's own schedule instead, and the
    1000 N·m/s tip-in's transmission then closes softer."""
    from torqueshape.controllers.mpc import step_function

    s = scenario_by_name("tip-in-traversal-1000")
    ctrl = OracleMpc(record=True)
    run_closed_loop(s, ctrl)
    pr = ctrl.problem
    z0, plan, ref, last = ctrl.recorded[101][0]  # the first period of the ramp
    seeded = step_function(pr.shape, "daqp", False, 1, True)
    plain = step_function(pr.shape, "daqp", False, 1, False)
    m_seeded = np.array(seeded(z0, plan, ref, last, *pr.model, pr.p)[1]).ravel()
    m_plain = np.array(plain(z0, plan, ref, last, *pr.model, pr.p)[1]).ravel()
    assert set(m_plain.tolist()) == {-2.0}  # the flat previous plan never leaves the flank
    assert -1.0 in m_seeded.tolist()  # the request's does: the gap is in the first QP
    clunk = {}
    for seed in (True, False):
        from torqueshape.experiments.compare import metrics_row, reference_acceleration

        res = run_closed_loop(s, OracleMpc(MpcSettings(seed_departure=seed)))
        row = metrics_row(res, reference_acceleration(s))
        clunk[seed] = row.metrics["clunk_transmission_rad_s"]
    assert clunk[True] < 0.85 * clunk[False]


@pytest.mark.parametrize("gear", [1, 10])
def test_one_compiled_step_serves_the_extreme_gears(gear):
    """The QP's shape does not depend on the gear: the same compiled step, fed 1st or 10th
    gear's model, lands the seed tip-in softer than `none`, without a fallback."""
    import dataclasses

    from torqueshape.controllers.baselines import PassThrough
    from torqueshape.experiments.compare import metrics_row, reference_acceleration

    s = dataclasses.replace(scenario_by_name("tip-in-traversal-500"), gear=gear)
    ref = reference_acceleration(s)
    base = metrics_row(run_closed_loop(s, PassThrough()), ref).metrics
    res = run_closed_loop(s, OracleMpc())
    m = metrics_row(res, ref).metrics
    assert res.fallbacks == 0
    assert m["clunk_rad_s"] < 0.5 * base["clunk_rad_s"]


@pytest.mark.slow
def test_the_qp_is_feasible_from_any_state_and_keeps_its_hard_bounds(params):
    """The slacks make every soft bound give way, so the QP solves from any state in (and well
    beyond) a traversal: in contact or in either sub-gap, moving either way, any plan and
    request; the commands stay within the torque range and the rate limit."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from torqueshape.controllers.mpc import build_problem, compiled_step
    from torqueshape.core.jit import Buffered

    mpc = MpcSettings()
    pr = build_problem(mpc, params, 5, 0.01)
    step = Buffered(compiled_step(pr.shape, "daqp"))
    N, d = pr.shape.horizon, pr.pwa.delay_steps
    lo, hi = pr.lumped.motoring_torque, pr.lumped.max_torque
    torque = st.floats(lo, hi)

    @settings(max_examples=60, deadline=None)
    @given(phi=st.floats(-0.45, 0.45), dw=st.floats(-6.0, 6.0), T=torque,
           past=st.lists(torque, min_size=d, max_size=d),
           plan=st.lists(torque, min_size=N, max_size=N),
           req0=st.floats(-30.0, 300.0), rate=st.floats(-1000.0, 1000.0), last=torque)
    def check(phi, dw, T, past, plan, req0, rate, last):
        z0 = np.array([220.0 + dw, 220.0, phi, T, *past])
        req = np.clip(req0 + rate * 0.01 * np.arange(1, N + 1), lo, hi)
        U, _, _ = step(z0, np.array(plan), req, last, *pr.model, pr.p)
        U = U.ravel()
        assert np.all(np.isfinite(U))
        assert U.min() >= lo - 1e-6 and U.max() <= hi + 1e-6
        steps = np.abs(np.diff(np.concatenate([[last], U])))
        assert steps.max() <= mpc.torque_rate_limit * 0.01 + 1e-6

    check()


def test_rise_shaping_ramps_from_the_closure_and_keeps_the_push_before_it():
    """rise_shaped: the stages before the predicted closure keep the request (it pushes the
    driveline across); from it the tracked request ramps from zero at the rise rate, never past
    the request, for either sign; once the contact has begun the ramp goes on from its age."""
    from torqueshape.controllers.mpc import rise_shaped

    ref = np.full(8, 200.0)
    ahead = np.array([0, 0, 0, 1, 1, 1, 1, 1], bool)  # closure predicted at stage 4
    out = rise_shaped(ref, ahead, 0, 0.01, 5000.0)
    np.testing.assert_allclose(out[:3], 200.0)
    np.testing.assert_allclose(out[3:], [50.0, 100.0, 150.0, 200.0, 200.0])
    # in contact for this period and the one before: stage 1 is the ramp's third period
    np.testing.assert_allclose(rise_shaped(ref, ahead, 2, 0.01, 5000.0),
                               [100.0, 150.0, 200.0, 200.0, 200.0, 200.0, 200.0, 200.0])
    # a contact that begins now continues the ramp a predicted closure at stage 1 would start
    np.testing.assert_allclose(rise_shaped(ref, ahead, 1, 0.01, 5000.0),
                               rise_shaped(ref, np.ones(8, bool), 0, 0.01, 5000.0))
    np.testing.assert_allclose(rise_shaped(-ref, ahead, 0, 0.01, 5000.0)[3:5], [-50.0, -100.0])
    # a contact that began long ago (a settled start) tracks the request itself
    np.testing.assert_allclose(rise_shaped(ref, ahead, 10**6, 0.01, 5000.0), ref)
    with pytest.raises(ParameterError, match=r"mpc\.rise_rate"):
        MpcSettings(rise_rate=-1.0)


def _seed_metrics(name: str, settings: MpcSettings | None = None):
    from torqueshape.controllers.baselines import PassThrough
    from torqueshape.experiments.compare import metrics_row, reference_acceleration

    s = scenario_by_name(name)
    ref = reference_acceleration(s)
    base = metrics_row(run_closed_loop(s, PassThrough()), ref).metrics
    return base, metrics_row(run_closed_loop(s, OracleMpc(settings)), ref).metrics


def test_the_mpc_meets_every_target_on_the_1000_nm_s_tip_in():
    """The issue's bounds against `none` on the seed's fast traversal tip-in: clunk −80%,
    shuffle −70%, jerk −60%, no fallback; and the shaped
    rise is what takes the shuffle there (without it the shafts ring)."""
    base, m = _seed_metrics("tip-in-traversal-1000")
    assert TARGETS["mpc"].unmet(m, base) == []
    assert m["fallbacks"] == 0
    _, unshaped = _seed_metrics("tip-in-traversal-1000", MpcSettings(rise_rate=0.0))
    assert unshaped["shuffle_p2p_m_s2"] > 1.5 * m["shuffle_p2p_m_s2"]


def test_the_mpc_meets_every_target_on_the_seed_tip_out():
    """The mirror of the tip-in acceptance: the seed's traversal tip-out (200 → −30 N·m at
    150 N·m/s, the final drive crossed first), every target against `none`, no fallback."""
    base, m = _seed_metrics("tip-out-traversal-150")
    assert TARGETS["mpc"].unmet(m, base) == []
    assert m["fallbacks"] == 0


@pytest.mark.slow
def test_the_mpc_lands_the_500_nm_s_tip_in_softly_and_without_shuffle():
    """What the 500 N·m/s seed tip-in meets: clunk −80%, shuffle −70%, jerk −60%, no fallback;
    the rise paced by the pedal is what takes the shuffle there (not the fixed 1850 N·m/s of a
    pedal step)."""
    base, m = _seed_metrics("tip-in-traversal-500")
    assert TARGETS["mpc"].unmet(m, base, ALL_METRICS) == []
    assert m["fallbacks"] == 0
    _, fixed = _seed_metrics("tip-in-traversal-500", MpcSettings(rise_per_request_rate=0.0))
    assert fixed["shuffle_p2p_m_s2"] > 1.5 * m["shuffle_p2p_m_s2"]


def test_the_rise_follows_the_pedals_pace_within_its_bounds(params):
    """current_rise_rate(): the factor times the fastest request rate of the last second, no faster
    than rise_rate (a pedal step) and no slower than the floor (a creeping pedal)."""
    from torqueshape.controllers.base import ControllerContext
    from torqueshape.controllers.mpc import RISE_RATE_FLOOR

    ctrl = OracleMpc()
    ctrl.reset(ControllerContext(5, 0.01, params, 0.0, build_model(5).state_names))
    assert ctrl.current_rise_rate() == RISE_RATE_FLOOR  # a steady pedal
    ctrl._request_rates.append(500.0)
    assert ctrl.current_rise_rate() == pytest.approx(2.0 * 500.0)
    ctrl._request_rates.append(25000.0)  # a step
    assert ctrl.current_rise_rate() == pytest.approx(1850.0)
    fixed = OracleMpc(MpcSettings(rise_per_request_rate=0.0))
    fixed.reset(ControllerContext(5, 0.01, params, 0.0, build_model(5).state_names))
    assert fixed.current_rise_rate() == pytest.approx(1850.0)
    with pytest.raises(ParameterError, match=r"mpc\.rise_per_request_rate"):
        MpcSettings(rise_per_request_rate=-1.0)


def _settled_mpc(params, sensors):
    from torqueshape.controllers.base import ControllerContext
    from torqueshape.controllers.mpc import LinearMpc

    ctrl = LinearMpc()
    ctrl.reset(ControllerContext(5, 0.01, params, -10.0, build_model(5).state_names, sensors))
    ctrl._modes[:] = -2.0  # the last schedule: the coast flank over the whole horizon
    ctrl._last_request = -10.0
    return ctrl


def test_settled_in_a_contact_the_qp_sees_only_the_twist_rate_beyond_the_dead_band(params):
    """Δω' = sign(Δω)·max(|Δω| − δ, 0) about the momentum-weighted mean speed, which stays;
    the angle, torque and delay line untouched."""
    from torqueshape.plant.sensors import SensorSettings

    ctrl = _settled_mpc(params, SensorSettings.production())
    L, delta = ctrl.problem.lumped, ctrl.settings.twist_rate_dead_band
    j1, j2 = L.inertia_engine, L.inertia_wheel
    z0 = np.concatenate([[200.0, 200.0 - 0.6 * delta, -0.3, -10.0], np.full(5, -10.0)])
    for dw, kept in ((0.6 * delta, 0.0), (-0.6 * delta, 0.0), (3 * delta, 2 * delta),
                     (-3 * delta, -2 * delta)):
        z0[1] = 200.0 - dw
        z = ctrl.settled_state(z0, -10.0)
        assert z[0] - z[1] == pytest.approx(kept, abs=1e-12)
        assert j1 * z[0] + j2 * z[1] == pytest.approx(j1 * z0[0] + j2 * z0[1], rel=1e-14)
        np.testing.assert_array_equal(z[2:], z0[2:])


def test_the_dead_band_is_off_when_the_request_moves_the_plan_leaves_contact_or_signals_are_exact(
        params):
    from torqueshape.plant.sensors import SensorSettings

    z0 = np.concatenate([[200.0, 199.99, -0.3, -10.0], np.full(5, -10.0)])
    ctrl = _settled_mpc(params, SensorSettings.production())
    assert ctrl.settled_state(z0, -10.0)[0] != z0[0]
    assert ctrl.settled_state(z0, 40.0) is z0  # the pedal moved this period
    ctrl._modes[-1] = -1.0  # the schedule reaches the transmission's gap
    assert ctrl.settled_state(z0, -10.0) is z0
    assert _settled_mpc(params, SensorSettings.ideal()).settled_state(z0, -10.0) is z0
    with pytest.raises(ParameterError, match=r"mpc\.twist_rate_dead_band"):
        MpcSettings(twist_rate_dead_band=-0.1)


_MODES = {name: [1.0 if n == name else 0.0 for n in MODE_ORDER] for name in MODE_ORDER}


@pytest.mark.parametrize(("before", "after", "side", "landing"), [
    ("gap_transmission", "gap_final_drive", "hi", "up"),  # tip-in: the transmission closes
    ("gap_final_drive", "positive", "hi", "final_drive"),  # tip-in: the final drive at +α
    ("gap_final_drive", "gap_transmission", "lo", "final_drive"),  # tip-out: the final drive at φ_f
    ("gap_transmission", "negative", "lo", "transmission"),  # tip-out: the transmission at −α
    # both close within the stage: the transmission's closure at φ_f comes first
    ("gap_transmission", "positive", "hi", "up"),
])
def test_each_closure_is_bound_by_the_closing_lashs_own_landing_speed(before, after, side,
                                                                       landing):
    """Both directions of every closure row (module docstring): moving up the bound is
    Δω ≤ ω_e, moving down Δω ≥ −ω_e, ω_e the landing speed of the lash that closes — through
    φ_f upwards the transmission's after the impact (r·ω_tx), downwards the final drive's."""
    flags = mpc_qp._flag_function()
    a, flank, ratio, v_tx, v_fd = 0.1, -0.05, 0.6, 0.3, 0.9
    out = flags(0.0, 0.0, _MODES[before], _MODES[after], 0.0, 0.0, 1.0, 1.0, a, flank, ratio,
                v_tx, v_fd, 8.0)
    hi, lo = float(out[6]), float(out[7])
    assert float(out[2]) == 0.0  # a closure's row has no braking-curve tangent term
    want = {"up": ratio * v_tx, "final_drive": v_fd, "transmission": v_tx}[landing]
    if side == "hi":
        assert hi == pytest.approx(want) and lo == -math.inf
    else:
        assert lo == pytest.approx(-want) and hi == math.inf


@pytest.mark.parametrize(("before", "after", "row", "value"), [
    ("gap_final_drive", "positive", 8, "lo"),  # φ_{k+1} ≥ α
    ("gap_transmission", "negative", 9, "hi"),  # φ_{k+1} ≤ −α: the tip-out mirror
])
def test_arrival_rows_put_the_lash_past_the_flank_it_lands_on(before, after, row, value):
    flags = mpc_qp._flag_function()
    a, off_phi = 0.1, 0.02
    out = flags(0.0, 0.0, _MODES[before], _MODES[after], 0.0, off_phi, 1.0, 1.0, a, -0.05, 0.6,
                0.3, 0.9, 8.0)
    bound = float(out[row])
    assert bound == pytest.approx(a - off_phi if value == "lo" else -a - off_phi)
    other = float(out[9 if row == 8 else 8])
    assert other == (-math.inf if row == 9 else math.inf)


@pytest.mark.slow
@pytest.mark.parametrize("gear", range(1, 11))
def test_the_delivered_torque_settles_on_the_request_in_every_gear(gear):
    """Offset-free: after a tip-in through both lashes, with the pedal held, the delivered
    torque settles within max(1%, 2 N·m) of the request clipped to the engine's range (the
    contact's disturbance estimate takes up what the reduced model gets wrong at rest); with
    the estimate off, the offset the issue measured in 8th gear is back."""
    rpm = 2090.0 if gear <= 5 else 1800.0
    s = scenario_from_dict({
        "name": f"settle-gear{gear}", "gear": gear, "duration_s": 4.0,
        "initial": {"engine_speed_rpm": rpm, "contact": "negative"},
        "request": {"points": [[0.0, -30.0], [1.0, -30.0], [1.5, 220.0], [4.0, 220.0]]}})
    tr = run_closed_loop(s, OracleMpc()).trace
    late = tr.time > 3.7
    top = s.params().si.full_load_torque_at(float(np.mean(tr["engine_speed"][late])))
    want = min(220.0, top)
    assert abs(np.mean(tr["delivered_torque"][late]) - want) <= max(0.01 * want, 2.0)
    if gear == 8:
        off = run_closed_loop(s, OracleMpc(MpcSettings(disturbance_time_constant=0.0))).trace
        assert abs(np.mean(off["delivered_torque"][late]) - want) > 0.05 * want


@pytest.mark.parametrize(("phi", "mode"), [
    (-0.2, "negative"), (-0.1 - 1e-12, "negative"), (-0.1, "gap_transmission"),
    (-0.05, "gap_transmission"), (0.02 - 1e-12, "gap_transmission"), (0.02, "gap_final_drive"),
    (0.05, "gap_final_drive"), (0.1, "gap_final_drive"), (0.1 + 1e-12, "positive"),
    (0.3, "positive")])
def test_the_mode_code_of_each_lash_angle_and_of_each_flank_itself(phi, mode):
    """Half gap a = 0.1 rad, sub-gap flank φ_f = 0.02 rad: contact only past ±a (the contact
    law is zero on the flank itself, as ``plant.components.dead_zone``), the transmission's
    sub-gap below φ_f, the final drive's from φ_f on. Each code is MODE_CODES' value of its
    mode, on floats and as CasADi evaluates it."""
    import casadi as ca

    want = mpc_qp.MODE_CODES[MODE_ORDER.index(mode)]
    assert float(mpc_qp.mode_code(phi, 0.1, 0.02)) == want
    x = ca.SX.sym("phi")
    f = ca.Function("code", [x], [mpc_qp.mode_code(x, 0.1, 0.02)])
    assert float(f(phi)) == want


@pytest.mark.parametrize(("request_end", "direction"), [
    (250.0, 1), (0.5, 1), (0.0, 1), (-1e-9, -1), (-30.0, -1)])
def test_the_drivers_direction_is_the_sign_of_the_request_at_the_horizons_end(request_end,
                                                                               direction):
    """+1 towards positive contact, −1 towards negative; a request of exactly 0 N·m counts as
    positive (the ratchet then moves only up). Only the last stage counts."""
    import casadi as ca

    earlier = -request_end if request_end else 10.0
    r = ca.DM([earlier, earlier, request_end])
    assert float(mpc_qp.driver_direction(r)) == direction


_W = {m: [1.0 if i == j else 0.0 for j in range(4)] for i, m in enumerate(MODE_ORDER)}


@pytest.mark.parametrize(("mode", "phi", "dw", "toward", "landing"), [
    ("gap_transmission", -0.05, 2.0, 0.02, "transmission"),   # up, to the sub-gap flank
    ("gap_transmission", -0.05, -1.5, -0.1, "transmission"),  # down, to the −a flank
    ("gap_final_drive", 0.07, 0.5, 0.1, "final_drive"),       # up, to the +a flank
    ("gap_final_drive", 0.07, -1.5, 0.02, "final_drive"),     # down, to the sub-gap flank
    # at rest in the gap the bound is the downward one, towards the flank below, throughout
    ("gap_final_drive", 0.07, 0.0, 0.02, "final_drive"),
])
def test_between_closures_the_speed_bound_is_the_tangent_of_the_braking_curve(
        mode, phi, dw, toward, landing):
    """Inside a sub-gap and not closing, moving towards the flank ahead at distance d̄: the
    bound is s̄ = √(v_e² + 2·a_b·d̄) (v_e the landing speed of the lash that sub-gap ends on),
    linearized at φ̄ with slope c = a_b/s̄, on the side of travel, shifted by the offsets:
    Δω + c·φ ≤ s̄ + c·φ̄ − off_Δω − c·off_φ moving up (≥ −s̄ + … moving down). Far from it
    (``near`` = 0) there is no bound. Reference: the formula, written out; round-off."""
    a, flank, v_tx, v_fd, a_b, off_dw, off_phi = 0.1, 0.02, 0.5, 0.8, 30.0, 0.3, 0.01
    f = mpc_qp._flag_function()

    def flags(near):
        out = f(phi, dw, _W[mode], _W[mode], off_dw, off_phi, 1.0, near, a, flank, 1.3,
                v_tx, v_fd, a_b)
        return [float(o) for o in out]

    contact, on, coef, sign, arr_lo, arr_hi, hi, lo, _, _ = flags(1.0)
    d = abs(toward - phi)
    s = math.sqrt((v_tx if landing == "transmission" else v_fd) ** 2 + 2 * a_b * d)
    c = a_b / s
    bound = (s if dw > 0 else -s) + c * phi - off_dw - c * off_phi
    assert (contact, on, arr_lo, arr_hi) == (0.0, 1.0, 0.0, 0.0)
    assert coef == pytest.approx(c, rel=1e-12)
    if dw > 0:
        assert (hi, lo, sign) == (pytest.approx(bound, rel=1e-12), -math.inf, -1.0)
    else:
        assert (hi, lo, sign) == (math.inf, pytest.approx(bound, rel=1e-12), 1.0)
    contact, on, coef, sign, _, _, hi, lo, _, _ = flags(0.0)
    assert (on, coef, sign, hi, lo) == (0.0, 0.0, 0.0, math.inf, -math.inf)
    # a stage that closes takes the closure's bound, with no tangent term
    closing = f(0.09, 1.0, _W["gap_final_drive"], _W["positive"], off_dw, off_phi, 1.0, 1.0, a,
                flank, 1.3, v_tx, v_fd, a_b)
    assert float(closing[1]) == 1.0 and float(closing[2]) == 0.0


@pytest.mark.parametrize("mode", MODE_ORDER)
def test_the_contact_flag_is_the_next_stages_contact_on_either_flank(mode):
    f = mpc_qp._flag_function()
    out = f(0.0, 0.0, _W[mode], _W[mode], 0.0, 0.0, 1.0, 1.0, 0.1, 0.02, 1.3, 0.5, 0.8, 30.0)
    assert float(out[0]) == (1.0 if mode in ("positive", "negative") else 0.0)

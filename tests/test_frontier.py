"""The physical frontier: the LP's model against the hybrid model and an independent
integrator, its filters against the metrics', its solutions against their own bounds, and the
frontier's bookkeeping."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from torqueshape.core.errors import ParameterError
from torqueshape.experiments import frontier as F
from torqueshape.experiments.deviation import band_pass, low_pass
from torqueshape.experiments.scenario import LIBRARY_DIR, load_scenario, scenario_by_name
from torqueshape.reduced.two_inertia import build_reduced

GOLDEN = Path(__file__).parent / "golden"
# `none`'s figures are only read as bounds here; the tests that need them replayed say so
NONE = {"clunk_rad_s": 3.55, "shuffle_dev_p2p_m_s2": 1.49, "surge_m_s2": 0.021}


@pytest.fixture(scope="module")
def seed_500():
    return F.frontier_problem(scenario_by_name("tip-in-traversal-500"), none=NONE)


def _ramp(pb, rate):
    final = float(np.clip(pb.scenario.request()(pb.scenario.duration), *pb.u_range))
    t = (pb.k_change + np.arange(pb.n_free)) * pb.period - pb.ideal.window.t_change
    u = pb.u_before + np.clip(rate * t, 0, abs(final - pb.u_before)) * np.sign(
        final - pb.u_before)
    return u[np.unique(pb.blocks, return_index=True)[1]]


def test_the_sub_step_matrices_are_the_affine_modes_integrated(seed_500):
    """Φ, Γ, g of each mode against SciPy's RK45 on ẋ = A x + B u + f over one sub-step."""
    s = seed_500.scenario
    red = build_reduced(s.params(), s.gear, s.engine_speed)
    modes = red.modes | red.sub_gap_modes()
    x0 = np.array([220.0, 219.0, 0.01, 50.0])
    for name, (Phi, Gam, g) in seed_500.modes.items():
        m = modes[name]
        sol = solve_ivp(lambda _t, x, m=m: m.A @ x + m.B.ravel() * 80.0 + m.f, (0, 1e-3), x0,
                        rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(Phi @ x0 + Gam * 80.0 + g, sol.y[:, -1], rtol=1e-9,
                                   atol=1e-9)


def test_the_condensed_model_is_the_hybrid_model_under_its_own_schedule(seed_500):
    """Under a ramp of the request the hybrid model (mode set by φ itself, the transmission's
    impact where φ crosses φ_f upwards) runs through the four regions; the LP's condensed,
    schedule-fixed model given that schedule is the same trajectory until the lash rings open
    again."""
    pb = seed_500
    u = _ramp(pb, 400.0)
    X, breaks = F.simulate(pb, u)
    assert len(breaks) == 3 and breaks[0] < breaks[1] < breaks[2]
    _seq, X0, Xu = F._condense(pb, breaks)
    Xc = X0 + np.einsum("jik,k->ji", Xu, u)
    until = breaks[-1] + 1
    np.testing.assert_allclose(Xc[:until], X[:until], rtol=1e-9, atol=1e-9)
    # before the first command acts the state is the settled start
    first = pb.k_change * round(pb.period / 1e-3) + pb.delay_sub
    np.testing.assert_allclose(X[:first, 3], pb.z0[3], atol=1e-9)


def test_the_filter_matrices_are_the_metrics_filters(seed_500):
    pb = seed_500
    rng = np.random.default_rng(3)
    a = np.cumsum(rng.normal(size=pb.sample.size)) * 0.05
    t = np.arange(pb.sample.size) * pb.metric_step
    np.testing.assert_allclose(pb.lp @ a, low_pass(t, a), atol=1e-10)
    np.testing.assert_allclose(pb.bp @ a, band_pass(t, a), atol=1e-10)


def test_the_command_blocks_are_fine_through_the_ideal_torque_reversal(seed_500):
    pb = seed_500
    d = np.diff(pb.blocks)
    assert np.all((d == 0) | (d == 1)) and pb.blocks[0] == 0
    it = pb.ideal.ideal
    after = it.time >= pb.ideal.window.t_change
    t_flip = float(it.time[after][np.flatnonzero(it.delivered_torque[after] > 0)[0]])
    k = round((t_flip - pb.k_change * pb.period) / pb.period)
    # one variable per period from before the reversal on
    assert np.all(d[max(0, k - 10):k + 40] == 1)
    assert pb.n_var < pb.n_free


@pytest.mark.slow
def test_a_schedules_optimum_keeps_its_bounds_on_the_hybrid_model(seed_500):
    """An LP optimum that leaves no slack lands both lashes within the clunk bound, holds the
    overdelivery bound and runs through the regions in the schedule's order when the hybrid
    model (which sets its mode from φ alone) is driven by its commands."""
    pb = seed_500
    clunk = 0.5 * NONE["clunk_rad_s"]
    _, start = F.simulate(pb, _ramp(pb, 150.0))
    sol = F._solve_schedule(pb, start, clunk, 0.8 * NONE["shuffle_dev_p2p_m_s2"], 0)
    assert sol is not None and sol.violation < 1e-6
    assert np.all((sol.u >= pb.u_range[0] - 1e-6) & (sol.u <= pb.u_range[1] + 1e-6))
    X, breaks = F.simulate(pb, sol.u)
    assert len(breaks) == 3
    # the LP holds φ on its region's side at the sub-steps it checks: the hybrid model
    # switches within a sub-step or two of the schedule
    assert max(abs(a - b) for a, b in zip(breaks, sol.breaks, strict=True)) <= 2
    for b, ratio in zip(breaks[1:], pb.ratios, strict=True):
        dw = X[b - 1, 0] - X[b - 1, 1]
        # the hybrid model lands within two sub-steps of the schedule: Δω may have grown by
        # two sub-steps of the gap's acceleration, well under 1%
        assert pb.sign * dw <= clunk * ratio * 1.01
    torque = X[pb.sample, 3][pb.in_window]
    # reference: HiGHS's feasibility tolerance on the row-scaled constraints, 1e-3 N·m here
    assert np.max(pb.sign * (torque - pb.torque_ideal[pb.in_window])) <= (
        pb.overdelivery_bound + 1e-3)


def test_loss_at_takes_the_best_point_within_both_bounds_and_skips_stalled_ones():
    def point(c, s, loss, stalled=0.0):
        return F.FrontierPoint(c, s, loss, 0.0, (), (), (), {
            "clunk_rad_s": c, "shuffle_dev_p2p_m_s2": s, "response_loss_s": loss,
            "stalled": stalled})

    pts = (point(0.5, 0.4, 0.09), point(0.8, 0.3, 0.05), point(1.0, 0.6, 0.01),
           point(0.4, 0.2, 0.0, stalled=1.0))
    front = F.Frontier("x", {}, pts)
    assert front.loss_at(0.8, 0.4) == pytest.approx(0.05)
    assert front.loss_at(0.6, 0.45) == pytest.approx(0.09)
    assert front.loss_at(2.0, 1.0) == pytest.approx(0.01)
    assert math.isnan(front.loss_at(0.45, 0.5))  # the stalled point does not count
    # no point is beaten on all three figures by another: all three valid ones are Pareto
    assert [p.replayed["clunk_rad_s"] for p in front.pareto()] == [0.5, 0.8, 1.0]
    worse = F.Frontier("x", {}, (*pts, point(0.9, 0.5, 0.06)))
    assert len(worse.pareto()) == 3
    gap = F.frontier_gap({"response_loss_s": 0.07, "clunk_rad_s": 0.8,
                          "shuffle_dev_p2p_m_s2": 0.4}, front)
    assert gap == pytest.approx(0.02)


@pytest.mark.parametrize("name", ["pedal-tap-gear5-500", "tip-in-three-in-a-row-500",
                                  "tip-in-slipping-clutch-500"])
def test_a_scenario_without_one_traversal_or_with_a_slipping_clutch_has_no_frontier(name):
    s = load_scenario(LIBRARY_DIR / f"{name}.toml")
    with pytest.raises(ParameterError, match=r"frontier\.scenario"):
        F.check_frontier_scenario(s)


def test_a_bound_out_of_range_is_refused(seed_500):
    with pytest.raises(ParameterError, match=r"frontier\.shuffle_bound"):
        F.frontier_point(seed_500, 1.0, 0.0)
    with pytest.raises(ParameterError, match=r"frontier\.clunk_bound"):
        F.frontier_point(seed_500, math.nan, 0.5)


def _recorded():
    path = GOLDEN / "limits.json"
    return json.loads(path.read_text()) if path.exists() else []


@pytest.mark.slow
def test_a_recorded_frontier_point_replays_to_its_recorded_figures():
    """The frontier's figures are a plant run, not the model's: the recorded commands of the
    seed tip-in's first point, sent through the harness, give the recorded metrics."""
    item = next(i for i in _recorded() if i["frontier"]["scenario"] == "tip-in-traversal-500")
    p = item["frontier"]["points"][0]
    pb = F.frontier_problem(scenario_by_name("tip-in-traversal-500"), none=NONE)
    got = F.replay_metrics(pb.scenario, [pb.u_before] * pb.k_change + p["commands"], pb.ideal)
    for k, v in p["replayed"].items():
        assert got[k] == pytest.approx(v, rel=1e-6, abs=1e-9), k


@pytest.mark.slow
def test_compare_frontier_writes_the_gap_of_every_row(tmp_path):
    """``compare --frontier`` on a tip-in that stays in contact (no schedule to search) and on
    a pedal tap (no frontier): frontier.json for the one, NaN gaps for the other, the column
    in metrics.csv and summary.md, and a gap that is the row's loss minus the frontier's."""
    import csv

    from torqueshape.experiments.cli import main
    from torqueshape.experiments.scenario import SCENARIO_DIR

    out = tmp_path / "cmp"
    files = [str(SCENARIO_DIR / "seed-3.1.1.2-tip-in-positive-500.toml"),
             str(LIBRARY_DIR / "pedal-tap-gear5-500.toml")]
    assert main(["compare", *files, "--controllers", "none,mpc", "--frontier",
                 "--out", str(out)]) == 0
    fronts = json.loads((out / "frontier.json").read_text())
    assert list(fronts) == ["tip-in-positive-500"]
    rows = {(r["scenario"], r["controller"]): r
            for r in csv.DictReader(open(out / "metrics.csv", newline=""))}
    assert all(math.isnan(float(rows[("pedal-tap-gear5-500", c)]["frontier_gap_s"]))
               for c in ("none", "mpc"))
    points = [F.FrontierPoint(**{k: p[k] for k in ("clunk_bound", "shuffle_bound",
                                                   "model_loss_s", "model_violation")},
                              breaks=(), schedule_s=(), commands=(), replayed=p["replayed"])
              for p in fronts["tip-in-positive-500"]["points"]]
    front = F.Frontier("tip-in-positive-500", {}, tuple(points))
    mpc = {k: float(v) for k, v in rows[("tip-in-positive-500", "mpc")].items()
           if k in ("response_loss_s", "clunk_rad_s", "shuffle_dev_p2p_m_s2", "frontier_gap_s")}
    want = F.frontier_gap(mpc, front)
    assert math.isfinite(want)
    assert mpc["frontier_gap_s"] == pytest.approx(want, abs=1e-6)
    assert "frontier_gap_s" in (out / "summary.md").read_text()
    # the request itself is one of the frontier's candidates: `none` is on its own frontier
    assert [p["label"] for p in fronts["tip-in-positive-500"]["points"]][-1] == "request"
    assert float(rows[("tip-in-positive-500", "none")]["frontier_gap_s"]) == pytest.approx(0.0)


@pytest.mark.slow
def test_the_first_recorded_frontier_point_is_what_the_search_finds_again():
    """The search is deterministic: the seed tip-in's first grid point, solved again from the
    same starts at the same bounds, gives the recorded schedule, commands and plant figures."""
    item = next(i for i in _recorded() if i["frontier"]["scenario"] == "tip-in-traversal-500")
    rec = item["frontier"]
    p = rec["points"][0]
    pb = F.frontier_problem(scenario_by_name("tip-in-traversal-500"), none=rec["none"])
    fc, fs = F.FRONTIER_GRID[0]
    assert p["clunk_bound"] == pytest.approx(fc * rec["none"]["clunk_rad_s"], rel=1e-12)
    assert p["shuffle_bound"] == pytest.approx(fs * rec["none"]["shuffle_dev_p2p_m_s2"],
                                               rel=1e-12)
    got = F.frontier_point(pb, p["clunk_bound"], p["shuffle_bound"])
    assert got.schedule_s == pytest.approx(tuple(p["schedule_s"]), abs=1e-9)
    np.testing.assert_allclose(got.commands, p["commands"], atol=1e-6)
    for k, v in p["replayed"].items():
        assert got.replayed[k] == pytest.approx(v, rel=1e-6, abs=1e-9), k

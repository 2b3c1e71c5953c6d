"""What physics allows: the fastest traversal and the shuffle floor."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from torqueshape.experiments.limits import (
    check_tip_in,
    fastest_traversal,
    limits_figure,
    limits_markdown,
    shuffle_floor,
    tip_in_limits,
)
from torqueshape.experiments.metrics import oscillation
from torqueshape.experiments.scenario import SCENARIO_DIR, scenario_by_name
from torqueshape.experiments.targets import TARGETS


@pytest.fixture(scope="module")
def seed_500():
    return tip_in_limits(scenario_by_name("tip-in-traversal-500"))


@pytest.mark.slow
def test_the_fastest_traversal_holds_when_replayed_by_an_independent_integrator(seed_500):
    """The optimum's commands, held per interval and integrated by SciPy's RK45 on the same
    four affine modes, end each phase on its flank and land both lashes within their bounds;
    the commands keep the torque range and the rate limit."""
    s = scenario_by_name("tip-in-traversal-500")
    b = seed_500.traversals["clunk −80%"]
    params, red, z0 = check_tip_in(s)
    L = red.lumped
    modes = red.modes | red.sub_gap_modes()
    a, flank = L.half_gap, L.sub_gap_flank
    i_t = params.gear_ratio(s.gear)

    def run(mode, z, u, t):
        m = modes[mode]
        sol = solve_ivp(lambda _t, y: m.A @ y + m.B.ravel() * u + m.f, (0, t), z,
                        rtol=1e-10, atol=1e-12)
        return sol.y[:, -1]

    z = run("negative", np.array(z0, float), max(float(s.request()(0.0)), L.motoring_torque),
            b.delay_s)
    last = L.motoring_torque
    for (mode, end), h, commands in zip(
            (("negative", -a), ("gap_transmission", flank), ("gap_final_drive", a)),
            b.phase_s, b.commands, strict=True):
        step = h / len(commands)
        for k, u in enumerate(commands):
            assert L.motoring_torque - 1e-6 <= u <= L.max_torque + 1e-6
            assert abs(u - last) <= 5000 * step + 1e-6
            last = u
            z = run(mode, z, u, step)
            if k < len(commands) - 1:
                assert z[2] <= end + 1e-6
        # reference: RK45 at rtol 1e-10 against the OCP's own RK4 grid: 1e-5 rad is 1e-4 of α
        assert z[2] == pytest.approx(end, abs=1e-5)
        if mode == "gap_transmission":
            assert z[0] - z[1] <= b.landing_speed_transmission * i_t * (1 + 1e-4)
            z[0] = z[1] + (L.inertia_upstream_transmission / L.inertia_upstream_final_drive
                           * (z[0] - z[1]))
    assert z[0] - z[1] <= b.landing_speed_final_drive * L.total_ratio * (1 + 1e-4)


@pytest.mark.slow
def test_a_looser_clunk_bound_crosses_sooner_and_no_controller_beats_the_floor(seed_500):
    """Landing faster shortens the fastest traversal; the controllers that land within a bound
    close their last lash no sooner than its floor (20 ms allowed for the reduced model)."""
    tight, loose = seed_500.traversals["clunk −80%"], seed_500.traversals["clunk −50%"]
    assert loose.last_closure_s < tight.last_closure_s - 0.05
    assert all(p > 0 for p in tight.phase_s)
    for m in seed_500.measured.values():
        for b in (tight, loose):
            if m["clunk_rad_s"] <= b.landing_speed_final_drive:
                assert m["last_closure_s"] >= b.last_closure_s - 0.02
    assert seed_500.measured["mpc"]["clunk_rad_s"] <= tight.landing_speed_final_drive
    floors = seed_500.floors["clunk −80%"]
    assert floors["none + 150 ms"] < floors["none + 100 ms"]
    # the best rise from the PID's own closure, at its own bound, replayed on the plant
    rise = seed_500.rises["pid"]
    assert rise.response_limit_s == pytest.approx(seed_500.none["response_time_s"] + 0.15)
    assert rise.replayed["response_time_s"] <= rise.response_limit_s + 1e-9
    assert rise.start_s >= seed_500.measured["pid"]["last_closure_s"]
    text = limits_markdown([seed_500])
    assert "| clunk −80% |" in text and "| mpc |" in text and "Best rise" in text
    limits_figure([seed_500])


@pytest.mark.slow
def test_no_rise_after_the_mpcs_fastest_landing_meets_its_shuffle_and_response_targets(seed_500):
    """The claim of the MPC's 500 N·m/s xfail (tests/test_mpc.py): landing within the MPC's
    clunk target, the lashes close no sooner than the fastest traversal, and from there the
    least shuffle of any rise that reaches 90% by `none`'s response plus the MPC's allowance
    (and does not fall back) is above the MPC's shuffle target."""
    mpc = TARGETS["mpc"]
    label = f"clunk −{mpc.clunk_cut:.0%}"
    floor = seed_500.floors[label][f"none + {mpc.response_allowance_s * 1e3:.0f} ms"]
    assert floor > mpc.bound("shuffle_p2p_m_s2") * seed_500.none["shuffle_p2p_m_s2"]


def _metric_on_grid(t, a, tc):
    osc = oscillation(t, a)
    w = (t >= tc - 1e-9) & (t <= tc + 1.0 + 1e-9)
    return float(np.ptp(osc[w]))


@pytest.mark.slow
def test_the_shuffle_floor_bounds_every_rise_that_meets_the_response_from_below():
    """Ramps and first-order rises that reach 90% by the response limit, on the floor's own
    grid, all have at least the floor's shuffle; the floor rises with a later closure and a
    tighter response, and a response due before the closure has none."""
    a0, a1, tc, t_hit = -0.3, 1.0, 1.35, 1.5
    floor = shuffle_floor(a0, a1, tc, t_hit - 1.0, t_change=1.0)
    assert floor > 0.1
    dt = 0.005
    t = tc + dt * np.arange(-round((tc - 1.0 + 2.0) / dt), round(3.0 / dt) + 1)  # its grid
    after = np.clip(t - tc, 0.0, None)
    candidates = []
    for reach in (0.05, 0.1, t_hit - tc):  # ramps to 90% at tc + reach ≤ t_hit, then on
        candidates.append(np.clip(0.9 * after / reach, 0, 1.0))
    for tau in (0.02, (t_hit - tc) / math.log(10)):
        candidates.append(1 - np.exp(-after / tau))
    for frac in candidates:
        a = a0 + (a1 - a0) * frac
        assert a[np.searchsorted(t, t_hit - 1e-9)] >= a0 + 0.9 * (a1 - a0) - 1e-9
        assert _metric_on_grid(t, a, tc) >= floor - 1e-9
    later = shuffle_floor(a0, a1, tc + 0.05, t_hit - 1.0, t_change=1.0)
    tighter = shuffle_floor(a0, a1, tc, t_hit - 1.05, t_change=1.0)
    assert later > floor and tighter > floor
    assert math.isnan(shuffle_floor(a0, a1, tc, 0.3, t_change=1.0))


def test_limits_cli_refuses_a_tip_out_and_writes_nothing(tmp_path, capsys):
    from torqueshape.experiments.cli import main

    out = tmp_path / "lim"
    code = main(["limits", str(SCENARIO_DIR / "seed-3.1.2.1-tip-out-traversal-150.toml"),
                 "--out", str(out)])
    assert code == 2 and not out.exists()
    assert "limits.scenario" in capsys.readouterr().err


def test_a_landing_speed_out_of_range_is_refused():
    from torqueshape.core.errors import ParameterError

    with pytest.raises(ParameterError, match=r"limits\.landing_speed_final_drive"):
        fastest_traversal(scenario_by_name("tip-in-traversal-500"), 0.5, -1.0)

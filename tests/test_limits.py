"""What physics allows: the fastest traversal on the reduced model, and the limits CLI."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from torqueshape.controllers import registry
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.compare import metrics_row, reference_acceleration
from torqueshape.experiments.limits import check_tip_in, fastest_traversal
from torqueshape.experiments.scenario import scenario_by_name


@pytest.fixture(scope="module")
def seed_500():
    """The fastest traversals of the 500 N·m/s tip-in at 20% and 50% of `none`'s clunk, and
    the MPC's last closure and clunk."""
    s = scenario_by_name("tip-in-traversal-500")
    ref = reference_acceleration(s)
    none = metrics_row(run_closed_loop(s, registry.make("none")), ref).metrics
    mpc = run_closed_loop(s, registry.make("mpc"))
    closures = mpc.trace.closures()
    v_tight, v_loose = 0.2 * none["clunk_rad_s"], 0.5 * none["clunk_rad_s"]
    return {"tight": fastest_traversal(s, v_tight, v_tight),
            "loose": fastest_traversal(s, v_loose, v_loose),
            "mpc_closure_s": closures[-1].time - ref[0],
            "mpc_clunk": metrics_row(mpc, ref).metrics["clunk_rad_s"]}


@pytest.mark.slow
def test_the_fastest_traversal_holds_when_replayed_by_an_independent_integrator(seed_500):
    """The optimum's commands, held per interval and integrated by SciPy's RK45 on the same
    four affine modes, end each phase on its flank and land both lashes within their bounds;
    the commands keep the torque range and the rate limit."""
    s = scenario_by_name("tip-in-traversal-500")
    b = seed_500["tight"]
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
def test_a_looser_clunk_bound_crosses_sooner_and_the_mpc_closes_no_sooner(seed_500):
    """Landing faster shortens the fastest traversal; the MPC, which lands within the tight
    bound, closes its last lash no sooner than that bound's fastest traversal (20 ms allowed
    for the reduced model)."""
    tight, loose = seed_500["tight"], seed_500["loose"]
    assert loose.last_closure_s < tight.last_closure_s - 0.05
    assert all(p > 0 for p in tight.phase_s)
    assert seed_500["mpc_clunk"] <= tight.landing_speed_final_drive
    assert seed_500["mpc_closure_s"] >= tight.last_closure_s - 0.02


@pytest.mark.parametrize("name", ["pedal-tap-gear5-500", "tip-in-slipping-clutch-500"])
def test_limits_cli_refuses_a_scenario_without_a_frontier_and_writes_nothing(name, tmp_path,
                                                                            capsys):
    """A request that turns back, or a slipping lock-up clutch, has no frontier here: exit 2,
    the field named, nothing written."""
    from torqueshape.experiments.cli import main
    from torqueshape.experiments.scenario import LIBRARY_DIR

    out = tmp_path / "lim"
    code = main(["limits", str(LIBRARY_DIR / f"{name}.toml"), "--out", str(out)])
    assert code == 2 and not out.exists()
    assert "frontier.scenario" in capsys.readouterr().err


def test_a_landing_speed_out_of_range_is_refused():
    from torqueshape.core.errors import ParameterError

    with pytest.raises(ParameterError, match=r"limits\.landing_speed_final_drive"):
        fastest_traversal(scenario_by_name("tip-in-traversal-500"), 0.5, -1.0)

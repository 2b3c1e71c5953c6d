"""The closed-loop harness and the baselines on the seed's traversal scenarios."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torqueshape.controllers import registry
from torqueshape.controllers.base import Controller
from torqueshape.controllers.baselines import LashZone, PassThrough, RateLimit
from torqueshape.core.errors import ParameterError
from torqueshape.experiments.closed_loop import HarnessSettings, run_closed_loop
from torqueshape.experiments.compare import reference_acceleration, run_comparison
from torqueshape.experiments.metrics import drivability_metrics
from torqueshape.experiments.open_loop import simulate_scenario
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.plant.model import DrivelineModel


@pytest.fixture(scope="module")
def tip_in():
    return scenario_by_name("tip-in-traversal-500")


def _metrics(res):
    s = res.scenario
    t0, a_final = reference_acceleration(s)
    return drivability_metrics(res.trace, t_change=t0, a_final=a_final,
                               gear_ratio=s.params().gear_ratio(s.gear),
                               fallbacks=res.fallbacks)


def test_pass_through_equals_the_open_loop_run_for_a_held_request(tip_in):
    # with a request that only changes on the 10 ms grid, none == open loop
    pts = [[0.0, -30.0], [1.0, -30.0], [1.0, 220.0], [3.0, 220.0]]
    s = tip_in.with_request(pts)
    closed = run_closed_loop(s, PassThrough()).trace
    opened = simulate_scenario(s)
    # reference: the same RK4 on the same grid, chunked differently: round-off only (~1e-13 rel)
    np.testing.assert_allclose(closed["engine_speed"], opened["engine_speed"], atol=1e-9)


def test_runs_are_bit_identical(tip_in):
    a = run_closed_loop(tip_in, LashZone()).trace
    b = run_closed_loop(tip_in, LashZone()).trace
    for name in ("engine_speed", "vehicle_acceleration", "torque_request"):
        assert np.array_equal(a[name], b[name])
    assert [e.time for e in a.events] == [e.time for e in b.events]


def test_lashzone_and_ratelimit_reduce_clunk_against_none(tip_in):
    base = _metrics(run_closed_loop(tip_in, PassThrough()))
    for ctrl in (LashZone(), RateLimit()):
        m = _metrics(run_closed_loop(tip_in, ctrl))
        assert m["clunk_rad_s"] < base["clunk_rad_s"], ctrl.name
        assert m["response_time_s"] >= base["response_time_s"]  # the price: slower


class Flaky(Controller):
    """Raises on every 7th step and returns NaN on every 7th+3 step."""

    name = "flaky"

    def reset(self, context):
        super().reset(context)
        self.k = 0

    def step(self, t, measurement, driver_request):
        self.k += 1
        if self.k % 7 == 0:
            raise RuntimeError("solver did not converge")
        if self.k % 7 == 3:
            return math.nan
        return driver_request


def test_a_failing_controller_is_contained_and_counted(tip_in):
    res = run_closed_loop(tip_in, Flaky())
    n = round(tip_in.duration / 0.01)
    assert res.fallbacks == n // 7 + (n - 3) // 7 + 1
    assert res.trace.time[-1] == pytest.approx(tip_in.duration)
    assert np.all(np.isfinite(res.trace["torque_request"]))
    assert any("raised RuntimeError" in r for r in res.fallback_reasons)
    assert any("returned nan" in r for r in res.fallback_reasons)
    assert _metrics(res)["fallbacks"] == res.fallbacks


def test_a_controllers_own_safe_mode_hand_overs_are_counted_and_reported(tip_in):
    class HandsOver(Controller):
        name = "handsover"

        def step(self, t, measurement, driver_request):
            return driver_request

        def own_fallbacks(self):
            return ["t = 1.200 s: traversal not done, handed to damping"]

    res = run_closed_loop(tip_in, HandsOver())
    assert res.fallbacks == 1
    assert res.fallback_reasons == ["t = 1.200 s: traversal not done, handed to damping"]
    assert _metrics(res)["fallbacks"] == 1


def test_the_fallback_is_the_rate_limited_request(tip_in):
    class Broken(Controller):
        name = "broken"

        def step(self, t, m, r):
            raise ValueError("always")

    res = run_closed_loop(tip_in, Broken(), HarnessSettings(fallback_rate=500.0))
    cmd = res.trace["torque_request"]
    assert res.fallbacks == round(tip_in.duration / 0.01)
    assert np.max(np.abs(np.diff(cmd))) <= 500.0 * 0.01 + 1e-9


def test_oracle_controllers_get_the_state_and_others_do_not(tip_in):
    """Every period an oracle controller is stepped with the plant's full state, and a
    production one with none: the step count is the run's period count for both."""
    periods = round(tip_in.duration / 0.01)

    def probe(oracle: bool):
        seen = []

        class Probe(Controller):
            name = "probe"
            uses_oracle = oracle

            def step(self, t, m, r):
                seen.append(None if m.state is None else m.state.size)
                return r

        res = run_closed_loop(tip_in, Probe())
        return res, seen

    res, seen = probe(True)
    assert res.uses_oracle is True
    assert len(seen) == periods and set(seen) == {len(DrivelineModel.state_names)}
    res, seen = probe(False)
    assert res.uses_oracle is False
    assert len(seen) == periods and set(seen) == {None}


@pytest.mark.parametrize("kw,field", [({"period": 0.0}, "period"),
                                      ({"period": 0.0103}, "period"),
                                      ({"fallback_rate": -1.0}, "fallback_rate")])
def test_harness_settings_are_validated(kw, field):
    with pytest.raises(ParameterError, match=field):
        HarnessSettings(**kw)


def test_bad_controller_options_fail_at_construction():
    with pytest.raises(ParameterError, match=r"lashzone\.band"):
        LashZone(band=-5)
    with pytest.raises(ParameterError, match="controllers"):
        registry.make("pidd")


def test_comparison_with_tuning_produces_rows(tip_in):
    _, rows, tuning, failures = run_comparison([tip_in], ["none", "lashzone"], tuning=True,
                                              progress=lambda _: None)
    assert failures == []
    assert [r.controller for r in rows] == ["none", "lashzone"]
    lz = sorted((r.aggressiveness, r.metrics["response_time_s"], r.metrics["clunk_rad_s"])
                for r in tuning if r.controller == "lashzone")
    assert len(lz) >= 5
    # the gentlest setting responds slowest (NaN: not within the run at all)
    assert math.isnan(lz[0][1]) or lz[0][1] > lz[-1][1]
    assert lz[0][2] < lz[-1][2]  # and clunks least


def test_compare_cli_outputs_and_bad_input(tmp_path, capsys):
    from torqueshape.experiments.cli import main

    out = tmp_path / "cmp"
    scn = tmp_path / "s.toml"
    scn.write_text((scenario_path := __import__("torqueshape.experiments.scenario", fromlist=["x"])
                    .SCENARIO_DIR / "seed-3.1.2.2-tip-in-traversal-500.toml").read_text())
    assert scenario_path.exists()
    assert main(["compare", str(scn), "--controllers", "none,ratelimit", "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert {"metrics.csv", "metrics.json", "summary.md", "pareto.png"} <= set(names)
    assert any(n.startswith("overlay_") for n in names)
    summary = (out / "summary.md").read_text()
    assert "ratelimit" in summary and "%" in summary
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    from torqueshape.experiments.deviation import DEVIATION_METRICS
    assert set(DEVIATION_METRICS) <= set(header) and "response_loss_s" in summary
    bad = tmp_path / "bad"
    assert main(["compare", "--controllers", "none,nope", "--out", str(bad)]) == 2
    assert "nope" in capsys.readouterr().err and not bad.exists()
    assert main(["compare", "--period", "0.0103", "--out", str(bad)]) == 2
    assert not bad.exists()


def test_the_summary_ranks_stalled_runs_last_and_marks_them_and_reference_rows():
    """A run that never crossed has the lowest clunk, yet ranks last, marked; a full-state row
    is marked as a reference."""
    from torqueshape.experiments.compare import HEADLINE, Row, summary_markdown

    def row(name, clunk, stalled, measurement="production sensors"):
        m = dict.fromkeys(HEADLINE, 1.0) | {"clunk_rad_s": clunk, "stalled": stalled,
                                            "response_loss_s": 0.1}
        return Row("s", name, name, measurement, None, m)

    text = summary_markdown([row("none", 3.0, 0.0), row("stuck", 0.01, 1.0),
                             row("oracle", 0.5, 0.0, "oracle (full state)")])
    lines = [ln for ln in text.splitlines() if ln.startswith("| ") and "rank" not in ln]
    assert [ln.split("|")[2].strip() for ln in lines] == ["oracle", "none", "stuck"]
    assert "**stalled**" in lines[-1] and "*reference*" in lines[0]


def _slipping_clutch_scenario(tmp_path):
    """The issue's case: capacity 150 N·m, tip-in to 220 N·m: the final point has the clutch
    slipping, which the plant's steady-state solver refuses."""
    path = tmp_path / "slip.toml"
    path.write_text('name = "tip-in-slipping-clutch"\ngear = 5\nduration_s = 3.0\n'
                    '[initial]\nengine_speed_rpm = 2090\ncontact = "negative"\n'
                    '[request]\npoints = [[0.0, -30.0], [1.0, -30.0], [1.5, 220.0], '
                    '[3.0, 220.0]]\n[tcc]\ncapacity_nm = 150.0\n')
    return path


def test_a_slipping_clutch_scenario_compares_and_a_failed_run_leaves_the_others(
        tmp_path, capsys, monkeypatch):
    from torqueshape.experiments import compare
    from torqueshape.experiments.cli import main

    scn = _slipping_clutch_scenario(tmp_path)
    real = compare.run_closed_loop

    def failing(scenario, controller, settings=None):
        if controller.name == "ratelimit":
            raise FloatingPointError("planted")
        return real(scenario, controller, settings)

    monkeypatch.setattr(compare, "run_closed_loop", failing)
    out = tmp_path / "out"
    assert main(["compare", str(scn), "--controllers", "none,ratelimit,pid",
                 "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "tip-in-slipping-clutch × ratelimit failed: FloatingPointError: planted" in err
    rows = (out / "metrics.csv").read_text().splitlines()[1:]
    assert [r.split(",")[1] for r in rows] == ["none", "pid"]
    assert "## Failed runs" in (out / "summary.md").read_text()
    assert all(r.split(",")[-1] == "0" for r in rows)  # stalled: nobody, clutch slipping or not


@pytest.mark.slow
@pytest.mark.parametrize("failure", ["raise", "nan"])
@pytest.mark.parametrize("name", ["mpc", "pid"])
def test_after_a_fallback_the_delay_line_holds_the_command_applied(name, failure):
    """A step that raises mid-traversal (before it records a command), or returns NaN (after
    it has), is replaced by the harness's safe command; the controller's own delay line of
    commands (what its model says is still on its way through the engine's delay) then holds
    that command, not one it never sent."""
    from torqueshape.controllers import registry
    from torqueshape.experiments.scenario import scenario_by_name

    base = type(registry.make(name))
    seen = {}

    class Flaky(base):
        def step(self, t, measurement, driver_request):
            if round(t / self.context.sample_time) == 110:
                if failure == "raise":
                    raise RuntimeError("injected")
                super().step(t, measurement, driver_request)
                return float("nan")
            return super().step(t, measurement, driver_request)

        def applied(self, command, own):
            super().applied(command, own)
            if not own:
                line = self._past if name == "mpc" else self.pipeline
                seen["line"], seen["last"], seen["cmd"] = line[-1], self._last, command

    res = run_closed_loop(scenario_by_name("tip-in-traversal-500"), Flaky())
    assert res.fallbacks == 1
    assert ("injected" if failure == "raise" else "nan") in res.fallback_reasons[0]
    assert seen["line"] == seen["cmd"] == seen["last"]
    # and the command it sent is the one in the trace
    period = res.trace.info["period_s"]
    k = np.searchsorted(res.trace.time, 110 * period + 0.5 * period)
    assert res.trace["torque_request"][k] == pytest.approx(seen["cmd"])

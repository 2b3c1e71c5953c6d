"""A tip-in stalled in the gap: the guard that says so, the estimator taking the flank ahead
as closed, and the MPC getting through on trucks whose gap is far from its model's."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from torqueshape.controllers import registry
from torqueshape.controllers.mpc import LinearMpc
from torqueshape.controllers.stall import StallGuard
from torqueshape.estimation.base import StateFeedback
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.compare import metrics_row, reference_acceleration
from torqueshape.experiments.deviation import ideal_reference
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.plant.sensors import SensorSettings


def test_the_guard_fires_once_per_stall_and_only_on_a_held_tip_in_short_of_the_flank():
    g = StallGuard(request=20.0, periods=3)
    seen = [g.stalled(100.0, False) for _ in range(7)]
    assert seen == [False, False, True, False, False, True, False]  # a stall, then the next
    g = StallGuard(request=20.0, periods=3)
    assert not any(g.stalled(100.0, k == 2) for k in range(5))  # the flank reached: restarts
    assert not any(g.stalled(20.0, False) for _ in range(10))  # a request at the threshold
    assert not any(g.stalled(-50.0, False) for _ in range(10))  # a tip-out


class _GapProbe(LinearMpc):
    """The MPC, telling its estimator to take the flank ahead as closed in the first period
    of the run (a contact) and in the first period the filter is in the transmission's
    sub-gap; it keeps (estimate before, estimate after, P after) of each."""

    def reset(self, context):
        super().reset(context)
        self.told: dict[str, tuple] = {}

    def step(self, t, measurement, driver_request):
        u = super().step(t, measurement, driver_request)
        mode = self.estimate.mode
        if mode in ("negative", "gap_transmission") and mode not in self.told:
            before = self.estimator.estimate()
            after = self.estimator.assume_closed(t, 1.0)
            self.told[mode] = (before, after, self.estimator.P.copy())
        return u


def test_the_estimator_takes_the_flank_ahead_as_closed_with_phi_on_it_and_alpha_kept():
    probe = _GapProbe()
    run_closed_loop(_tight("tip-in-traversal-500", 1.0), probe)
    m = probe.estimator.model
    before, after, P = probe.told["gap_transmission"]
    assert after is not None and after.mode == "gap_final_drive"
    assert after.half_gap == pytest.approx(before.half_gap)
    assert after.lash_angle == pytest.approx(m.sub_gap_flank(before.half_gap))
    assert after.lash_angle > before.lash_angle  # moved forwards, onto the flank ahead
    np.testing.assert_allclose(after.x[[0, 1, 3]], before.x[[0, 1, 3]])  # speeds, torque kept
    np.testing.assert_allclose(P, P.T)
    assert np.linalg.eigvalsh(P).min() > -1e-12
    # in a contact, or for the oracle, there is nothing to take as closed
    before, after, _ = probe.told["negative"]
    assert after is None and probe.told["gap_transmission"][0].mode == "gap_transmission"
    assert StateFeedback().assume_closed(0.5, 1.0) is None


def _tight(name: str, backlash: float):
    """``name`` on a truck whose lashes are ``backlash`` × the model's, production sensors."""
    sc = replace(scenario_by_name(name), sensors=SensorSettings.production())
    p = sc.params()
    return sc.with_truck(p.with_overrides({
        "transmission.backlash_deg": p.transmission.backlash_deg * backlash,
        "final_drive.backlash_deg": p.final_drive.backlash_deg * backlash}))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-gear3-500",
                                  "tip-in-gear8-500"])
def test_on_a_tight_truck_the_mpc_gets_through_with_the_stall_counted(name):
    """Trucks whose gap is 35% under the MPC's model, on production sensors: without the
    guard each of these tip-ins stalls short of the flank the estimate places ahead. With it
    the run does not stall, the stall is a counted fallback, and the clunk stays below
    ``none``'s on the same truck (the Monte Carlo's criterion)."""
    backlash = 0.65
    sc = _tight(name, backlash)
    ideal = ideal_reference(sc)
    ref = reference_acceleration(sc, slipping=ideal.window.final)
    rows = {}
    for ctrl in ("none", "mpc"):
        controller = registry.make(ctrl)
        res = run_closed_loop(sc, controller)
        rows[ctrl] = (metrics_row(res, ref, ideal=ideal).metrics, res, controller)
    m, res, mpc = rows["mpc"]
    assert m["stalled"] == 0
    assert res.fallbacks >= 1
    assert any("stalled in the gap" in e for e in mpc.own_fallbacks())
    assert m["clunk_rad_s"] < rows["none"][0]["clunk_rad_s"]


def test_on_the_nominal_seed_tip_in_the_guard_stays_quiet():
    mpc = registry.make("mpc")
    res = run_closed_loop(_tight("tip-in-traversal-500", 1.0), mpc)
    assert res.fallbacks == 0 and not mpc.own_fallbacks()

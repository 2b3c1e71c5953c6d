"""The feedback controllers hand the request through while the lock-up clutch slips: their
models hold it locked, and across a slipping clutch they would chase the missing
acceleration with torque far above the request."""

from __future__ import annotations

import numpy as np
import pytest

from torqueshape.controllers.base import Measurement, SlipGuard
from torqueshape.controllers.registry import make
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name


def _measurement(engine, turbine):
    return Measurement(engine, turbine, 0.0, 0.0, 0.0, 0.0)


def test_one_hand_over_per_slipping_episode():
    guard = SlipGuard(10.0)
    seq = [(0.0, 200.0, 200.0), (0.1, 211.0, 200.0), (0.2, 215.0, 200.0), (0.3, 205.0, 200.0),
           (0.4, 190.0, 201.0)]
    assert [guard.slipping(t, _measurement(e, w)) for t, e, w in seq] == [
        False, True, True, False, True]  # slip either way counts: overrun is −11 rad/s
    assert len(guard.events) == 2 and guard.events[0].startswith("t = 0.100 s: lock-up")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pid", "mpc"])
def test_a_slipping_clutch_gets_the_request_not_a_chase(name):
    """Capacity 150 N·m under a 220 N·m tip-in: once the converter slips past the guard's
    limit, the command is the request (within one period's rate limit) and the hand-over is
    counted; the same tip-in with the clutch locked has none."""
    scn = scenario_by_name("tip-in-slipping-clutch-500")
    res = run_closed_loop(scn, make(name))
    tr = res.trace
    slip = tr["engine_speed"] - tr["turbine_speed"]
    k = np.flatnonzero(np.abs(slip) > 10.0)
    assert k.size and any("lock-up clutch slipping" in r for r in res.fallback_reasons)
    # from a period after the first slipping sample on, the command is the request
    after = tr.time >= tr.time[k[0]] + 0.05
    np.testing.assert_allclose(tr["torque_request"][after], tr["driver_request"][after],
                               atol=1e-9)
    locked = run_closed_loop(scenario_by_name("tip-in-traversal-500"), make(name))
    assert not any("slipping" in r for r in locked.fallback_reasons)

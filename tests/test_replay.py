"""Open-loop replays through the harness."""

from __future__ import annotations

import numpy as np
import pytest

from torqueshape.controllers import registry
from torqueshape.core.errors import ParameterError
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.replay import CommandReplay, run_commands
from torqueshape.experiments.scenario import SCENARIO_DIR, load_scenario


@pytest.mark.slow
def test_a_replay_of_a_runs_commands_is_the_run():
    """Sending a closed-loop run's commands back open loop reproduces it bit for bit: the
    frontier's points are measured by the very harness the controllers are."""
    s = load_scenario(SCENARIO_DIR / "tip-in-gear8-500.toml")
    pid = run_closed_loop(s, registry.make("pid"))
    rep = run_closed_loop(s, CommandReplay(run_commands(pid)))
    assert [(e.time, e.element, e.kind) for e in rep.trace.events] == [
        (e.time, e.element, e.kind) for e in pid.trace.events]
    np.testing.assert_array_equal(rep.trace["vehicle_acceleration"],
                                  pid.trace["vehicle_acceleration"])


def test_an_empty_replay_is_refused():
    with pytest.raises(ParameterError, match=r"replay\.commands"):
        CommandReplay([])

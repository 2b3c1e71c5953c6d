"""Open-loop replays: a fixed command sequence sent through the closed-loop harness, so a
designed sequence is measured by the same plant, sensors and metrics as every controller."""

from __future__ import annotations

import numpy as np

from torqueshape.controllers.base import Controller
from torqueshape.core.errors import ParameterError

__all__ = ["CommandReplay", "run_commands"]


class CommandReplay(Controller):
    """Sends a fixed command sequence, one per period (the last one held after it), and keeps
    the true state it saw at period ``record_at``."""

    name = "replay"
    uses_oracle = True

    def __init__(self, commands: list[float], record_at: int | None = None) -> None:
        if not commands:
            raise ParameterError("replay.commands", commands, "at least one command")
        self.commands = [float(c) for c in commands]
        self.record_at = record_at
        self.recorded: np.ndarray | None = None

    def step(self, t, measurement, driver_request):
        k = round(t / self.context.sample_time)
        if k == self.record_at:
            self.recorded = measurement.state.copy()
        return self.commands[min(k, len(self.commands) - 1)]


def run_commands(result) -> list[float]:
    """The commands a closed-loop run sent, one per controller period [N·m]: the trace's
    ``torque_request`` at each period's middle (it is held over the period)."""
    tr = result.trace
    period = float(tr.info["period_s"])
    n = round(float(tr.time[-1]) / period)
    return [float(np.interp((k + 0.5) * period, tr.time, tr["torque_request"])) for k in range(n)]

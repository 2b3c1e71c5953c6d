"""A tip-in stalled in the gap.

A feedback controller that lands the lash on the flank its estimate places ahead can stall
short of it when the truck's gap differs from the model's and the closure came at a relative
speed too low to show in the speeds: the controller brakes for a flank that is not there,
pulls the one that is apart again, and the truck does not move. :class:`StallGuard` says
when a tip-in has stalled; the controller then tells its estimator to take the flank ahead
as closed (:meth:`torqueshape.estimation.base.Estimator.assume_closed`), and where that is
not possible hands over to its safe shaping.
"""

from __future__ import annotations

__all__ = ["StallGuard"]


class StallGuard:
    """Whether a tip-in has stalled in the gap: the request above ``request`` [N·m] for
    ``periods`` periods in a row while the driveline, as the controller sees it, is short of
    the drive flank. :meth:`stalled` is true once per stall, in the period it is declared;
    the count then starts again, so a stall at the next flank is its own. Tip-ins only: in a
    tip-out the gap's slow crossing under engine braking is what the driver asked for, and
    the truck coasts on. ``unresolved``: set by a controller whose estimator could not take the
    flank as closed, cleared with the count; ``events``: "t = … s: why" per stall (the
    harness counts those as fallbacks)."""

    def __init__(self, request: float, periods: int) -> None:
        self.request, self.periods = request, periods
        self.count = 0
        self.unresolved = False
        self.events: list[str] = []

    def stalled(self, driver_request: float, on_drive_flank: bool) -> bool:
        if on_drive_flank or driver_request <= self.request:
            self.count, self.unresolved = 0, False
            return False
        self.count += 1
        if self.count < self.periods:
            return False
        self.count = 0
        return True

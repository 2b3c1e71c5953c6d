"""The torque monitor: the shaped command kept inside an envelope around the driver's request.

Whatever a controller computes, the command that leaves for the engine satisfies, each period,
with r̄ the request clipped to what the engine can deliver ([u_min, u_max]: motoring torque,
full load) and W the window of the last n = ceil(T_w / T_s) of them,

    u[k] ≤ max(W) + b                                   always
    u[k] ≥ min(W) − m                                   when max(W) − min(W) ≤ δ

with b the overdelivery bound ``overdelivery_nm``, m the withholding margin
``withhold_margin_nm``, δ the band ``sustain_band_nm`` within which a request counts as held,
and T_w ``max_withhold_s`` [s]:

- the command is never more than b above any request of the last T_w seconds: on a tip-in
  (the request rising), never more than b above the request itself; a tip-out may keep the
  torque of a request at most T_w old (the shaping of the lash crossing);
- a request held for T_w is never withheld: from then on the command is within [r̄ − m,
  r̄ + b]. While the request moves, the command may lead or lag it downwards (a tip-out's dip,
  a tip-in's pre-load);
- a command outside is clamped to the envelope and counted; a command that is not a finite
  number becomes the (clipped) request itself, the safe torque, counted too (in the delivered
  basis below, the request bounded as a command is); a request that is not finite is replaced
  by the last finite one.

``basis = "delivered"`` applies the same bounds to the torque the engine delivers from the
commands instead of the commands themselves, by the engine's nominal model: the d-period
transport delay and the first-order lag, T̂[j+1] = a·T̂[j] + (1 − a)·sat(u[j − d]),
a = exp(−T_s/τ), sat the engine's range. A command u[k] first acts on T̂[k + d + 1], so it
is bounded by

    lo ≤ a·T̂[k + d] + (1 − a)·u[k] ≤ hi,     T̂[k + d] from T̂[k] and the d commands in the line

(the commands the monitor let through). A command may then lead the request by what the
engine's lag takes back (a tip-in's lead over the delay and lag), while the delivered torque,
as modelled, keeps the envelope; a sustained request is met in delivered terms d + 1 periods
after the window counts it held. An engine faster than its model delivers more than modelled:
the bound holds to the model's error.

:class:`TorqueMonitor` is the law in Python, ``torque_monitor.c`` (beside this module) the same
law in C99, allocation-free, for the generated controller; the tests hold the two equal.
:class:`Monitored` puts any controller behind the monitor.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from torqueshape.controllers.base import Controller, ControllerContext, Measurement
from torqueshape.core.settings import Settings, choice, number, positive

__all__ = ["C_SOURCE", "MAX_WINDOW", "MonitorSettings", "Monitored", "TorqueMonitor",
           "engine_model"]

#: The C implementation of the same law.
C_SOURCE = Path(__file__).parent / "c" / "torque_monitor.c"
#: The longest window, in periods, the C state holds (TS_MONITOR_MAX_WINDOW there).
MAX_WINDOW = 512


@dataclass(frozen=True)
class MonitorSettings(Settings):
    """The envelope (module docstring)."""

    group = "monitor"
    overdelivery_nm: float = number(
        10.0, 0.0, 200.0, doc="the most the command may exceed the recent requests [N·m]")
    withhold_margin_nm: float = number(
        10.0, 0.0, 200.0, doc="how far below the recent requests the command may go [N·m]")
    max_withhold_s: float = positive(
        1.0, "the longest the command may lag a request: the envelope's window [s]")
    sustain_band_nm: float = number(
        5.0, 0.0, 100.0, doc="a request that moved less than this over the window is held [N·m]")
    basis: str = choice(
        "command", ("command", "delivered"),
        doc="what the envelope bounds: the command, or the torque the engine's nominal delay "
            "and lag deliver from the commands (module docstring)")

    def window(self, sample_time: float) -> int:
        """n = ceil(T_w / T_s) periods, at most :data:`MAX_WINDOW`."""
        n = max(1, math.ceil(self.max_withhold_s / sample_time - 1e-9))
        if n > MAX_WINDOW:
            from torqueshape.core.errors import ParameterError

            raise ParameterError("monitor.max_withhold_s", self.max_withhold_s,
                                 f"at most {MAX_WINDOW} periods of {sample_time:g} s")
        return n


class TorqueMonitor:
    """The envelope's state: the last n clipped requests and the clamps counted;
    ``torque_range`` = (u_min, u_max), what the engine can deliver [N·m]; ``engine`` =
    (d, a), its delay [periods] and lag factor exp(−T_s/τ), for the delivered basis (the
    delivered torque starts settled at the initial request)."""

    def __init__(self, settings: MonitorSettings, sample_time: float, initial_request: float,
                 torque_range: tuple[float, float] = (-math.inf, math.inf),
                 engine: tuple[int, float] = (0, 0.0)) -> None:
        self.settings = settings
        self.torque_range = torque_range
        n = settings.window(sample_time)
        first = self._clip(initial_request)
        self._requests: deque[float] = deque([first] * n, maxlen=n)
        self._last = first
        self.clamps = 0
        self._delay, self._lag = int(engine[0]), float(engine[1])
        self._line: deque[float] = deque([first] * self._delay, maxlen=max(self._delay, 1))
        self._delivered = first

    def _clip(self, request: float) -> float:
        return min(max(request, self.torque_range[0]), self.torque_range[1])

    def step(self, request: float, command: float) -> float:
        """The command that leaves for the engine this period [N·m]."""
        request = self._clip(request) if math.isfinite(request) else self._last
        self._last = request
        self._requests.append(request)
        s = self.settings
        top, bottom = max(self._requests), min(self._requests)
        hi = top + s.overdelivery_nm
        lo = bottom - s.withhold_margin_nm if top - bottom <= s.sustain_band_nm else -math.inf
        if s.basis == "delivered":
            hi, lo = self._command_bounds(hi, lo)
        if not math.isfinite(command):
            self.clamps += 1
            out = min(max(request, lo), hi)  # the request (in the delivered basis, bounded)
        elif command > hi or command < lo:
            self.clamps += 1
            out = min(max(command, lo), hi)
        else:
            out = command
        if s.basis == "delivered":
            self._advance(out)
        return out

    def _command_bounds(self, hi: float, lo: float) -> tuple[float, float]:
        """The delivered bounds as bounds on this period's command (module docstring)."""
        a, ahead = self._lag, self._delivered
        for u in self._line:
            ahead = a * ahead + (1.0 - a) * self._clip(u)
        return ((hi - a * ahead) / (1.0 - a),
                (lo - a * ahead) / (1.0 - a) if lo > -math.inf else -math.inf)

    def _advance(self, command: float) -> None:
        """One period of the engine model: the line's oldest command acts, ``command`` enters."""
        a = self._lag
        oldest = self._line[0] if self._delay else command
        self._delivered = a * self._delivered + (1.0 - a) * self._clip(oldest)
        if self._delay:
            self._line.append(command)


def engine_model(params, sample_time: float) -> tuple[int, float]:
    """(d, a) of :class:`TorqueMonitor`'s delivered basis from a truck's engine: the delay in
    whole periods and exp(−T_s/τ)."""
    e = params.engine
    return round(e.delay / sample_time), math.exp(-sample_time / e.time_constant)


class Monitored(Controller):
    """``inner`` with the :class:`TorqueMonitor` between its command and the engine; each
    clamp is one of its own fallbacks ("t = … s: why")."""

    def __init__(self, inner: Controller, settings: MonitorSettings | None = None) -> None:
        self.inner = inner
        self.settings = settings or MonitorSettings()
        self.name = f"{inner.name}+monitor"
        self.uses_oracle, self.reference_row = inner.uses_oracle, inner.reference_row
        self.estimator_name = inner.estimator_name

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self.inner.reset(context)
        engine = context.params.engine
        self.monitor = TorqueMonitor(self.settings, context.sample_time,
                                     context.initial_request,
                                     (engine.motoring_torque, max(engine.full_load_torque)),
                                     engine_model(context.params, context.sample_time))
        self._events: list[str] = []
        self._clamped = False

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        command = self.inner.step(t, measurement, driver_request)
        self.mode = self.inner.mode
        before = self.monitor.clamps
        out = self.monitor.step(driver_request, command)
        self._clamped = self.monitor.clamps > before
        if self._clamped:
            self._events.append(f"t = {t:.3f} s: torque monitor clamped {command:.1f} N·m "
                                f"to {out:.1f} N·m")
        return out

    def applied(self, command: float, own: bool) -> None:
        """A clamped command is not the inner controller's own: its delay line takes the
        command the engine was given."""
        self.inner.applied(command, own and not self._clamped)

    def solve_times_ms(self) -> list[float]:
        return self.inner.solve_times_ms()

    def sensor_faults(self) -> list[str]:
        return self.inner.sensor_faults()

    def own_fallbacks(self) -> list[str]:
        return [*self.inner.own_fallbacks(), *self._events]

    def describe(self) -> str:
        return f"{self.inner.describe()}, behind the torque monitor"

"""Baseline torque shapers: what production and the seed do without feedback design.

Each tunable baseline has an ``aggressiveness`` knob in (0, 1] (1 = the most aggressive
setting), mapped onto its own parameter, so a sweep traces its clunk/response trade-off.
"""

from __future__ import annotations

import math

from controllers.base import (
    Controller,
    ControllerContext,
    Measurement,
    check_positive,
    rate_limit,
)
from plant.errors import ParameterError


class PassThrough(Controller):
    """``none``: the request goes straight to the engine."""

    name = "none"

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        return driver_request


class RateLimit(Controller):
    """``ratelimit``: |dT/dt| ≤ rate on the request, both directions [N·m/s]."""

    name = "ratelimit"

    def __init__(self, rate: float = 400.0) -> None:
        self.rate = check_positive("ratelimit.rate", rate)

    @classmethod
    def with_aggressiveness(cls, a: float) -> RateLimit:
        return cls(rate=50.0 + 1950.0 * a**2)  # 50 … 2000 N·m/s

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self._last = context.initial_request

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        self._last = rate_limit(self._last, driver_request, self.rate, self.context.sample_time)
        return self._last

    def describe(self) -> str:
        return f"ratelimit (rate {self.rate:.0f} N·m/s)"


class LashZone(Controller):
    """``lashzone``: the production approach. Full rate outside a band around zero torque,
    a slow rate inside it (where the gap is crossed) [N·m, N·m/s]."""

    name = "lashzone"

    def __init__(self, band: float = 40.0, slow_rate: float = 150.0,
                 fast_rate: float = 3000.0) -> None:
        self.band = check_positive("lashzone.band", band)
        self.slow_rate = check_positive("lashzone.slow_rate", slow_rate)
        self.fast_rate = check_positive("lashzone.fast_rate", fast_rate)

    @classmethod
    def with_aggressiveness(cls, a: float) -> LashZone:
        return cls(slow_rate=20.0 + 980.0 * a**2)  # 20 … 1000 N·m/s inside the band

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self._last = context.initial_request

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        inside = -self.band <= self._last <= self.band
        crossing = (self._last < -self.band and driver_request > -self.band) or (
            self._last > self.band and driver_request < self.band)
        rate = self.slow_rate if inside else self.fast_rate
        target = driver_request
        if crossing and not inside:  # arrive at the band edge, then go slow
            edge = -self.band if self._last < 0 else self.band
            target = edge if abs(driver_request - self._last) > abs(edge - self._last) else target
        self.mode = "slow" if inside else "fast"
        self._last = rate_limit(self._last, target, rate, self.context.sample_time)
        return self._last

    def describe(self) -> str:
        return f"lashzone (±{self.band:.0f} N·m at {self.slow_rate:.0f} N·m/s)"


class LowPass(Controller):
    """``filter``: first-order low-pass on the request, T⁺ = T + (1 − e^{−T_s/τ})(r − T)."""

    name = "filter"

    def __init__(self, time_constant: float = 0.15) -> None:
        self.time_constant = check_positive("filter.time_constant", time_constant)

    @classmethod
    def with_aggressiveness(cls, a: float) -> LowPass:
        return cls(time_constant=0.02 + 0.48 * (1.0 - a) ** 2)  # 20 … 500 ms

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self._last = context.initial_request
        self._alpha = 1.0 - math.exp(-context.sample_time / self.time_constant)

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        self._last += self._alpha * (driver_request - self._last)
        return self._last

    def describe(self) -> str:
        return f"filter (τ = {1e3 * self.time_constant:.0f} ms)"


class TorqueDip(Controller):
    """``dip``: the seed's open-loop dip (Section 3.1.4), triggered from measured signals.

    On a tip-in, once the delivered-torque estimate turns positive (the gap starts opening),
    the command drops to ``level`` for ``duration``, then follows the request again.
    """

    name = "dip"

    def __init__(self, level: float = -20.0, duration: float = 0.1) -> None:
        if not math.isfinite(level):
            raise ParameterError("dip.level", level, "a finite torque in N·m")
        self.level = float(level)
        self.duration = check_positive("dip.duration", duration)

    @classmethod
    def with_aggressiveness(cls, a: float) -> TorqueDip:
        return cls(duration=0.02 + 0.16 * (1.0 - a))  # 20 … 180 ms

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self._armed = context.initial_request < 0.0
        self._until = -math.inf
        self._prev_delivered = None

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        d = measurement.delivered_torque_estimate
        if self._armed and driver_request > 0 and self._prev_delivered is not None and (
                self._prev_delivered <= 0.0 < d):
            self._until = t + self.duration
            self._armed = False
        if driver_request < 0:
            self._armed = True
        self._prev_delivered = d
        if t < self._until:
            self.mode = "dip"
            return min(self.level, driver_request)
        self.mode = ""
        return driver_request

    def describe(self) -> str:
        return f"dip ({self.level:.0f} N·m for {1e3 * self.duration:.0f} ms)"

"""Baseline torque shapers: what production and the seed do without feedback design.

Each tunable baseline has an ``aggressiveness`` knob in (0, 1] (1 = the most aggressive
setting), mapped onto its own parameter, so its tuning levels trace its clunk/response
trade-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from torqueshape.controllers.base import Controller, ControllerContext, Measurement, rate_limit
from torqueshape.core.settings import Settings, number, positive

__all__ = [
    "LashZone",
    "LashZoneSettings",
    "LowPass",
    "LowPassSettings",
    "PassThrough",
    "RateLimit",
    "RateLimitSettings",
    "TorqueDip",
    "TorqueDipSettings",
]


class PassThrough(Controller):
    """``none``: the request goes straight to the engine."""

    name = "none"

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        return driver_request


class _Tuned(Controller):
    """A baseline whose tuning is a :class:`Settings` (``settings_class``): built from it, or
    from the defaults with some fields changed (``RateLimit(rate=800)``)."""

    settings_class: type[Settings]

    def __init__(self, settings: Settings | None = None, **changes: float) -> None:
        base = settings if settings is not None else self.settings_class()
        self.settings = base.replace(**changes) if changes else base


@dataclass(frozen=True)
class RateLimitSettings(Settings):
    group = "ratelimit"
    rate: float = positive(400.0, "abs(dT/dt) bound on the request, both directions [N·m/s]")


class RateLimit(_Tuned):
    """``ratelimit``: abs(dT/dt) ≤ rate on the request, both directions [N·m/s]."""

    name = "ratelimit"
    settings_class = RateLimitSettings

    @classmethod
    def with_aggressiveness(cls, a: float) -> RateLimit:
        return cls(rate=50.0 + 1950.0 * a**2)  # 50 … 2000 N·m/s

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self._last = context.initial_request

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        self._last = rate_limit(self._last, driver_request, self.settings.rate,
                                self.context.sample_time)
        return self._last

    def describe(self) -> str:
        return f"ratelimit (rate {self.settings.rate:.0f} N·m/s)"


@dataclass(frozen=True)
class LashZoneSettings(Settings):
    """One band and slow rate per direction. A tip-out's traversal is quasi-static where a
    tip-in's is driven, so its band is narrower and its rate slower: a slow tip-out crosses the
    lashes close to zero delivered torque, and a slow rate at or above the pedal's own does
    nothing (docs/baselines.md, "lashzone in both directions")."""

    group = "lashzone"
    band: float = positive(40.0, "half width of the band around zero torque, rising [N·m]")
    slow_rate: float = positive(150.0, "rate limit inside the band, rising [N·m/s]")
    band_tip_out: float = positive(15.0, "half width of the band, falling [N·m]")
    slow_rate_tip_out: float = positive(30.0, "rate limit inside the band, falling [N·m/s]")
    fast_rate: float = positive(3000.0, "rate limit outside the band [N·m/s]")


class LashZone(_Tuned):
    """``lashzone``: the production approach, in both directions. Full rate outside a band
    around zero torque, a slow rate inside it (where the gap is crossed), each per direction of
    travel: rising (tip-in) ``band``/``slow_rate``, falling (tip-out)
    ``band_tip_out``/``slow_rate_tip_out`` [N·m, N·m/s]. A command about to jump over the band
    stops at its edge first."""

    name = "lashzone"
    settings_class = LashZoneSettings

    @classmethod
    def with_aggressiveness(cls, a: float) -> LashZone:
        # 20 … 1000 N·m/s inside the band rising, a fifth of that falling (as the defaults)
        rate = 20.0 + 980.0 * a**2
        return cls(slow_rate=rate, slow_rate_tip_out=0.2 * rate)

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self._last = context.initial_request

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        s = self.settings
        rising = driver_request >= self._last
        band, slow = (s.band, s.slow_rate) if rising else (s.band_tip_out, s.slow_rate_tip_out)
        inside = -band <= self._last <= band
        crossing = (self._last < -band and driver_request > -band) or (
            self._last > band and driver_request < band)
        rate = slow if inside else s.fast_rate
        target = driver_request
        if crossing and not inside:  # arrive at the band edge, then go slow
            edge = -band if self._last < 0 else band
            target = edge if abs(driver_request - self._last) > abs(edge - self._last) else target
        self.mode = "slow" if inside else "fast"
        self._last = rate_limit(self._last, target, rate, self.context.sample_time)
        return self._last

    def describe(self) -> str:
        s = self.settings
        return (f"lashzone (±{s.band:.0f} N·m at {s.slow_rate:.0f} N·m/s rising, "
                f"±{s.band_tip_out:.0f} N·m at {s.slow_rate_tip_out:.0f} N·m/s falling)")


@dataclass(frozen=True)
class LowPassSettings(Settings):
    group = "filter"
    time_constant: float = positive(0.15, "first-order low-pass time constant τ [s]")


class LowPass(_Tuned):
    """``filter``: first-order low-pass on the request, T⁺ = T + (1 − e^{−T_s/τ})(r − T)."""

    name = "filter"
    settings_class = LowPassSettings

    @classmethod
    def with_aggressiveness(cls, a: float) -> LowPass:
        return cls(time_constant=0.02 + 0.48 * (1.0 - a) ** 2)  # 20 … 500 ms

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self._last = context.initial_request
        self._alpha = 1.0 - math.exp(-context.sample_time / self.settings.time_constant)

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        self._last += self._alpha * (driver_request - self._last)
        return self._last

    def describe(self) -> str:
        return f"filter (τ = {1e3 * self.settings.time_constant:.0f} ms)"


@dataclass(frozen=True)
class TorqueDipSettings(Settings):
    group = "dip"
    level: float = number(-20.0, doc="command during the dip [N·m]")
    duration: float = positive(0.1, "how long the dip lasts [s]")


class TorqueDip(_Tuned):
    """``dip``: the seed's open-loop dip (Section 3.1.4), triggered from measured signals.

    On a tip-in, once the delivered-torque estimate turns positive (the gap starts opening),
    the command drops to ``level`` for ``duration``, then follows the request again.
    """

    name = "dip"
    settings_class = TorqueDipSettings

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
            self._until = t + self.settings.duration
            self._armed = False
        if driver_request < 0:
            self._armed = True
        self._prev_delivered = d
        if t < self._until:
            self.mode = "dip"
            return min(self.settings.level, driver_request)
        self.mode = ""
        return driver_request

    def describe(self) -> str:
        return f"dip ({self.settings.level:.0f} N·m for {1e3 * self.settings.duration:.0f} ms)"

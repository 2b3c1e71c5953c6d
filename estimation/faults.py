"""Sensor faults: which channels the filter may use this period, and the events found.

Per rear wheel speed (before the two are averaged into the hub channel):

- **NaN or infinite**: unusable this period;
- **dropped out**: it reads below half of the other wheel's speed while that one reads above
  ``min_speed`` (a tone ring or its wiring lost);
- **frozen**: it has repeated the same value for ``frozen_periods`` periods while the other
  wheel's reading moved (a stale bus message).

Per filter channel (after the averaging): not finite, or a normalized innovation
abs(ν)/√S above ``gate``, and above the channel's floor (what no model error at an impact
reaches), for the channel's ``periods`` in a row (the torque signal: one, a jump; a speed
that runs away: a few). Such a channel is left out until its innovation against the
prediction is back inside the gate for ``recovery`` periods. Every new fault is one event
"t = … s: what".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ChannelMonitor", "WheelCheck"]


@dataclass
class WheelCheck:
    """The two rear wheel speeds → the usable mean [rad/s], or NaN when neither is usable."""

    frozen_periods: int
    min_speed: float = 2.0  # rad/s at the wheel
    _last: list[float] = field(default_factory=lambda: [math.nan, math.nan])
    _repeats: list[int] = field(default_factory=lambda: [0, 0])
    _bad: list[str] = field(default_factory=lambda: ["", ""])

    def __call__(self, t: float, left: float, right: float, events: list[str]) -> float:
        values = [left, right]
        for i in range(2):
            self._repeats[i] = self._repeats[i] + 1 if values[i] == self._last[i] else 0
            self._last[i] = values[i]
        bad = [self._why(i, values) for i in range(2)]
        for i, side in enumerate(("left", "right")):
            if bad[i] and bad[i] != self._bad[i]:
                events.append(f"t = {t:.3f} s: {side} wheel speed {bad[i]}")
            self._bad[i] = bad[i]
        good = [v for v, b in zip(values, bad, strict=True) if not b]
        return float(np.mean(good)) if good else math.nan

    @property
    def faulty(self) -> bool:
        """Whether either wheel was faulty at the last sample."""
        return any(self._bad)

    def _why(self, i: int, values: list[float]) -> str:
        v, other = values[i], values[1 - i]
        if not math.isfinite(v):
            return "not a number"
        if math.isfinite(other) and other > self.min_speed and v < 0.5 * other:
            return "dropped out"
        if self._repeats[i] >= self.frozen_periods and self._repeats[1 - i] < self.frozen_periods:
            return "frozen"
        return ""


@dataclass
class ChannelMonitor:
    """Gates each filter channel on its normalized innovation (module docstring)."""

    names: tuple[str, ...]
    gate: float
    periods: np.ndarray  # per channel
    floors: np.ndarray  # the smallest deviation taken as a fault, per channel
    recovery: int = 20  # periods inside the gate before a channel left out is used again
    _count: np.ndarray = field(init=False)
    _out: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self._count = np.zeros(len(self.names), dtype=int)
        self._out = np.zeros(len(self.names), dtype=bool)

    def valid(self, y: np.ndarray) -> np.ndarray:
        """1 for a channel to use this period: finite and not left out."""
        return (np.isfinite(y) & ~self._out).astype(float)

    def check(self, t: float, y: np.ndarray, predicted: np.ndarray, spread: np.ndarray,
              events: list[str]) -> None:
        """Count each channel's periods outside the gate, abs(y − ŷ⁻) > max(gate·σ⁻, floor) (prior
        prediction and its σ, whether the channel was used or not); leave it out after
        ``periods`` of them, take it back after ``recovery`` inside."""
        with np.errstate(invalid="ignore"):
            outside = ~(np.abs(y - predicted) <= np.maximum(self.gate * spread, self.floors))
        for i, name in enumerate(self.names):
            if outside[i] != self._out[i]:
                self._count[i] += 1
            else:
                self._count[i] = 0
            if self._count[i] >= (self.recovery if self._out[i] else self.periods[i]):
                self._out[i] = outside[i]
                self._count[i] = 0
                if self._out[i]:
                    events.append(f"t = {t:.3f} s: {name} left out (innovation over "
                                  f"{self.gate:g} σ for {self.periods[i]} periods)")

    @property
    def left_out(self) -> tuple[str, ...]:
        return tuple(n for n, o in zip(self.names, self._out, strict=True) if o)

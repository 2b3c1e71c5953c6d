"""Typed simulation results: time plus named signals in SI, written to CSV with units in the names.

Inside, every signal is SI (rad/s, rad, N·m, m/s ...). At the edge (CSV, plots) speeds go to rpm
and angles to degrees, and each column name carries its unit: ``engine_speed_rpm``,
``transmission_backlash_position_deg``, ``propshaft_torque_nm``, ``vehicle_acceleration_m_s2``.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torqueshape.core.atomic import atomic_write_text
from torqueshape.core.units import rad_s_to_rpm

__all__ = [
    "BacklashEvent",
    "Trace",
    "detect_backlash_events",
    "edge_column",
]

# SI unit → (edge unit suffix, factor from SI to the edge unit)
_EDGE = {
    "rad/s": ("rpm", 30.0 / math.pi),
    "rad": ("deg", 180.0 / math.pi),
    "N·m": ("nm", 1.0),
    "N·m/s": ("nm_s", 1.0),
    "m/s": ("m_s", 1.0),
    "m/s²": ("m_s2", 1.0),
    "m/s³": ("m_s3", 1.0),
    "N": ("n", 1.0),
    "s": ("s", 1.0),
    "%": ("percent", 1.0),
    "-": ("", 1.0),
}


def edge_column(name: str, unit: str) -> tuple[str, float]:
    """Column name with its edge unit and the factor to apply to the SI values."""
    suffix, factor = _EDGE.get(unit, ("", 1.0))
    return (f"{name}_{suffix}" if suffix else name), factor


@dataclass(frozen=True)
class BacklashEvent:
    """A backlash element's flank contact starting (``closing``) or ending (``opening``).

    ``rel_speed`` is the relative speed across the element at that instant [rad/s], in the
    element's own frame (transmission: input side; final drive: output side).
    """

    time: float
    element: str  # "transmission" | "final_drive"
    kind: str  # "closing" | "opening"
    flank: str  # "positive" | "negative"
    rel_speed: float


@dataclass
class Trace:
    """Time [s] and named signals (SI), with their units and the backlash events seen."""

    time: np.ndarray
    signals: dict[str, np.ndarray]
    units: dict[str, str]
    events: list[BacklashEvent] = field(default_factory=list)
    info: dict[str, object] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; have: {', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def at(self, name: str, t: float) -> float:
        """Signal value at time ``t``, linearly interpolated."""
        return float(np.interp(t, self.time, self[name]))

    def edge(self, name: str) -> np.ndarray:
        """Signal in its edge unit (rpm, deg, ...)."""
        return self[name] * edge_column(name, self.units[name])[1]

    def closures(self, element: str | None = None) -> list[BacklashEvent]:
        return [e for e in self.events
                if e.kind == "closing" and (element is None or e.element == element)]

    def to_csv_text(self) -> str:
        buf = io.StringIO()
        cols = [("time_s", self.time)]
        for name, values in self.signals.items():
            col, factor = edge_column(name, self.units[name])
            cols.append((col, values * factor))
        w = csv.writer(buf, lineterminator="\n")
        w.writerow([c for c, _ in cols])
        data = np.column_stack([v for _, v in cols])
        for row in data:
            w.writerow([f"{v:.10g}" for v in row])
        return buf.getvalue()

    def to_csv(self, path: str | Path) -> None:
        """Write all signals, edge units in the column names, atomically."""
        atomic_write_text(Path(path), self.to_csv_text())

    def events_csv_text(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["time_s", "element", "kind", "flank", "rel_speed_rad_s", "rel_speed_rpm"])
        for e in self.events:
            w.writerow([f"{e.time:.6f}", e.element, e.kind, e.flank, f"{e.rel_speed:.6g}",
                        f"{rad_s_to_rpm(e.rel_speed):.6g}"])
        return buf.getvalue()

    def events_to_csv(self, path: str | Path) -> None:
        atomic_write_text(Path(path), self.events_csv_text())


def detect_backlash_events(
    time: np.ndarray, rel_angle: np.ndarray, rel_speed: np.ndarray, half_gap: float, element: str
) -> list[BacklashEvent]:
    """Contact changes of one element from a finely sampled relative angle.

    Contact on the positive flank is φ > b, on the negative one φ < −b. A crossing of ±b between
    two samples is located by linear interpolation, and the relative speed interpolated there.
    """
    events: list[BacklashEvent] = []
    for flank, inside in (("positive", rel_angle > half_gap), ("negative", rel_angle < -half_gap)):
        level = half_gap if flank == "positive" else -half_gap
        change = np.flatnonzero(inside[1:] != inside[:-1])
        for k in change:
            a0, a1 = rel_angle[k] - level, rel_angle[k + 1] - level
            s = 0.0 if a1 == a0 else float(np.clip(a0 / (a0 - a1), 0.0, 1.0))
            t = float(time[k] + s * (time[k + 1] - time[k]))
            w = float(rel_speed[k] + s * (rel_speed[k + 1] - rel_speed[k]))
            kind = "closing" if inside[k + 1] else "opening"
            events.append(BacklashEvent(t, element, kind, flank, w))
    events.sort(key=lambda e: e.time)
    return events

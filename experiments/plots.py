"""Figures, in the seed report's three-panel layout (Figures 3.1-3.7), written atomically."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt

from torqueshape.core.atomic import atomic_write
from torqueshape.plant.trace import Trace

__all__ = [
    "save_figure",
    "three_panel",
]


def three_panel(trace: Trace, title: str = ""):
    """(a) requested and delivered torque; (b) engine, transmission input and reflected wheel
    speed [rpm]; (c) transmission and final-drive backlash positions [deg]."""
    t = trace.time
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    a, b, c = axes
    a.plot(t, trace["torque_request"], "r-", label="requested")
    a.plot(t, trace["delivered_torque"], "b--", label="delivered")
    a.set_ylabel("engine torque [N·m]")
    a.legend(loc="best")
    a.set_title("(a) torque" + (f" — {title}" if title else ""))
    b.plot(t, trace.edge("engine_speed"), color="goldenrod", lw=2.5, label="engine")
    b.plot(t, trace.edge("turbine_speed"), "b:", lw=1.5, label="transmission input")
    b.plot(t, trace.edge("wheel_speed_reflected"), "g-", lw=1.0,
           label="wheel, reflected to transmission input")
    b.set_ylabel("speed [rpm]")
    b.legend(loc="best")
    b.set_title("(b) speeds")
    c.plot(t, trace.edge("transmission_backlash_position"), "m-", label="transmission")
    c.plot(t, trace.edge("final_drive_backlash_position"), "c-", label="final drive")
    c.set_ylabel("backlash position [deg]")
    c.set_xlabel("time [s]")
    c.legend(loc="best")
    c.set_title("(c) backlash positions")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def save_figure(fig, path: str | Path, dpi: int = 110) -> None:
    """Save a PNG atomically and close the figure."""
    try:
        atomic_write(Path(path), lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
    finally:
        plt.close(fig)

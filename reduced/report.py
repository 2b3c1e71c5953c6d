"""The reduced model's validation report: frequency table, tip-in fit, Bode plots."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from torqueshape.core.atomic import atomic_write, atomic_write_text
from torqueshape.core.provenance import provenance
from torqueshape.core.units import REFERENCE_ENGINE_SPEED_RPM, rad_s_to_rpm
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.reduced.validate import bode_data, frequency_table, tip_in_comparison

__all__ = [
    "CLOSURE_TOLERANCE_S",
    "FIT_TARGET",
    "FREQUENCY_TOLERANCE",
    "write_report",
]

FREQUENCY_TOLERANCE = 0.03
FIT_TARGET = 85.0
CLOSURE_TOLERANCE_S = 0.010


def write_report(params: DrivelineParams, gear, out: Path,
                 command: str = "torqueshape reduce --report") -> bool:
    """Write ``report.md``, ``bode.png`` and ``tip_in.png`` into ``out``; True if all pass."""
    rows = frequency_table(params)
    cmp_ = tip_in_comparison(params, gear)
    omega = 2 * np.pi * np.logspace(-1, 2.5, 300)
    bode = bode_data(params, gear, omega)
    worst = max(abs(r / f - 1) for _, f, r in rows)
    ok_f = worst <= FREQUENCY_TOLERANCE
    ok_fit = min(cmp_.fit_engine_speed, cmp_.fit_vehicle_acceleration) >= FIT_TARGET
    ok_gap = cmp_.closure_error <= CLOSURE_TOLERANCE_S
    fig = _bode_figure(bode, omega, gear)
    fig2 = _tip_in_figure(cmp_)
    text = _report_text(gear, rows, cmp_, worst, ok_f, ok_gap, command)
    atomic_write(out / "bode.png", lambda p: fig.savefig(p, format="png", dpi=100))
    atomic_write(out / "tip_in.png", lambda p: fig2.savefig(p, format="png", dpi=100))
    plt.close(fig)
    plt.close(fig2)
    atomic_write_text(out / "report.md", text)
    return ok_f and ok_fit and ok_gap


def _bode_figure(bode, omega, gear):
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    labels = ["engine speed / demand [rad/s per N·m]", "vehicle accel. / demand [m/s² per N·m]"]
    for j, lab in enumerate(labels):
        for name, style in (("full", "k-"), ("reduced", "r--"), ("balanced", "b:")):
            h = bode[name][j]
            axes[0, j].loglog(omega / (2 * np.pi), np.abs(h), style, label=name)
            axes[1, j].semilogx(omega / (2 * np.pi), np.degrees(np.unwrap(np.angle(h))), style)
        axes[0, j].set_title(lab)
        axes[1, j].set_xlabel("frequency [Hz]")
        axes[0, j].legend()
        for ax in axes[:, j]:
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel("magnitude")
    axes[1, 0].set_ylabel("phase [deg]")
    fig.suptitle(f"Full linearization vs reduced two-inertia vs balanced truncation, gear {gear}")
    fig.tight_layout()

    return fig


def _tip_in_figure(cmp_):
    fig2, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t = cmp_.time
    ax[0].plot(t, rad_s_to_rpm(cmp_.full["engine_speed"]), "k-", label="full plant")
    ax[0].plot(t, rad_s_to_rpm(cmp_.reduced["engine_speed"]), "r--", label="reduced")
    ax[0].set_ylabel("engine speed [rpm]")
    ax[0].legend()
    ax[1].plot(t, cmp_.full["vehicle_acceleration"], "k-")
    ax[1].plot(t, cmp_.reduced["vehicle_acceleration"], "r--")
    ax[1].set_ylabel("vehicle acceleration [m/s²]")
    ax[1].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig2.tight_layout()

    return fig2


def _report_text(gear, rows, cmp_, worst: float, ok_f: bool, ok_gap: bool,
                 command: str) -> str:
    lines = [
        f"# Reduced model validation (gear {gear})", "",
        provenance(command), "",
        (f"## Shuffle frequency: reduced vs full linearization "
         f"({REFERENCE_ENGINE_SPEED_RPM:g} rpm, cruise, contact)"),
        "",
        "| gear | full [Hz] | reduced [Hz] | error |", "|---|---|---|---|",
    ]
    lines += [f"| {g} | {f:.3f} | {r:.3f} | {100 * (r / f - 1):+.2f}% |" for g, f, r in rows]
    lines += [
        "", f"Worst: {100 * worst:.2f}% (target ≤ 3%): **{'PASS' if ok_f else 'FAIL'}**", "",
        "## Tip-in through both backlashes (seed 3.1.2.2 input), nonlinear full vs reduced", "",
        "| measure | value | target | result |", "|---|---|---|---|",
        (f"| NRMSE fit, engine speed | {cmp_.fit_engine_speed:.1f}% | ≥ 85% | "
         f"{'PASS' if cmp_.fit_engine_speed >= FIT_TARGET else 'FAIL'} |"),
        (f"| NRMSE fit, vehicle acceleration | {cmp_.fit_vehicle_acceleration:.1f}% | ≥ 85% | "
         f"{'PASS' if cmp_.fit_vehicle_acceleration >= FIT_TARGET else 'FAIL'} |"),
        (f"| gap closes (full: final drive) | {cmp_.closure_full:.4f} s vs "
         f"{cmp_.closure_reduced:.4f} s: {1e3 * cmp_.closure_error:.1f} ms | ≤ 10 ms | "
         f"{'PASS' if ok_gap else 'FAIL'} |"), "",
        "![tip-in](tip_in.png)", "", "## Bode", "", "![bode](bode.png)", "",
    ]
    return "\n".join(lines)

"""The output-feedback Monte Carlo: controllers on drawn trucks and sensors, each paired with
``none`` on the same truck.

:func:`monte_carlo` draws ``n`` trucks (:func:`~torqueshape.experiments.draws.draws`: backlash,
half-shaft stiffness, mass, the torque signal's bias, gain error and noise) and runs every
controller and ``none`` on each (:func:`~torqueshape.experiments.draws.paired_runs`); the
controllers keep their nominal model. :func:`summarize` gives per controller:

- ``stalled``: runs that stalled (a failure, never a win);
- ``below_none``: the share of draws whose clunk is below ``none``'s on that truck;
- ``clunk_reduction_median`` (and the 10th and 90th percentiles of the reduction,
  1 − clunk/clunk_none): how much of ``none``'s clunk is gone;
- ``shuffle_dev_reduction_median``: the same for the deviation shuffle;
- ``fallbacks`` and ``sensor_faults``: their totals over the draws.

``torqueshape monte-carlo`` writes the rows (``draws.csv``), the summary (``summary.md``,
``summary.json``) and the distributions (``monte-carlo.png``: the ECDF of clunk / clunk_none
per controller, and that ratio against the backlash factor).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable

import numpy as np

from torqueshape.experiments.compare import failures_markdown
from torqueshape.experiments.draws import draws, paired_runs
from torqueshape.experiments.scenario import Scenario

__all__ = ["monte_carlo", "monte_carlo_figure", "monte_carlo_markdown", "rows_csv",
           "summarize"]


def monte_carlo(scenario: Scenario, controllers: tuple[str, ...], n: int, seed: int,
                progress: Callable[[str], None] | None = None,
                failures: list[dict] | None = None) -> list[dict]:
    """One row per draw and controller (``none`` included), :func:`paired_runs`'s; with
    ``failures``, a run that raises is listed there and the others go on."""
    return paired_runs(scenario, controllers, draws(n, seed), progress=progress,
                       failures=failures)


def _reduction(own: list[dict], base: dict[int, dict], metric: str) -> np.ndarray:
    """1 − metric / ``none``'s on the same draw, over the draws where ``none``'s is > 0."""
    return np.array([1.0 - r[metric] / base[r["draw"]][metric] for r in own
                     if base[r["draw"]][metric] > 0])


def summarize(rows: list[dict]) -> dict[str, dict[str, float]]:
    """Per controller (``none`` left out): the module docstring's figures."""
    out = {}
    base = {r["draw"]: r for r in rows if r["controller"] == "none"}
    for name in dict.fromkeys(r["controller"] for r in rows if r["controller"] != "none"):
        own = [r for r in rows if r["controller"] == name]
        clunk = _reduction(own, base, "clunk_rad_s")
        shuffle = _reduction(own, base, "shuffle_dev_p2p_m_s2")
        out[name] = {
            "draws": float(len(own)),
            "stalled": float(sum(r["stalled"] > 0 for r in own)),
            "below_none": float(np.mean([r["clunk_vs_none"] < 1.0 for r in own])),
            "clunk_reduction_median": float(np.median(clunk)),
            "clunk_reduction_p10": float(np.percentile(clunk, 10)),
            "clunk_reduction_p90": float(np.percentile(clunk, 90)),
            "shuffle_dev_reduction_median": float(np.median(shuffle)),
            "fallbacks": float(sum(r.get("fallbacks", 0.0) for r in own)),
            "sensor_faults": float(sum(r.get("sensor_faults", 0.0) for r in own)),
        }
    return out


def rows_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r))
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def monte_carlo_markdown(scenario: str, summary: dict[str, dict[str, float]], n: int,
                         seed: int, header: str, failures: list[dict] = ()) -> str:
    def pct(v: float) -> str:
        return "—" if not math.isfinite(v) else f"{100 * v:.0f}%"

    lines = ["# Monte Carlo: controllers on drawn trucks and sensors", "", header, "",
             (f"{n} draws (seed {seed}) on `{scenario}`: backlash × (1 ± 0.3), half-shaft "
              "stiffness × (1 ± 0.2), mass × (1 ± 0.15), the torque signal's bias ±10 N·m, "
              "gain error ±5% and noise 0.5–2 N·m (`experiments/draws.py`). Every controller "
              "keeps its nominal model; each draw is paired with `none` on the same truck. "
              "Reduction = 1 − metric / `none`'s on that truck."), "",
             ("| controller | draws | stalled | clunk below none | median clunk reduction "
             "| 10th–90th percentile | median shuffle-dev reduction | fallbacks | sensor "
             "faults |"), "|---|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append(
            f"| {name} | {s['draws']:.0f} | {s['stalled']:.0f} | {pct(s['below_none'])} | "
            f"{pct(s['clunk_reduction_median'])} | {pct(s['clunk_reduction_p10'])} … "
            f"{pct(s['clunk_reduction_p90'])} | {pct(s['shuffle_dev_reduction_median'])} | "
            f"{s['fallbacks']:.0f} | {s['sensor_faults']:.0f} |")
    if failures:
        lines += ["", *failures_markdown("Failed runs", ("draw", "controller", "error"),
                                         [(f["draw"], f["controller"], f["error"])
                                          for f in failures])]
    return "\n".join(lines if failures else [*lines, ""])


def monte_carlo_figure(rows: list[dict]):
    """The ECDF of clunk / clunk_none per controller, and the ratio against the backlash
    factor (stalled runs marked ×)."""
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    for name in dict.fromkeys(r["controller"] for r in rows if r["controller"] != "none"):
        own = [r for r in rows if r["controller"] == name]
        ratio = np.sort([r["clunk_vs_none"] for r in own])
        ax1.step(np.r_[ratio[0], ratio], np.arange(len(ratio) + 1) / len(ratio), where="post",
                 label=name)
        ok = [r for r in own if not r["stalled"]]
        bad = [r for r in own if r["stalled"]]
        line = ax2.plot([r["backlash"] for r in ok], [r["clunk_vs_none"] for r in ok], ".",
                        label=name)[0]
        if bad:
            ax2.plot([r["backlash"] for r in bad], [r["clunk_vs_none"] for r in bad], "x",
                     color=line.get_color(), label=f"{name}: stalled")
    ax1.axvline(1.0, color="k", lw=0.8)
    ax1.set_xlabel("clunk / clunk of none on the same truck [-]")
    ax1.set_ylabel("share of draws [-]")
    ax1.set_title("ECDF of the clunk ratio")
    ax2.axhline(1.0, color="k", lw=0.8)
    ax2.set_xlabel("backlash factor on the truck (the controllers' model: 1) [-]")
    ax2.set_ylabel("clunk / clunk of none [-]")
    ax2.set_title("clunk ratio against the truck's backlash")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    return fig

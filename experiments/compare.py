"""``torqueshape compare``: every controller on every scenario, in closed loop, side by side."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from torqueshape.controllers import registry
from torqueshape.core.atomic import atomic_write_text
from torqueshape.core.errors import OperatingPointError
from torqueshape.core.outdir import safe_name
from torqueshape.core.provenance import provenance
from torqueshape.core.settings import Settings
from torqueshape.experiments.closed_loop import ClosedLoopResult, HarnessSettings, run_closed_loop
from torqueshape.experiments.deviation import (
    DEVIATION_METRICS,
    IdealReference,
    deviation_metrics,
    ideal_reference,
)
from torqueshape.experiments.metrics import (
    METRIC_NAMES,
    TIMING_NAMES,
    drivability_metrics,
    solve_time_summary,
)
from torqueshape.experiments.plots import save_figure
from torqueshape.experiments.scenario import Scenario, scenario_by_name
from torqueshape.plant.steady_state import solve_operating_point

__all__ = [
    "DEFAULT_SCENARIOS",
    "HEADLINE",
    "TUNING_LEVELS",
    "Progress",
    "Row",
    "RunFailure",
    "default_scenarios",
    "failures_markdown",
    "metrics_row",
    "overlay_figure",
    "pareto_figure",
    "reference_acceleration",
    "rows_csv",
    "run_comparison",
    "summary_markdown",
    "timing_csv",
    "write_outputs",
]

DEFAULT_SCENARIOS = ("tip-in-traversal-500", "tip-in-traversal-1000", "tip-out-traversal-150")
TUNING_LEVELS = (0.05, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9, 1.0)
#: What summary.md shows and ranks on: the metrics against the ideal lash-free truck
#: (experiments/deviation.py), clunk first. The older columns stay in metrics.csv/json.
HEADLINE = ("clunk_rad_s", "clunk_energy_j", "impacts", "jerk_peak_lp_m_s3",
            "shuffle_dev_p2p_m_s2", "surge_m_s2", "overdelivery_nm", "response_loss_s",
            "response_delay_s", "vdv_dev_m_s175", "stalled", "fallbacks", "sensor_faults")


def reference_acceleration(scenario: Scenario,
                           slipping: float | None = None) -> tuple[float, float]:
    """(t_change, a_final): when the request starts to change, and the quasi-steady vehicle
    acceleration the final request gives at the scenario's engine speed — one reference for
    every controller. Where the lock-up clutch cannot hold that point, ``slipping`` (the ideal
    truck's settled acceleration, which has the converter slipping) is a_final; without it
    that is an :class:`~torqueshape.core.errors.OperatingPointError`."""
    params = scenario.params()
    final = float(scenario.request()(scenario.duration))
    e = params.engine
    top = params.si.full_load_torque_at(scenario.engine_speed)
    delivered = min(max(final, e.motoring_torque), top)
    contact = "positive" if delivered >= 0 else "negative"
    try:
        op = solve_operating_point(params, scenario.gear, scenario.engine_speed, delivered,
                                   contact=contact,
                                   tcc_capacity=float(scenario.tcc_capacity()(scenario.duration)),
                                   grade_percent=scenario.grade_percent,
                                   wind_speed=scenario.wind_speed)
    except OperatingPointError:
        if slipping is None:
            raise
        return scenario.request_change_time(), slipping
    return scenario.request_change_time(), op.acceleration


@dataclass(frozen=True)
class RunFailure:
    """A run that raised: the others are still measured and written; the CLI exits 1."""

    scenario: str
    controller: str
    error: str


@dataclass
class Row:
    scenario: str
    controller: str
    description: str
    measurement: str  # "ideal signals" | "production sensors" | "oracle (full state)"
    aggressiveness: float | None
    metrics: dict[str, float]
    estimator: str = "—"
    reference: bool = False  # a reference row (exact signals, the truck's own model)
    #: wall-clock figures (TIMING_NAMES): ``timing.csv`` only, so the metrics reproduce
    timing: dict[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.measurement.startswith("oracle"):  # a full-state row is always a reference
            self.reference = True

    def flat(self) -> dict:
        return {"scenario": self.scenario, "controller": self.controller,
                "description": self.description, "measurement": self.measurement,
                "estimator": self.estimator, "reference": self.reference,
                "aggressiveness": self.aggressiveness, **self.metrics}


def metrics_row(res: ClosedLoopResult, ref: tuple[float, float],
                aggressiveness: float | None = None, ideal: IdealReference | None = None) -> Row:
    """The metrics of one closed-loop run against ``ref`` = (t_change, a_final), the
    reference of :func:`reference_acceleration`, as one row of the comparison; with ``ideal``
    (:func:`~torqueshape.experiments.deviation.ideal_reference`) the metrics against the ideal
    lash-free truck too."""
    s = res.scenario
    params = s.params()
    m = drivability_metrics(res.trace, t_change=ref[0], a_final=ref[1],
                            gear_ratio=params.gear_ratio(s.gear), window=s.metrics_window,
                            fallbacks=res.fallbacks)
    if ideal is not None:
        m |= deviation_metrics(res.trace, ideal.ideal, ideal.window, params=params,
                               gear=s.gear, start_contact=s.contact)
    m["sensor_faults"] = float(len(res.sensor_faults))
    sensors = res.trace.info.get("sensors", "ideal")
    return Row(s.name, res.controller, res.description,
               "oracle (full state)" if res.uses_oracle else (
                   "production sensors" if sensors == "production" else "ideal signals"),
               aggressiveness, m, res.estimator, res.reference or res.uses_oracle,
               solve_time_summary(res.solve_times_ms))


class Progress:
    """A one-line text progress bar on stderr."""

    def __init__(self, total: int, stream=None) -> None:
        # stderr as it is now, not as it was at import (a test's capture, since closed)
        self.total, self.done, self.stream = total, 0, stream or sys.stderr

    def __call__(self, label: str) -> None:
        self.done += 1
        width = 30
        filled = round(width * self.done / self.total)
        self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} "
                          f"{label[:60]:<60}")
        if self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def run_comparison(scenarios: list[Scenario], controllers: list[str], *, tuning: bool = False,
                   settings: HarnessSettings | None = None,
                   progress: Callable[[str], None] | None = None,
                   controller_settings: Mapping[str, Settings] | None = None):
    """Runs, metric rows, tuning rows (every tunable controller at each of
    :data:`TUNING_LEVELS` of its aggressiveness, only with ``tuning``) and the runs that
    failed (:class:`RunFailure`)."""
    tunable = [c for c in controllers if registry.make_tuned(c, 1.0) is not None]
    total = len(scenarios) * (len(controllers) + (len(tunable) * len(TUNING_LEVELS) if tuning
                                                  else 0))
    progress = progress or Progress(total)
    results: dict[tuple[str, str], ClosedLoopResult] = {}
    rows, tuning_rows, failures = [], [], []

    def run(scn, controller, name, aggressiveness, ref, ideal, into):
        try:
            res = run_closed_loop(scn, controller, settings)
            into.append(metrics_row(res, ref, aggressiveness, ideal))
            return res
        except Exception as exc:  # one failed run must not lose the others: reported, exit 1
            failures.append(RunFailure(scn.name, name, f"{type(exc).__name__}: {exc}"))
            return None
        finally:
            progress(f"{scn.name} × {name}" + ("" if aggressiveness is None
                                               else f" @ {aggressiveness:.2f}"))

    for scn in scenarios:
        ideal = ideal_reference(scn)
        ref = reference_acceleration(scn, slipping=ideal.window.final)
        for name in controllers:
            res = run(scn, registry.make(name, controller_settings), name, None, ref, ideal, rows)
            if res is not None:
                results[(scn.name, name)] = res
        if tuning:
            for name in tunable:
                for a in TUNING_LEVELS:
                    run(scn, registry.make_tuned(name, a), name, a, ref, ideal, tuning_rows)
    return results, rows, tuning_rows, failures


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:.3g}"


def _rank_key(r: Row) -> tuple:
    """Stalled runs last, then by clunk, then by the time spent behind the ideal."""
    m = r.metrics
    loss = m.get("response_loss_s", math.nan)
    return (m.get("stalled", 0.0) > 0, m["clunk_rad_s"], math.inf if math.isnan(loss) else loss)


def _cell(r: Row, base: Row | None, k: str) -> str:
    v = r.metrics.get(k, math.nan)
    cell = _fmt(v)
    if base is not None and r is not base and k not in ("fallbacks", "sensor_faults", "stalled",
                                                         "impacts",
                                                         "frontier_gap_s"):
        b = base.metrics.get(k, math.nan)
        if b and not math.isnan(b) and not math.isnan(v):
            cell += f" ({100 * (v / b - 1):+.0f}%)"
    return cell


def failures_markdown(title: str, header: tuple[str, ...], rows) -> list[str]:
    """The lines of a ``## title`` section, one table row per failed run (its cells), and a
    blank line; nothing when no run failed (compare, monte-carlo and limits report theirs)."""
    if not rows:
        return []
    return [f"## {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(str(c) for c in r) + " |" for r in rows), ""]


def summary_markdown(rows: list[Row], command: str = "torqueshape compare",
                     failures: list[RunFailure] = ()) -> str:
    intro = ("Measured against the ideal lash-free truck (same engine, rigid shafts) in one "
             "window per scenario, the same for every controller; ranked per scenario with "
             "stalled runs last (marked **stalled**: a lash not closed on the request's side, "
             "or the rise short of 90%, a second after the ideal's T90), then by clunk (the "
             "largest relative speed at a closure, at the element's output shaft), then by "
             "response loss (time spent behind the ideal). Each metric with its change against "
             "`none`. Rows marked *reference* read exact signals (the MPC's: the plant's full "
             "state) and run on the truck's own parameters: no truck could run them. Every "
             "other row reads its sensors through its estimator, on its own nominal model. "
             "Definitions: `docs/metrics.md`; the older columns are in `metrics.csv`.")
    out = ["# Closed-loop comparison", "", provenance(command), "", intro, ""]
    out += failures_markdown("Failed runs", ("scenario", "controller", "error"),
                             [(f.scenario, f.controller, f.error) for f in failures])
    shown = HEADLINE + (("frontier_gap_s",) if any("frontier_gap_s" in r.metrics for r in rows)
                        else ())
    for scn in dict.fromkeys(r.scenario for r in rows):
        rs = sorted((r for r in rows if r.scenario == scn), key=_rank_key)
        base = next((r for r in rs if r.controller == "none"), None)
        out += [f"## {scn}", "", "| rank | controller | sensors | estimator | "
                + " | ".join(shown) + " |", "|" + "---|" * (4 + len(shown))]
        for i, r in enumerate(rs, 1):
            rank = f"{i} **stalled**" if r.metrics.get("stalled", 0.0) > 0 else str(i)
            sensors = ("*reference*: " if r.reference else "") + r.measurement
            out.append(f"| {rank} | {r.description} | {sensors} | {r.estimator} | "
                       + " | ".join(_cell(r, base, k) for k in shown) + " |")
        out.append("")
    return "\n".join(out)


def rows_csv(rows: list[Row]) -> str:
    buf = io.StringIO()
    fields = ["scenario", "controller", "description", "measurement", "estimator", "reference",
              "aggressiveness", *METRIC_NAMES, "sensor_faults", *DEVIATION_METRICS]
    if any("frontier_gap_s" in r.metrics for r in rows):
        fields.append("frontier_gap_s")
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.flat().items()})
    return buf.getvalue()


def timing_csv(rows: list[Row]) -> str:
    """The runs' wall-clock step times (TIMING_NAMES), one row per run: what two identical
    runs do not reproduce."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["scenario", "controller", "aggressiveness",
                                        *TIMING_NAMES], lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({"scenario": r.scenario, "controller": r.controller,
                    "aggressiveness": r.aggressiveness,
                    **{k: f"{v:.6g}" for k, v in r.timing.items()}})
    return buf.getvalue()


def overlay_figure(scn: str, results: dict[tuple[str, str], ClosedLoopResult]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [(c, r) for (s, c), r in results.items() if s == scn]
    fig, ax = plt.subplots(5, 1, figsize=(10, 13), sharex=True)
    first = runs[0][1].trace
    ax[0].plot(first.time, first["driver_request"], "k-", lw=2, label="driver request")
    for c, r in runs:
        tr = r.trace
        ax[0].plot(tr.time, tr["torque_request"], label=c)
        ax[1].plot(tr.time, tr["vehicle_acceleration"], label=c)
        ax[2].plot(tr.time, tr.edge("engine_speed"), label=c)
        ax[3].plot(tr.time, tr.edge("transmission_backlash_position"), label=c)
        ax[4].plot(tr.time, tr.edge("final_drive_backlash_position"), label=c)
    labels = ["torque command [N·m]", "vehicle acceleration [m/s²]", "engine speed [rpm]",
              "transmission backlash [deg]", "final-drive backlash [deg]"]
    for a, lab in zip(ax, labels, strict=True):
        a.set_ylabel(lab)
        a.grid(True, alpha=0.3)
    ax[0].legend(loc="best", fontsize=8)
    ax[0].set_title(scn)
    ax[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def pareto_figure(rows: list[Row], tuning_rows: list[Row], frontiers: Mapping | None = None):
    """Per scenario, clunk against response loss: each row, each tuning sweep, and with
    ``frontiers`` the frontier's Pareto points (an upper estimate of the least loss)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scns = list(dict.fromkeys(r.scenario for r in rows))
    fig, axes = plt.subplots(1, len(scns), figsize=(6 * len(scns), 5), squeeze=False)
    for ax, scn in zip(axes[0], scns, strict=True):
        for name in dict.fromkeys(r.controller for r in tuning_rows if r.scenario == scn):
            pts = sorted((r.metrics["response_loss_s"], r.metrics["clunk_rad_s"])
                         for r in tuning_rows if r.scenario == scn and r.controller == name)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=4, label=f"{name} tuning")
        for r in rows:
            if r.scenario == scn:
                ax.plot(r.metrics["response_loss_s"], r.metrics["clunk_rad_s"], "k*", ms=10)
                ax.annotate(r.controller, (r.metrics["response_loss_s"], r.metrics["clunk_rad_s"]),
                            textcoords="offset points", xytext=(4, 4), fontsize=8)
        front = (frontiers or {}).get(scn)
        if front is not None:
            par = [(p.replayed["response_loss_s"], p.replayed["clunk_rad_s"])
                   for p in front.pareto()]
            if par:
                ax.plot(*zip(*sorted(par), strict=True), "k--", lw=1,
                        label="frontier (upper estimate)")
        ax.set_xlabel("response loss against the ideal truck [s]")
        ax.set_ylabel("clunk [rad/s]")
        ax.set_title(scn)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def write_outputs(out: Path, results, rows: list[Row], tuning_rows: list[Row],
                  command: str = "torqueshape compare",
                  failures: list[RunFailure] = (), frontiers: Mapping | None = None) -> None:
    """Render everything first, then write each file atomically; failed runs are listed in
    ``summary.md`` and ``metrics.json``. ``frontiers`` (``compare --frontier``: scenario name
    → :class:`~torqueshape.experiments.frontier.Frontier`) go to ``frontier.json`` and
    ``pareto.png``."""
    summary = summary_markdown(rows, command, failures)
    doc = {"runs": [r.flat() for r in rows], "tuning": [r.flat() for r in tuning_rows]}
    if failures:
        doc["failures"] = [dataclasses.asdict(f) for f in failures]
    metrics_json = json.dumps(doc, indent=2,
                              default=lambda v: None if isinstance(v, float) and math.isnan(v)
                              else float(v))
    metrics_csv = rows_csv(rows)
    figures = {f"overlay_{safe_name(s)}.png": overlay_figure(s, results)
               for s in dict.fromkeys(r.scenario for r in rows)}
    figures["pareto.png"] = pareto_figure(rows, tuning_rows, frontiers or {})
    atomic_write_text(out / "metrics.csv", metrics_csv)
    atomic_write_text(out / "metrics.json", metrics_json)
    if tuning_rows:
        atomic_write_text(out / "tuning.csv", rows_csv(tuning_rows))
    atomic_write_text(out / "timing.csv", timing_csv([*rows, *tuning_rows]))
    if frontiers:
        atomic_write_text(out / "frontier.json", json.dumps(
            {k: f.as_dict() for k, f in frontiers.items()}, indent=2,
            default=lambda v: None if isinstance(v, float) and math.isnan(v) else float(v)))
    atomic_write_text(out / "summary.md", summary)
    for name, fig in figures.items():
        save_figure(fig, out / name)


def default_scenarios() -> list[Scenario]:
    return [scenario_by_name(n) for n in DEFAULT_SCENARIOS]

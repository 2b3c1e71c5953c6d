"""A sweep's outputs: the table (Parquet and CSV), its description (``sweep.json``), and the
analysis (``summary.md``, ECDF figures, sensitivity table and figure, the worst runs).

- ``runs.parquet`` (pyarrow) and ``runs.csv``: one row per run, sorted by run id.
- ``sweep.json``: the spec's design, factors and stages, enough for
  ``torqueshape sweep-report`` to analyse the table again without the spec.
- ``summary.md``: per controller and headline metric, the 5th, 25th, 50th, 75th and 95th
  percentiles and the maximum; the failed and stalled runs; the sensitivity indices
  (:mod:`~torqueshape.experiments.sweep_analysis`); the worst runs with their factor values.
- ``ecdf.png``: the empirical distribution per controller of each headline metric.
- ``sensitivity.csv``, ``sensitivity.json``, ``sensitivity.png``: the indices, as bars.
- ``worst/*.toml``: each worst run as a scenario file, re-run alone by the command beside it
  in ``summary.md`` (``torqueshape compare worst/X.toml --controllers NAME``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from torqueshape.core.atomic import atomic_write, atomic_write_text
from torqueshape.core.outdir import safe_name
from torqueshape.experiments.sweep_analysis import analysis_metrics, stage_indices
from torqueshape.experiments.sweep_spec import Design, Factor, Refine, SweepSpec

__all__ = ["PERCENTILES", "WORST", "ecdf_figure", "percentile_table", "read_sweep",
           "sensitivity_figure", "sensitivity_records", "spec_description", "summary_markdown",
           "worst_runs", "write_analysis", "write_table"]

PERCENTILES = (5, 25, 50, 75, 95)
#: The worst runs listed per controller and metric.
WORST = 3


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(k for r in rows for k in r))


def _csv_text(rows: list[dict[str, Any]]) -> str:
    """Every row under every column (absent: empty); nothing for no rows."""
    if not rows:
        return ""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=_columns(rows), restval="", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_table(out: Path, rows: list[dict[str, Any]]) -> None:
    """``runs.parquet`` and ``runs.csv``, every row with every column (absent: null)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = _columns(rows)
    table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows])
    atomic_write(out / "runs.parquet", lambda tmp: pq.write_table(table, tmp))
    atomic_write_text(out / "runs.csv", _csv_text(rows))


def spec_description(spec: SweepSpec, stages: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """What ``sweep.json`` holds: the design, the factors, the stages and their factors."""
    d = spec.design
    return {"name": spec.name, "evaluate": spec.evaluate, "seed": spec.seed,
            "controllers": list(spec.controllers),
            "scenarios": [s.name for s in spec.scenarios], "source": spec.source,
            "digest": spec.digest, "sensors": spec.sensors,
            "design": {"method": d.method, "samples": d.samples,
                       "morris_levels": d.morris_levels,
                       "refine": None if d.refine is None else {
                           "method": d.refine.method, "samples": d.refine.samples,
                           "keep": d.refine.keep, "metrics": list(d.refine.metrics)}},
            "factors": [{"name": f.name, "low": f.low, "high": f.high, "relative": f.relative,
                         "levels": list(f.levels)} for f in spec.factors],
            "stages": stages}


def read_sweep(folder: Path) -> tuple[SweepSpec, dict[str, Any], list[dict[str, Any]]]:
    """A finished sweep's spec (as far as the analysis needs it), its description and rows."""
    import pyarrow.parquet as pq

    info = json.loads((folder / "sweep.json").read_text())
    d = info["design"]
    refine = None if d["refine"] is None else Refine(
        d["refine"]["method"], d["refine"]["samples"], d["refine"]["keep"],
        tuple(d["refine"]["metrics"]))
    factors = tuple(Factor(f["name"], f["low"] if f["low"] is not None else math.nan,
                           f["high"] if f["high"] is not None else math.nan, f["relative"],
                           tuple(f["levels"])) for f in info["factors"])
    spec = SweepSpec(info["name"], (), tuple(info["controllers"]), factors,
                     Design(d["method"], d["samples"], d["morris_levels"], refine),
                     info["seed"], info["evaluate"], source=info.get("source", ""),
                     digest=info.get("digest", ""), sensors=info.get("sensors", "production"))
    rows = pq.read_table(folder / "runs.parquet").to_pylist()
    return spec, info, rows


def sensitivity_records(spec: SweepSpec, rows: list[dict[str, Any]],
                        stages: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The indices of every stage whose design is Morris or Saltelli."""
    by_name = {f.name: f for f in spec.factors}
    out = []
    for stage, info in stages.items():
        factors = tuple(by_name[n] for n in info["factors"])
        samples = spec.design.samples if stage == "main" else spec.design.refine.samples
        own = [r for r in rows if r["stage"] == stage]
        out += stage_indices(spec, own, info["method"], factors, samples, stage)
    return out


def percentile_table(rows: list[dict[str, Any]], metrics: tuple[str, ...]) -> list[str]:
    head = ["controller", "metric", "runs", *(f"p{p}" for p in PERCENTILES), "max"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in dict.fromkeys(r["controller"] for r in rows):
        for m in metrics:
            v = _values(rows, c, m)
            if not v.size:
                continue
            q = np.percentile(v, PERCENTILES)
            lines.append(f"| {c} | {m} | {v.size} | " + " | ".join(f"{x:.4g}" for x in q)
                         + f" | {v.max():.4g} |")
    return lines


def _values(rows, controller: str, metric: str) -> np.ndarray:
    v = [r.get(metric) for r in rows if r["controller"] == controller and not r.get("failed")]
    return np.array([x for x in v if x is not None and math.isfinite(x)], dtype=float)


def ecdf_figure(rows: list[dict[str, Any]], metrics: tuple[str, ...]):
    """One panel per metric, one empirical CDF per controller."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.6), squeeze=False)
    for ax, m in zip(axes[0], metrics, strict=True):
        for c in dict.fromkeys(r["controller"] for r in rows):
            v = np.sort(_values(rows, c, m))
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=c)
        ax.set_xlabel(m)
        ax.set_ylabel("share of runs ≤ x")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def sensitivity_figure(records: list[dict[str, Any]]):
    """Bars per factor: S1 and ST (Sobol) or μ* normalized by the largest (Morris), one panel
    per stage, controller and metric (the first discrete combination and scenario)."""
    import matplotlib.pyplot as plt

    keys = list(dict.fromkeys((r["stage"], r["controller"], r["metric"]) for r in records
                              if r["combination"] == 0))
    scen = records[0]["scenario"] if records else ""
    cols = min(4, max(1, len(keys)))
    nrows = max(1, math.ceil(len(keys) / cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.4 * nrows), squeeze=False)
    for ax, (stage, ctrl, metric) in zip(axes.flat, keys, strict=False):
        recs = [r for r in records if (r["stage"], r["controller"], r["metric"]) ==
                (stage, ctrl, metric) and r["combination"] == 0 and r["scenario"] == scen]
        names = [r["factor"].split(".", 1)[-1] for r in recs]
        y = np.arange(len(recs))
        if recs and recs[0]["method"] == "saltelli":
            ax.barh(y - 0.2, [r["S1"] for r in recs], 0.4, label="S1")
            ax.barh(y + 0.2, [r["ST"] for r in recs], 0.4, label="ST")
            ax.legend(fontsize=7)
        else:
            top = max([r["mu_star"] for r in recs if math.isfinite(r["mu_star"])] or [1.0])
            ax.barh(y, [r["mu_star"] / top if top else 0.0 for r in recs], 0.6)
            ax.set_xlabel("μ* / max μ*")
        ax.set_yticks(y, names, fontsize=6)
        ax.set_title(f"{stage} · {ctrl} · {metric}", fontsize=8)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    fig.tight_layout()
    return fig


def worst_runs(rows: list[dict[str, Any]], metrics: tuple[str, ...],
               n: int = WORST) -> list[tuple[str, dict[str, Any]]]:
    """(metric, row) of the ``n`` largest values per controller and metric."""
    out = []
    for c in dict.fromkeys(r["controller"] for r in rows):
        for m in metrics:
            own = [r for r in rows if r["controller"] == c and not r.get("failed")
                   and r.get(m) is not None and math.isfinite(r[m])]
            out += [(m, r) for r in sorted(own, key=lambda r: (-r[m], r["run_id"]))[:n]]
    return out


def _indices_lines(records: list[dict[str, Any]]) -> list[str]:
    if not records:
        return ["No Morris or Saltelli stage: no sensitivity indices.", ""]
    lines = []
    for stage in dict.fromkeys(r["stage"] for r in records):
        own = [r for r in records if r["stage"] == stage]
        sobol = own[0]["method"] == "saltelli"
        cols = (["S1", "S1 95%", "ST", "ST 95%"] if sobol else ["μ*", "σ", "μ* 95%"])
        keys = (("S1", "S1_conf", "ST", "ST_conf") if sobol
                else ("mu_star", "sigma", "mu_star_conf"))
        head = ["scenario", "controller", "combination", "metric", "factor", *cols]
        lines += [f"### Stage `{stage}` ({own[0]['method']})", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        rank = "ST" if sobol else "mu_star"
        for r in sorted(own, key=lambda r: (r["scenario"], r["controller"], r["combination"],
                                            r["metric"], -_finite(r[rank]))):
            lines.append(f"| {r['scenario']} | {r['controller']} | {r['combination']} | "
                         f"{r['metric']} | `{r['factor']}` | "
                         + " | ".join(f"{r[k]:.3g}" for k in keys) + " |")
        lines.append("")
    return lines


def _findings_lines(records: list[dict[str, Any]], rows: list[dict[str, Any]],
                    top: int = 3) -> list[str]:
    """In words, per controller and metric of the last stage with indices (the first
    scenario and level combination): what the metric spans, and the ``top`` factors that
    drive it, with their indices."""
    if not records:
        return []
    stage = list(dict.fromkeys(r["stage"] for r in records))[-1]
    own = [r for r in records if r["stage"] == stage and r["combination"] == 0
           and r["scenario"] == records[0]["scenario"]]
    sobol = own[0]["method"] == "saltelli"
    lines = [f"What drives each metric (stage `{stage}`, "
             + ("total Sobol index ST, first order S1: the share of the metric's variance "
                "the factor explains with its interactions, and alone):" if sobol else
                "Morris μ*: the mean absolute change of the metric over a factor's range):"),
             ""]
    for ctrl in dict.fromkeys(r["controller"] for r in own):
        for metric in dict.fromkeys(r["metric"] for r in own if r["controller"] == ctrl):
            recs = [r for r in own if r["controller"] == ctrl and r["metric"] == metric]
            recs.sort(key=lambda r: -_finite(r["ST"] if sobol else r["mu_star"]))
            v = _values([r for r in rows if r["stage"] == stage], ctrl, metric)
            span = (f" (p5–p95 {np.percentile(v, 5):.3g}–{np.percentile(v, 95):.3g})"
                    if v.size else "")
            drivers = ", ".join(
                f"`{r['factor']}` " + (f"(ST {r['ST']:.2f}, S1 {r['S1']:.2f})" if sobol
                                       else f"(μ* {r['mu_star']:.3g})") for r in recs[:top])
            lines.append(f"- `{ctrl}`, {metric}{span}: {drivers}")
    return [*lines, ""]


def _short(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _finite(v: float) -> float:
    return v if math.isfinite(v) else -math.inf


def summary_markdown(info: dict[str, Any], rows: list[dict[str, Any]],
                     records: list[dict[str, Any]], worst: list[tuple[str, dict, str]],
                     header: str) -> str:
    metrics = tuple(m for m in (("y",) if info["evaluate"] == "ishigami" else (
        "clunk_rad_s", "shuffle_dev_p2p_m_s2", "jerk_peak_lp_m_s3", "response_loss_s",
        "overdelivery_nm")) if any(m in r for r in rows))
    failed = [r for r in rows if r.get("failed")]
    stalled = [r for r in rows if (r.get("stalled") or 0) > 0]
    d = info["design"]
    lines = [f"# Sweep `{info['name']}`", "", header, "",
             f"- design: {d['method']}, samples {d['samples']}, seed {info['seed']}; "
             f"stages: " + ", ".join(f"{k} ({v['method']}, {len(v['factors'])} factors)"
                                     for k, v in info["stages"].items()),
             f"- runs: {len(rows)}; failed: {len(failed)}; stalled: {len(stalled)}",
             "", "## Distributions", "", *percentile_table(rows, metrics), "",
             "`ecdf.png` draws them.", "", "## Sensitivity", "",
             *_findings_lines(records, rows), *_indices_lines(records)]
    if failed:
        lines += ["## Failed runs", "", "| run | error |", "|---|---|",
                  *(f"| `{r['run_id']}` | {str(r.get('error', '')).replace('|', '/')} |"
                    for r in failed[:50]), ""]
    names = [f["name"] for f in info["factors"]] + sorted(
        {k for r in rows for k in r if k.startswith("draw.")})
    lines += ["## Worst runs", "", "| controller | metric | value | run | factors | re-run |",
              "|---|---|---|---|---|---|"]
    for metric, r, cmd in worst:
        values = ", ".join(f"{n.rsplit('.', 1)[-1]} {_short(r.get(n))}" for n in names
                           if r.get(n) is not None)
        lines.append(f"| {r['controller']} | {metric} | {r[metric]:.4g} | `{r['run_id']}` | "
                     f"{values} | {cmd} |")
    return "\n".join(lines) + "\n"


def write_analysis(out: Path, spec: SweepSpec, info: dict[str, Any],
                   rows: list[dict[str, Any]], header: str,
                   scenarios: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Every analysis output into ``out`` (module docstring); ``scenarios`` maps a worst
    run's id to its scenario, written to ``worst/`` (none: the files are not written)."""
    import tomli_w

    from torqueshape.experiments.plots import save_figure
    from torqueshape.experiments.scenario import scenario_to_dict

    records = sensitivity_records(spec, rows, info["stages"])
    metrics = analysis_metrics(spec)
    worst = []
    for metric, r in worst_runs(rows, metrics):
        cmd = ""
        s = (scenarios or {}).get(r["run_id"])
        if s is not None and spec.evaluate != "ishigami":
            name = f"{safe_name(r['run_id'].replace(':', '_'))}.toml"
            atomic_write_text(out / "worst" / name, tomli_w.dumps(scenario_to_dict(s)))
            cmd = f"`torqueshape compare worst/{name} --controllers {r['controller']} --out DIR`"
        worst.append((metric, r, cmd))
    atomic_write_text(out / "summary.md", summary_markdown(info, rows, records, worst, header))
    atomic_write_text(out / "sensitivity.csv", _csv_text(records))
    atomic_write_text(out / "sensitivity.json", json.dumps(records, indent=1,
                                                           allow_nan=True) + "\n")
    present = tuple(m for m in metrics if any(m in r for r in rows))
    if present:
        save_figure(ecdf_figure(rows, present), out / "ecdf.png")
    if records:
        save_figure(sensitivity_figure(records), out / "sensitivity.png")
    return records

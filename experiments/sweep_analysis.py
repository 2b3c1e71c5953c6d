"""Global sensitivity of a sweep's metrics to its factors, through SALib.

For every group of runs that shares a scenario, a controller and a combination of discrete
levels, and every metric:

- a ``morris`` stage gives each factor's μ* (the mean absolute elementary effect on the unit
  range, so factors of different units compare), σ (their spread: interaction or
  nonlinearity) and μ*'s 95% bootstrap interval;
- a ``saltelli`` stage gives the Sobol first-order index S1 (the share of the metric's variance
  the factor explains alone) and the total index ST (alone and with every other factor), with
  their 95% bootstrap intervals.

A failed run leaves a hole no estimator fills: Morris drops the trajectories with one, Sobol
gives NaN for that group and counts the failed runs. :func:`screened_factors` ranks a Morris
screen's factors by their μ* normalized by the largest in each group, taken at its largest over
the groups and the refine stage's metrics.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from torqueshape.experiments.sweep_design import salib_problem, unit_sample
from torqueshape.experiments.sweep_spec import Factor, Refine, SweepSpec

__all__ = ["SENSITIVITY_METRICS", "analysis_metrics", "screened_factors", "stage_indices"]

#: The metrics analysed for a closed-loop sweep (``y`` for the Ishigami check).
SENSITIVITY_METRICS = ("clunk_rad_s", "shuffle_dev_p2p_m_s2", "jerk_peak_lp_m_s3",
                       "response_loss_s")


def analysis_metrics(spec: SweepSpec) -> tuple[str, ...]:
    return ("y",) if spec.evaluate == "ishigami" else SENSITIVITY_METRICS


def _groups(spec: SweepSpec, rows: list[dict[str, Any]], n_points: int):
    """(scenario, controller, combination) → rows ordered by point within the combination."""
    out: dict[tuple[str, str, int], list[dict[str, Any]]] = {}
    for r in sorted(rows, key=lambda r: r["point"]):
        out.setdefault((r["scenario"], r["controller"], r["point"] // n_points), []).append(r)
    return out


def _y(rows: list[dict[str, Any]], metric: str) -> np.ndarray:
    return np.array([np.nan if r.get("failed") or r.get(metric) is None else float(r[metric])
                     for r in rows])


def _morris(problem, X, Y, k: int, levels: int, seed: int) -> dict[str, np.ndarray] | None:
    from SALib.analyze import morris

    per = k + 1
    ok = ~np.isnan(Y.reshape(-1, per)).any(axis=1)
    if ok.sum() < 2:
        return None
    keep = np.repeat(ok, per)
    return morris.analyze(problem, X[keep], Y[keep], num_levels=levels, seed=seed,
                          print_to_console=False)


def _sobol(problem, Y, seed: int) -> dict[str, np.ndarray] | None:
    from SALib.analyze import sobol

    if np.isnan(Y).any() or np.ptp(Y) == 0:
        return None
    return sobol.analyze(problem, Y, calc_second_order=False, seed=seed,
                         print_to_console=False)


def stage_indices(spec: SweepSpec, rows: list[dict[str, Any]], method: str,
                  factors: tuple[Factor, ...], samples: int, stage: str,
                  metrics: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """One record per group, metric and factor: μ*/σ (morris) or S1/ST (saltelli); empty for
    the other designs."""
    if method not in ("morris", "saltelli") or not factors:
        return []
    seed = spec.seed + (0 if stage == "main" else 1)
    X = unit_sample(method, factors, samples, seed, spec.design.morris_levels)
    problem = salib_problem(factors)
    out = []
    for (scenario, controller, combo), group in _groups(spec, rows, len(X)).items():
        if len(group) != len(X):
            continue
        for metric in metrics or analysis_metrics(spec):
            Y = _y(group, metric)
            res = (_morris(problem, X, Y, len(factors), spec.design.morris_levels, seed)
                   if method == "morris" else _sobol(problem, Y, seed))
            failed = int(np.isnan(Y).sum())
            for i, f in enumerate(factors):
                rec = {"stage": stage, "method": method, "scenario": scenario,
                       "controller": controller, "combination": combo, "metric": metric,
                       "factor": f.name, "failed_runs": failed}
                keys = (("mu_star", "sigma", "mu_star_conf") if method == "morris"
                        else ("S1", "S1_conf", "ST", "ST_conf"))
                rec |= {k: float(res[k][i]) if res is not None else float("nan") for k in keys}
                out.append(rec)
    return out


def screened_factors(spec: SweepSpec, rows: list[dict[str, Any]],
                     refine: Refine) -> tuple[Factor, ...]:
    """The ``refine.keep`` factors of the Morris screen ``rows`` with the largest normalized
    μ* (module docstring), in the spec's order."""
    factors = spec.continuous
    recs = stage_indices(spec, rows, "morris", factors, spec.design.samples, "main",
                         refine.metrics)
    score = dict.fromkeys((f.name for f in factors), 0.0)
    by_group: dict[tuple, list[dict]] = {}
    for r in recs:
        by_group.setdefault((r["scenario"], r["controller"], r["combination"], r["metric"]),
                            []).append(r)
    for group in by_group.values():
        top = max((r["mu_star"] for r in group if np.isfinite(r["mu_star"])), default=0.0)
        if top > 0:
            for r in group:
                if np.isfinite(r["mu_star"]):
                    score[r["factor"]] = max(score[r["factor"]], r["mu_star"] / top)
    order = sorted(range(len(factors)), key=lambda i: (-score[factors[i].name], i))
    chosen = sorted(order[:min(refine.keep, len(factors))])
    return tuple(factors[i] for i in chosen)

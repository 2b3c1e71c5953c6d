"""A sweep's design: the points of the unit hypercube each method draws, crossed with the
discrete factors' levels, and the runs they make.

Continuous factors are sampled on [0, 1]ᵏ and scaled to each factor's range
(:meth:`~torqueshape.experiments.sweep_spec.Factor.at`):

- ``grid``: ``samples`` evenly spaced levels per factor, every combination (samplesᵏ);
- ``lhs``: a Latin hypercube of ``samples`` points (``scipy.stats.qmc``);
- ``sobol``: the first ``samples`` points of a scrambled Sobol sequence (``scipy.stats.qmc``);
- ``saltelli``: SALib's Sobol-index sample, N·(k + 2) points (first and total order);
- ``morris``: SALib's Morris trajectories, r·(k + 1) points on a ``morris_levels`` grid;
- ``draws``: the Monte Carlo draw generator's trucks
  (:func:`~torqueshape.experiments.draws.draws`), no continuous factors of the spec's own.

Every seeded generator takes the spec's ``seed`` (a refine stage: ``seed + 1``), so the same
spec gives the same points on any machine. Discrete factors are crossed: the continuous design
is repeated for every combination of levels, and point ``i`` of combination ``c`` is point
``c·n + i``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import qmc

from torqueshape.experiments.sweep_spec import Factor, SweepSpec

__all__ = ["Point", "design_points", "planned_runs", "salib_problem", "unit_sample"]


@dataclass(frozen=True)
class Point:
    """One design point: its stage, its index in the stage, its factor values (continuous in
    the spec's units, discrete as given), its level combination and, for ``draws``, the draw
    index."""

    stage: str
    index: int
    values: dict[str, Any]
    combination: int = 0
    draw: int | None = None


def salib_problem(factors: tuple[Factor, ...]) -> dict[str, Any]:
    """SALib's problem on the unit cube (the scaling to each range is ours)."""
    return {"num_vars": len(factors), "names": [f.name for f in factors],
            "bounds": [[0.0, 1.0]] * len(factors)}


def unit_sample(method: str, factors: tuple[Factor, ...], samples: int, seed: int,
                morris_levels: int = 4) -> np.ndarray:
    """The design on [0, 1]ᵏ, one row a point (module docstring)."""
    k = len(factors)
    if k == 0:
        return np.zeros((1, 0))
    if method == "grid":
        axis = np.linspace(0.0, 1.0, samples) if samples > 1 else np.array([0.5])
        return np.array(list(itertools.product(axis, repeat=k)))
    if method == "lhs":
        return qmc.LatinHypercube(d=k, seed=np.random.default_rng(seed)).random(samples)
    if method == "sobol":
        return qmc.Sobol(d=k, scramble=True, seed=np.random.default_rng(seed)).random(samples)
    if method == "saltelli":
        from SALib.sample import sobol as sobol_sample

        return sobol_sample.sample(salib_problem(factors), samples, calc_second_order=False,
                                   seed=seed)
    if method == "morris":
        from SALib.sample import morris as morris_sample

        return morris_sample.sample(salib_problem(factors), samples, num_levels=morris_levels,
                                    seed=seed)
    raise ValueError(f"no unit sample for {method!r}")


def _rows(spec: SweepSpec, method: str, factors: tuple[Factor, ...], samples: int,
          seed: int) -> list[dict[str, Any]]:
    if method == "draws":
        return [{} for _ in range(samples)]
    unit = unit_sample(method, factors, samples, seed, spec.design.morris_levels)
    return [{f.name: float(f.at(u)) for f, u in zip(factors, row, strict=True)} for row in unit]


def design_points(spec: SweepSpec, stage: str = "main", method: str | None = None,
                  samples: int | None = None, factors: tuple[Factor, ...] | None = None,
                  fixed: dict[str, float] | None = None) -> list[Point]:
    """The points of one stage: ``method`` (default the spec's) on the continuous
    ``factors`` (default all), the other continuous factors at ``fixed`` (their nominal),
    crossed with the discrete levels."""
    method = method or spec.design.method
    samples = samples or spec.design.samples
    factors = spec.continuous if factors is None else factors
    seed = spec.seed + (0 if stage == "main" else 1)
    rows = _rows(spec, method, factors, samples, seed)
    combos = list(itertools.product(*(f.levels for f in spec.discrete))) or [()]
    points = []
    for c, combo in enumerate(combos):
        levels = {f.name: v for f, v in zip(spec.discrete, combo, strict=True)}
        for i, row in enumerate(rows):
            values = {**(fixed or {}), **row, **levels}
            points.append(Point(stage, c * len(rows) + i, values, c,
                                draw=i if method == "draws" else None))
    return points


def planned_runs(spec: SweepSpec) -> int:
    """How many runs the first stage makes (points × scenarios × controllers), and the refine
    stage's when there is one."""
    k = len(spec.continuous)
    d = spec.design
    per = {"grid": d.samples ** k, "lhs": d.samples, "sobol": d.samples, "draws": d.samples,
           "saltelli": d.samples * (k + 2), "morris": d.samples * (k + 1)}[d.method]
    if d.refine is not None:
        keep = min(d.refine.keep, k)
        per += {"saltelli": d.refine.samples * (keep + 2)}.get(d.refine.method,
                                                                 d.refine.samples)
    combos = int(np.prod([len(f.levels) for f in spec.discrete])) if spec.discrete else 1
    return per * combos * max(1, len(spec.scenarios)) * len(spec.controllers)

"""The controllers' acceptance targets against `none`, defined once.

:data:`DRIVABILITY_TARGETS` are the targets, on the metrics measured against the ideal truck.
:data:`TARGETS` keep the cuts on the older columns (clunk, ``shuffle_p2p_m_s2``,
``jerk_peak_m_s3``) as regression checks; their response-time allowance is retired (the old
``response_time_s`` could be met on a clunk spike, faster than a lash-free truck).

>>> TARGETS["pid"].unmet({"clunk_rad_s": 1.0, "shuffle_p2p_m_s2": 0.5},
...                      {"clunk_rad_s": 3.0, "shuffle_p2p_m_s2": 1.0},
...                      ("clunk_rad_s", "shuffle_p2p_m_s2"))
['shuffle_p2p_m_s2']
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

__all__ = [
    "ALL_METRICS",
    "DRIVABILITY_SCENARIOS",
    "DRIVABILITY_TARGETS",
    "OUTPUT_FEEDBACK",
    "TARGETS",
    "DrivabilityTargets",
    "OutputFeedbackTargets",
    "Targets",
]

ALL_METRICS = ("clunk_rad_s", "shuffle_p2p_m_s2", "jerk_peak_m_s3")


@dataclass(frozen=True)
class OutputFeedbackTargets:
    """The controllers on production sensors, through their estimator, on their own model.

    - ``kept_share``: of its reference row's (exact signals, the truck's model) reduction of
      clunk and of deviation shuffle against ``none``, the share a controller keeps;
    - the Monte Carlo's: no stalled run, clunk below that draw's ``none`` in ``below_none`` of
      the draws, and a median clunk reduction per controller;
    - the estimator's: the lash angle's RMS error during traversals as a share of the half gap
      (``lash_rms_share``), and the gap width after three traversals (``gap_width_error``).
    """

    kept_share: float = 0.8
    below_none: float = 0.99
    median_clunk_reduction: Mapping[str, float] = field(
        default_factory=lambda: {"mpc": 0.60, "pid": 0.40})
    lash_rms_share: float = 0.10
    gap_width_error: float = 0.10


OUTPUT_FEEDBACK = OutputFeedbackTargets()


@dataclass(frozen=True)
class Targets:
    """One controller's bounds against `none` on the older columns: the fraction of each
    metric it must remove."""

    clunk_cut: float
    shuffle_cut: float
    jerk_cut: float

    def bound(self, metric: str) -> float:
        """The largest allowed ratio to `none`'s value of ``metric``."""
        cut = {"clunk_rad_s": self.clunk_cut, "shuffle_p2p_m_s2": self.shuffle_cut,
               "jerk_peak_m_s3": self.jerk_cut}[metric]
        return 1.0 - cut

    def unmet(self, m: Mapping[str, float], base: Mapping[str, float],
              metrics: tuple[str, ...] = ALL_METRICS) -> list[str]:
        """The metrics among ``metrics`` of a run (``m``) outside their bound against `none`'s
        (``base``), in the order given."""
        return [k for k in metrics if m[k] > self.bound(k) * base[k]]


TARGETS: dict[str, Targets] = {
    "mpc": Targets(clunk_cut=0.8, shuffle_cut=0.7, jerk_cut=0.6),
    "pid": Targets(clunk_cut=0.5, shuffle_cut=0.6, jerk_cut=0.4),
}


@dataclass(frozen=True)
class DrivabilityTargets:
    """One controller's targets against `none` on the metrics measured against the ideal
    truck (``experiments/deviation.py``): the fraction of clunk, deviation shuffle and
    filtered jerk peak it must remove, never stalled, overdelivery within
    :func:`~torqueshape.experiments.deviation.overdelivery_bound_nm`, and its largest
    ``frontier_gap_s`` [s] (``torqueshape limits``, ``compare --frontier``)."""

    clunk_cut: float
    shuffle_dev_cut: float
    jerk_lp_cut: float
    frontier_gap_s: float

    def unmet(self, m: Mapping[str, float], base: Mapping[str, float],
              overdelivery_bound: float) -> list[str]:
        """The targets a run (``m``) misses against `none`'s (``base``), by column name."""
        out = [k for k, cut in (("clunk_rad_s", self.clunk_cut),
                                ("shuffle_dev_p2p_m_s2", self.shuffle_dev_cut),
                                ("jerk_peak_lp_m_s3", self.jerk_lp_cut))
               if m[k] > (1.0 - cut) * base[k]]
        if m["stalled"]:
            out.append("stalled")
        if m["overdelivery_nm"] > overdelivery_bound:
            out.append("overdelivery_nm")
        # NaN (no frontier point within the run's own clunk and shuffle) is not met either
        if "frontier_gap_s" in m and not m["frontier_gap_s"] <= self.frontier_gap_s:
            out.append("frontier_gap_s")
        return out


DRIVABILITY_TARGETS: dict[str, DrivabilityTargets] = {
    "mpc": DrivabilityTargets(clunk_cut=0.8, shuffle_dev_cut=0.7, jerk_lp_cut=0.6,
                              frontier_gap_s=0.020),
    "pid": DrivabilityTargets(clunk_cut=0.5, shuffle_dev_cut=0.6, jerk_lp_cut=0.4,
                              frontier_gap_s=0.050),
}
#: Where the drivability targets are checked (by name): the seed's tip-in traversals, the
#: shipped 3rd- and 8th-gear tip-ins, the seed tip-out and the library's 3rd/8th tip-outs.
DRIVABILITY_SCENARIOS = ("tip-in-traversal-500", "tip-in-traversal-1000", "tip-in-gear3-500",
                         "tip-in-gear8-500", "tip-out-traversal-150", "tip-out-gear3-150",
                         "tip-out-gear8-150")

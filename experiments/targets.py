"""The controllers' acceptance targets against `none`, defined once.

A target is met when, on the same scenario, the controller's clunk, shuffle and jerk peak are
at most (1 − cut) × `none`'s and its response time at most `none`'s plus the allowance. The
tests and ``torqueshape limits`` read them here.

>>> TARGETS["pid"].unmet({"clunk_rad_s": 1.0, "response_time_s": 0.6},
...                      {"clunk_rad_s": 3.0, "response_time_s": 0.4},
...                      ("clunk_rad_s", "response_time_s"))
['response_time_s']
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

__all__ = [
    "ALL_METRICS",
    "DRIVABILITY_SCENARIOS",
    "DRIVABILITY_TARGETS",
    "TARGETS",
    "DrivabilityTargets",
    "Targets",
]

ALL_METRICS = ("clunk_rad_s", "shuffle_p2p_m_s2", "jerk_peak_m_s3", "response_time_s")


@dataclass(frozen=True)
class Targets:
    """One controller's bounds against `none`: the fraction of each metric it must remove,
    and how much later it may respond [s]."""

    clunk_cut: float
    shuffle_cut: float
    jerk_cut: float
    response_allowance_s: float

    def bound(self, metric: str) -> float:
        """The largest allowed ratio to `none`'s value of ``metric``."""
        cut = {"clunk_rad_s": self.clunk_cut, "shuffle_p2p_m_s2": self.shuffle_cut,
               "jerk_peak_m_s3": self.jerk_cut}[metric]
        return 1.0 - cut

    def unmet(self, m: Mapping[str, float], base: Mapping[str, float],
              metrics: tuple[str, ...] = ALL_METRICS) -> list[str]:
        """The metrics among ``metrics`` of a run (``m``) outside their bound against `none`'s
        (``base``), in the order given."""
        out = []
        for k in metrics:
            if k == "response_time_s":
                if m[k] > base[k] + self.response_allowance_s:
                    out.append(k)
            elif m[k] > self.bound(k) * base[k]:
                out.append(k)
        return out


TARGETS: dict[str, Targets] = {
    "mpc": Targets(clunk_cut=0.8, shuffle_cut=0.7, jerk_cut=0.6, response_allowance_s=0.10),
    "pid": Targets(clunk_cut=0.5, shuffle_cut=0.6, jerk_cut=0.4, response_allowance_s=0.15),
}


@dataclass(frozen=True)
class DrivabilityTargets:
    """One controller's targets against `none` on the metrics measured against the ideal
    truck (``experiments/deviation.py``): the fraction of clunk, deviation shuffle and
    filtered jerk peak it must remove, never stalled, overdelivery within
    :func:`~torqueshape.experiments.deviation.overdelivery_bound_nm`, and its largest
    ``frontier_gap_s`` [s] (not measured until the frontier is re-posed on these metrics)."""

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
        return out


DRIVABILITY_TARGETS: dict[str, DrivabilityTargets] = {
    "mpc": DrivabilityTargets(clunk_cut=0.8, shuffle_dev_cut=0.7, jerk_lp_cut=0.6,
                              frontier_gap_s=0.020),
    "pid": DrivabilityTargets(clunk_cut=0.5, shuffle_dev_cut=0.6, jerk_lp_cut=0.4,
                              frontier_gap_s=0.050),
}
#: Where the drivability targets are measured (by name): the seed's tip-in traversals, the
#: shipped 3rd- and 8th-gear tip-ins, the seed tip-out and the library's 3rd/8th tip-outs.
DRIVABILITY_SCENARIOS = ("tip-in-traversal-500", "tip-in-traversal-1000", "tip-in-gear3-500",
                         "tip-in-gear8-500", "tip-out-traversal-150", "tip-out-gear3-150",
                         "tip-out-gear8-150")

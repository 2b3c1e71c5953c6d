"""What physics allows: ``torqueshape limits``.

- :func:`scenario_limits`: a scenario's physical frontier
  (:mod:`torqueshape.experiments.frontier`: the least response loss of any command sequence
  at given clunk and deviation-shuffle bounds, overdelivery within its bound and surge at most
  `none`'s), the controllers' own rows, and each row's ``frontier_gap_s``; rendered by
  :func:`limits_markdown` and :func:`limits_figure`.
- :func:`fastest_traversal`: the minimum-time crossing of both sub-gaps on the MPC's reduced
  model (engine delay and lag, torque range and rate limit, the transmission's impact), landing
  each lash no faster than given. An optimal control problem in CasADi (IPOPT), phase by
  phase: leave the start contact, cross the transmission's sub-gap, cross the final drive's.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from torqueshape.controllers import registry
from torqueshape.controllers.mpc import reduced_state
from torqueshape.core.errors import ParameterError
from torqueshape.core.provenance import provenance
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.compare import metrics_row, reference_acceleration
from torqueshape.experiments.deviation import ideal_reference
from torqueshape.experiments.frontier import (
    Frontier,
    check_frontier_scenario,
    frontier,
    frontier_gap,
)
from torqueshape.experiments.open_loop import initial_point
from torqueshape.experiments.scenario import Scenario
from torqueshape.plant.model import DrivelineModel
from torqueshape.reduced.two_inertia import ENGINE_SPEED, LASH_ANGLE, WHEEL_SPEED, build_reduced

__all__ = [
    "ScenarioLimits",
    "TraversalBound",
    "check_tip_in",
    "fastest_traversal",
    "limits_figure",
    "limits_markdown",
    "scenario_limits",
    "start_acceleration",
]


@dataclass(frozen=True)
class TraversalBound:
    """The fastest tip-in traversal: durations after the delay [s] and the commands [N·m]."""

    scenario: str
    landing_speed_transmission: float  # rad/s at the transmission's output shaft
    landing_speed_final_drive: float  # rad/s at the final drive's output shaft
    delay_s: float
    # leaving the negative flank, the transmission's sub-gap, the final drive's
    phase_s: tuple[float, float, float]
    commands: tuple[tuple[float, ...], ...]  # per phase, one per interval

    @property
    def last_closure_s(self) -> float:
        """From the request change to the final drive's closure [s]."""
        return self.delay_s + sum(self.phase_s)

    def as_dict(self) -> dict:
        return asdict(self) | {"last_closure_s": self.last_closure_s}


def _start(scenario: Scenario):
    """(params, reduced model, z0): z0 the settled state at the request change, reduced."""
    params = scenario.params()
    op = initial_point(scenario, params)
    z0 = reduced_state(DrivelineModel.state_names, op.x, params, scenario.gear)
    red = build_reduced(params, scenario.gear)
    return params, red, z0


def start_acceleration(scenario: Scenario) -> float:
    """The settled vehicle acceleration the scenario starts from [m/s²]."""
    return float(initial_point(scenario, scenario.params()).acceleration)


def check_tip_in(scenario: Scenario):
    """(params, reduced model, z0) of a tip-in that starts settled on the negative flank and
    ends asking for positive torque; anything else fails with a ParameterError."""
    params, red, z0 = _start(scenario)
    final = float(scenario.request()(scenario.duration))
    if not (z0[LASH_ANGLE] < -red.lumped.half_gap and final > 0):
        raise ParameterError("limits.scenario", scenario.name,
                             "a tip-in that starts on the negative flank and ends above 0 N·m")
    return params, red, z0


def _rk4(modes, mode: str, x, u, h, n: int = 4):
    """n RK4 steps of ż = A_m z + B_m u + f_m over h, u held (symbolic or numeric)."""
    A, B, f = (ca.DM(getattr(modes[mode], k)) for k in "ABf")

    def rhs(y):
        return ca.mtimes(A, y) + B * u + f

    hh = h / n
    for _ in range(n):
        k1 = rhs(x)
        k2 = rhs(x + hh / 2 * k1)
        k3 = rhs(x + hh / 2 * k2)
        k4 = rhs(x + hh * k3)
        x = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _traversal_problem(modes, x, L, intervals: int, u_old: float, rate: float, v_tx: float,
                       v_fd: float):
    """The NLP of :func:`fastest_traversal` from the state ``x`` one delay after the change:
    (w, total time, g, lbg, ubg)."""
    a, flank = L.half_gap, L.sub_gap_flank
    ratio = L.inertia_upstream_transmission / L.inertia_upstream_final_drive
    w1, w2, phi = ENGINE_SPEED, WHEEL_SPEED, LASH_ANGLE
    # SX, not Opti's MX: 120 RK4 steps evaluate ~50× faster
    H = ca.SX.sym("h", 3)
    U = [ca.SX.sym(f"u{p}", intervals) for p in range(3)]
    g, lbg, ubg = [], [], []

    def bound(expr, lo, hi):
        g.append(expr)
        lbg.append(lo)
        ubg.append(hi)

    last = u_old
    plan = (("negative", -a), ("gap_transmission", flank), ("gap_final_drive", a))
    for p, (mode, end) in enumerate(plan):
        for k in range(intervals):
            u = U[p][k]
            bound(u - last - rate * H[p], -ca.inf, 0.0)
            bound(u - last + rate * H[p], 0.0, ca.inf)
            x = _rk4(modes, mode, x, u, H[p])
            last = u
            if k < intervals - 1:
                bound(x[phi] - end, -ca.inf, 0.0)  # the phase's flank is not passed early
        bound(x[phi] - end, 0.0, 0.0)
        if mode == "gap_transmission":
            bound(x[w1] - x[w2], -ca.inf, v_tx)
            # the impact on the gear set: Δω⁺ = ratio·Δω (the states are ω₁, ω₂, φ, T)
            x = ca.vertcat(x[w2] + ratio * (x[w1] - x[w2]), x[w2:])
        elif mode == "gap_final_drive":
            bound(x[w1] - x[w2], -ca.inf, v_fd)
    return ca.vertcat(H, *U), intervals * ca.sum1(H), g, lbg, ubg


def _solve_from_starts(problem, L, intervals: int, name: str):
    """IPOPT from three starting guesses: (time, solution) of the best local optimum."""
    w, total, g, lbg, ubg = problem
    solver = ca.nlpsol("fastest_traversal", "ipopt", {"x": w, "f": total, "g": ca.vertcat(*g)},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes",
                                                       "max_iter": 3000}})
    lbw = [1e-4] * 3 + [L.motoring_torque] * (3 * intervals)
    ubw = [0.02] * 3 + [L.max_torque] * (3 * intervals)
    best = None
    for guess in ((150, -10, 100), (300, 0, 200), (470, -10, -10)):
        w0 = [0.002] * 3 + [v for gp in guess for v in [gp] * intervals]
        sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        if not solver.stats()["success"]:  # a start that does not converge; others may
            continue
        t = float(sol["f"])
        if best is None or t < best[0]:
            best = (t, np.array(sol["x"]).ravel())
    if best is None:
        raise RuntimeError(f"no traversal found for {name}: IPOPT failed from every start")
    return best


def fastest_traversal(scenario: Scenario, landing_speed_transmission: float,
                      landing_speed_final_drive: float, intervals: int = 40,
                      torque_rate_limit: float = 5000.0) -> TraversalBound:
    """Minimum time from the request change until the final drive closes, on the reduced model.

    ż = A_m z + B_m u + f_m per mode
    (:meth:`torqueshape.reduced.two_inertia.TwoInertiaModel.sub_gap_modes`),
    u the delivered-torque command after the engine delay d (over [0, d] the old command
    acts). Phase p has ``intervals`` equal steps of free length h_p (RK4, 4 sub-steps); u is
    held per step, T_motor ≤ u ≤ T_full, abs(Δu) ≤ R·h_p (R = ``torque_rate_limit`` [N·m/s], the
    controllers' own). Each phase ends on its flank (φ = −α, φ_f, α); the transmission lands
    with Δω ≤ v_t·i_t, then the impact Δω⁺ = (J_e+t/J_up-to-pinion)·Δω; the final drive with
    Δω ≤ v_fd·i_t·i_fd. Landing speeds are at each lash's output shaft [rad/s], as
    ``clunk_rad_s`` measures them. IPOPT from three starting guesses; the best local optimum
    is returned.
    """
    for name, v in (("landing_speed_transmission", landing_speed_transmission),
                    ("landing_speed_final_drive", landing_speed_final_drive)):
        if not (isinstance(v, (int, float)) and 0 < v <= 50):
            raise ParameterError(f"limits.{name}", v, "a speed in (0, 50] rad/s")
    params, red, z0 = check_tip_in(scenario)
    L = red.lumped
    modes = red.modes | red.sub_gap_modes()
    i_t = abs(params.gear_ratio(scenario.gear))
    v_tx, v_fd = landing_speed_transmission * i_t, landing_speed_final_drive * L.total_ratio
    u_old = max(float(scenario.request()(0.0)), L.motoring_torque)
    delay = params.engine.delay
    x = _rk4(modes, "negative", ca.DM(z0), u_old, delay, 50)
    problem = _traversal_problem(modes, x, L, intervals, u_old, torque_rate_limit, v_tx, v_fd)
    best = _solve_from_starts(problem, L, intervals, scenario.name)
    wopt = best[1]
    h, u_opt = wopt[:3], wopt[3:].reshape(3, intervals)
    return TraversalBound(scenario.name, float(landing_speed_transmission),
                          float(landing_speed_final_drive), float(delay),
                          tuple(float(intervals * v) for v in h),
                          tuple(tuple(float(c) for c in row) for row in u_opt))


# ---- the report: `torqueshape limits` ---------------------------------------------------------

#: The columns the report shows of each frontier point and each controller's row.
_SHOWN = ("clunk_rad_s", "shuffle_dev_p2p_m_s2", "response_loss_s", "overdelivery_nm",
          "surge_m_s2")


@dataclass(frozen=True)
class ScenarioLimits:
    """One scenario's frontier, and each controller's row with its ``frontier_gap_s``."""

    frontier: Frontier
    measured: dict[str, dict[str, float]] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"frontier": self.frontier.as_dict(), "measured": self.measured}


def scenario_limits(scenario: Scenario, controllers: tuple[str, ...] = ("mpc", "pid"),
                    progress=None) -> ScenarioLimits:
    """Run ``controllers`` on ``scenario``, trace its frontier at the default grid and aimed
    at each controller's own clunk and deviation shuffle, and measure each one's gap."""
    progress = progress or (lambda _msg: None)
    check_frontier_scenario(scenario)  # before the controllers run
    ideal = ideal_reference(scenario)
    ref = reference_acceleration(scenario, slipping=ideal.window.final)
    measured = {}
    for name in controllers:
        res = run_closed_loop(scenario, registry.make(name))
        measured[name] = metrics_row(res, ref, ideal=ideal).metrics
        progress(f"{scenario.name}: ran {name}")
    targets = [(m["clunk_rad_s"], m["shuffle_dev_p2p_m_s2"]) for m in measured.values()
               if not m["stalled"]]
    front = frontier(scenario, targets=targets, progress=progress, ideal=ideal)
    rows = {name: {k: float(m[k]) for k in (*_SHOWN, "stalled")}
            | {"frontier_gap_s": frontier_gap(m, front)} for name, m in measured.items()}
    return ScenarioLimits(front, rows)


def _f(v: float, fmt: str = ".3f") -> str:
    return "—" if v is None or not math.isfinite(v) else format(v, fmt)


def limits_markdown(items: list[ScenarioLimits], command: str = "torqueshape limits") -> str:
    lines = ["# What physics allows: the frontier", "", provenance(command), "",
             ("Each frontier point is a command sequence optimized on the reduced model (engine "
              "delay, lag and torque range; no command-rate limit; overdelivery within its "
              "bound, surge at most `none`'s) for the least response loss at the clunk and "
              "deviation-shuffle bounds posed, then replayed on the full plant and measured "
              "like every controller: the figures are the plant's. A local search: the "
              "frontier is an upper estimate of the least loss, and a controller may beat it. "
              "`frontier_gap_s` is a row's response loss minus the least loss of the points "
              "within its own clunk and shuffle (— where none is). Definitions: "
              "`experiments/frontier.py`, `docs/metrics.md`."), ""]
    for item in items:
        fr = item.frontier
        pareto = {id(p) for p in fr.pareto()}
        lines += [f"## {fr.scenario}", "",
                  ("| posed clunk ≤ [rad/s] | posed shuffle ≤ [m/s²] | model loss [s] | "
                   "clunk [rad/s] | shuffle dev [m/s²] | response loss [s] | overdelivery [N·m] "
                   "| surge [m/s²] | Pareto |"),
                  "|---|---|---|---|---|---|---|---|---|"]
        for p in sorted(fr.points, key=lambda p: p.replayed["clunk_rad_s"]):
            r = p.replayed
            posed = ("the request itself | — | —" if p.label == "request" else
                     f"{p.clunk_bound:.2f} | {p.shuffle_bound:.2f} | {_f(p.model_loss_s)}")
            lines.append(f"| {posed} | " + " | ".join(
                             _f(r[k], ".2f" if k != "response_loss_s" else ".3f")
                             for k in _SHOWN) + f" | {'yes' if id(p) in pareto else ''} |")
        lines += ["", ("| controller | clunk [rad/s] | shuffle dev [m/s²] | response loss [s] "
                       "| overdelivery [N·m] | surge [m/s²] | frontier gap [s] |"),
                  "|---|---|---|---|---|---|---|"]
        for name, m in {"none": fr.none | {"frontier_gap_s": frontier_gap(fr.none, fr)},
                        **item.measured}.items():
            lines.append(f"| {name} | " + " | ".join(
                _f(m[k], ".2f" if k != "response_loss_s" else ".3f") for k in _SHOWN)
                + f" | {_f(m['frontier_gap_s'])} |")
        lines.append("")
    return "\n".join(lines)


def limits_figure(items: list[ScenarioLimits]):
    """Per scenario: response loss against clunk of every frontier point (the Pareto set
    joined), and of each controller's row."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(items), figsize=(6.5 * len(items), 4.5), squeeze=False)
    for ax, item in zip(axes[0], items, strict=True):
        _draw_frontier(ax, item.frontier)
        for name, m in {"none": item.frontier.none, **item.measured}.items():
            ax.plot(m["clunk_rad_s"], m["response_loss_s"], "*", ms=10, label=name)
        ax.set_xlabel("clunk [rad/s]")
        ax.set_ylabel("response loss [s]")
        ax.set_title(item.frontier.scenario)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _draw_frontier(ax, fr: Frontier) -> None:
    pts = [(p.replayed["clunk_rad_s"], p.replayed["response_loss_s"]) for p in fr.points
           if not p.replayed["stalled"]]
    if pts:
        ax.plot(*zip(*pts, strict=True), "o", color="0.6", ms=4, label="frontier points")
    par = [(p.replayed["clunk_rad_s"], p.replayed["response_loss_s"]) for p in fr.pareto()]
    if par:
        ax.plot(*zip(*par, strict=True), "k-", lw=1, label="frontier (Pareto, upper estimate)")

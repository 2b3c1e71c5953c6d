"""What physics allows on a tip-in through the gap: floors no controller can beat.

- :func:`fastest_traversal`: the minimum-time crossing of both sub-gaps on the MPC's reduced
  model (engine delay and lag, torque range and rate limit, the transmission's impact), landing
  each lash no faster than given. An optimal control problem in CasADi (IPOPT), phase by
  phase: leave the start contact, cross the transmission's sub-gap, cross the final drive's.
- :func:`shuffle_floor`: the least ``shuffle_p2p_m_s2`` any acceleration that rises towards its
  final value without falling back can have, given when the last lash closes and by when the
  response must reach 90%. A linear program (SciPy HiGHS): the metric is a peak-to-peak of a
  linear filter of the acceleration.

Together they say whether a set of targets (clunk, shuffle, response time) can be met at all on
a scenario: ``torqueshape limits``. The report adds, per controller, the best rise from that
controller's own last closure (:mod:`torqueshape.experiments.rise_limits`): whether its miss is in
the rise
or already in the state at the closure.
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
from torqueshape.experiments.metrics import (
    DEFAULT_CUTOFF_HZ,
    RESPONSE_FRACTION,
    SHUFFLE_WINDOW_S,
    oscillation,
)
from torqueshape.experiments.open_loop import initial_point
from torqueshape.experiments.rise_limits import RiseFloor, rise_floor
from torqueshape.experiments.scenario import Scenario
from torqueshape.experiments.targets import TARGETS
from torqueshape.plant.model import DrivelineModel
from torqueshape.reduced.two_inertia import ENGINE_SPEED, LASH_ANGLE, WHEEL_SPEED, build_reduced

__all__ = [
    "CLUNK_CUTS",
    "RESPONSE_ALLOWANCES_S",
    "RISE_ALLOWANCE_S",
    "TipInLimits",
    "TraversalBound",
    "check_tip_in",
    "fastest_traversal",
    "floor_curve",
    "limits_figure",
    "limits_markdown",
    "shuffle_floor",
    "start_acceleration",
    "tip_in_limits",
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


def _rise_basis(a_start, a_final, t_closure, t_change, sample_time, cutoff_hz):
    """The shuffle floor's grid and the oscillation filter as an affine map of the free
    samples: (index of the closure, free sample indices, osc of the base, ∂osc/∂a)."""
    # on the grid by index, the closure instant a sample: it carries a_start and opens the
    # window, as the trace's first sample after a closure does (float comparisons of times
    # would drop it from the window now and then, and the floor with it)
    start = round((t_closure - t_change + 2.0) / sample_time)
    t = t_closure + sample_time * (np.arange(start + round(3.0 / sample_time) + 1) - start)
    idx = np.arange(t.size)
    free = np.flatnonzero((idx > start) & (idx <= start + round(2.0 / sample_time)))
    base = np.where(idx <= start, a_start, a_final)
    osc0 = oscillation(t, base, cutoff_hz)
    n = free.size
    M = np.empty((t.size, n))
    for j, i in enumerate(free):
        e = np.zeros(t.size)
        e[i] = 1.0
        M[:, j] = oscillation(t, base + e, cutoff_hz) - osc0
    return start, free, osc0, M


def _floor_lp(a_start, a_final, t_closure, t_hit, sample_time, start, free, osc0, M):
    """The shuffle floor's LP: (c, A_ub rows, b_ub, bounds) over y = sign·(a − a_final) on the
    free samples, then the window's hi and lo."""
    sign = 1.0 if a_final >= a_start else -1.0
    idx = np.arange(osc0.size)
    n = free.size
    win = np.flatnonzero((idx >= start) & (idx <= start + round(SHUFFLE_WINDOW_S / sample_time)))
    # variables: y = sign·(a − a_final) on the free samples (≤ 0, rising), then hi, lo
    Mw = M[win] * sign  # osc = osc0 + M a_dev, a_dev = sign·y
    rows, rhs = [], []
    for w in range(win.size):
        rows.append(np.concatenate([Mw[w], [-1.0, 0.0]]))
        rhs.append(-osc0[win[w]])
        rows.append(np.concatenate([-Mw[w], [0.0, 1.0]]))
        rhs.append(osc0[win[w]])
    gap = sign * (a_start - a_final)  # ≤ 0
    for j in range(n):  # y_{j-1} ≤ y_j (y_{-1} = gap)
        row = np.zeros(n + 2)
        row[j] = -1.0
        if j:
            row[j - 1] = 1.0
            rhs.append(0.0)
        else:
            rhs.append(-gap)
        rows.append(row)
    k = int(np.ceil((t_hit - t_closure) / sample_time - 1e-9)) - 1  # first free sample ≥ t_hit
    if k < n:
        row = np.zeros(n + 2)
        row[k] = -1.0  # y_k ≥ −(1 − 0.9)·|Δa|
        rows.append(row)
        rhs.append((1 - RESPONSE_FRACTION) * abs(a_final - a_start))
    c = np.zeros(n + 2)
    c[-2], c[-1] = 1.0, -1.0
    bounds = [(gap, 0.0)] * n + [(None, None)] * 2
    return c, rows, rhs, bounds


def shuffle_floor(a_start: float, a_final: float, t_closure: float, response_limit_s: float,
                  t_change: float = 0.0, sample_time: float = 0.005,
                  cutoff_hz: float = DEFAULT_CUTOFF_HZ) -> float:
    """min ptp(osc(a)) over [t_c, t_c + 1 s] [m/s²] over every acceleration a(t) that

    - stays at ``a_start`` until the last closure t_c = ``t_closure`` (the gap carries none),
    - then moves towards ``a_final`` without falling back and without passing it, and has
      settled there 2 s after t_c,
    - has covered 90% of the change by ``t_change + response_limit_s`` (the response time).

    osc is :func:`torqueshape.experiments.metrics.oscillation` on a ``sample_time`` grid, the
    window that of
    ``shuffle_p2p_m_s2``. A floor, not a design: an acceleration that may fall back (a slow
    surge under the 2 Hz cutoff) is not bounded by it.
    """
    from scipy.optimize import linprog

    if not t_closure > t_change:
        raise ParameterError("limits.t_closure", t_closure, f"after t_change = {t_change:g} s")
    t_hit = t_change + response_limit_s
    if not t_hit > t_closure:
        return math.nan  # 90% before the closure: no acceleration does it
    start, free, osc0, M = _rise_basis(a_start, a_final, t_closure, t_change, sample_time,
                                       cutoff_hz)
    c, rows, rhs, bounds = _floor_lp(a_start, a_final, t_closure, t_hit, sample_time, start,
                                     free, osc0, M)
    res = linprog(c, A_ub=np.array(rows), b_ub=np.array(rhs), bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"shuffle floor LP: {res.message}")
    return float(res.fun)


# ---- the report: `torqueshape limits` ---------------------------------------------------------

# the MPC's and the PID's targets (experiments.targets): response bounds and clunk cuts
RESPONSE_ALLOWANCES_S = tuple(t.response_allowance_s for t in TARGETS.values())
CLUNK_CUTS = tuple(t.clunk_cut for t in TARGETS.values())
RISE_ALLOWANCE_S = {name: t.response_allowance_s for name, t in TARGETS.items()}


@dataclass(frozen=True)
class TipInLimits:
    """One tip-in: `none`'s figures, the fastest traversals and the shuffle floors."""

    scenario: str
    none: dict[str, float]  # clunk_rad_s, shuffle_p2p_m_s2, response_time_s, a_start, a_final
    traversals: dict[str, TraversalBound]  # by label: "clunk −80%", …
    floors: dict[str, dict[str, float]]  # traversal label → "none + 100 ms" → m/s²
    measured: dict[str, dict[str, float]]  # controller → last_closure_s, shuffle, response
    # controller → the best rise from its own last closure at its own response bound
    # (torqueshape.experiments.rise_limits); empty when not asked for
    rises: dict[str, RiseFloor] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"scenario": self.scenario, "none": self.none,
                "traversals": {k: v.as_dict() for k, v in self.traversals.items()},
                "floors": self.floors, "measured": self.measured,
                "rises": {k: v.as_dict() for k, v in self.rises.items()}}


def _allowance_label(extra: float) -> str:
    return f"none + {extra * 1e3:.0f} ms"


def tip_in_limits(scenario: Scenario, controllers: tuple[str, ...] = ("mpc", "pid"),
                  progress=None, rises: bool = True) -> TipInLimits:
    """Run `none` (and ``controllers``, for their measured points), then the fastest traversal
    at each clunk bound (every lash at that fraction of `none`'s clunk) and the shuffle floor at
    its last closure for each response allowance. ``rises``: also the best rise from each
    controller's own last closure at its own response bound (:func:`rise_limits.rise_floor`;
    `none` + 150 ms for a controller without one)."""
    progress = progress or (lambda _msg: None)
    t_change, a_final = reference_acceleration(scenario)
    runs = {}
    for name in ("none", *controllers):
        res = run_closed_loop(scenario, registry.make(name))
        closures = res.trace.closures()
        m = metrics_row(res, (t_change, a_final)).metrics
        runs[name] = (res, m, closures[-1].time - t_change if closures else math.nan)
        progress(f"{scenario.name}: ran {name}")
    m = runs["none"][1]
    a_start = start_acceleration(scenario)
    none = {"clunk_rad_s": m["clunk_rad_s"], "shuffle_p2p_m_s2": m["shuffle_p2p_m_s2"],
            "response_time_s": m["response_time_s"], "a_start": a_start, "a_final": a_final}
    traversals, floors = {}, {}
    for cut in CLUNK_CUTS:
        v = (1 - cut) * m["clunk_rad_s"]
        label = f"clunk −{cut:.0%}"
        b = fastest_traversal(scenario, v, v)
        traversals[label] = b
        floors[label] = {
            _allowance_label(extra): shuffle_floor(a_start, a_final, t_change + b.last_closure_s,
                                                   m["response_time_s"] + extra, t_change)
            for extra in RESPONSE_ALLOWANCES_S}
        progress(f"{scenario.name}: fastest traversal at {label}: "
                 f"+{b.last_closure_s * 1e3:.0f} ms")
    measured = {name: {"last_closure_s": closure, "clunk_rad_s": mm["clunk_rad_s"],
                       "shuffle_p2p_m_s2": mm["shuffle_p2p_m_s2"],
                       "response_time_s": mm["response_time_s"]}
                for name, (_, mm, closure) in runs.items() if name != "none"}
    best_rises = {}
    if rises:
        for name in controllers:
            res = runs[name][0]
            if not res.trace.closures():
                continue
            extra = RISE_ALLOWANCE_S.get(name, 0.15)
            best_rises[name] = rise_floor(scenario, res, m["response_time_s"] + extra)
            progress(f"{scenario.name}: best rise from {name}'s closure at "
                     f"{_allowance_label(extra)}: {best_rises[name].floor:.3f} m/s² on the model")
    return TipInLimits(scenario.name, none, traversals, floors, measured, best_rises)


def floor_curve(lim: TipInLimits, extra: float, closures_s: np.ndarray) -> np.ndarray:
    """The shuffle floor [m/s²] against the last closure, counted from the request change [s]
    (the floor depends on times only through their differences)."""
    n = lim.none
    return np.array([shuffle_floor(n["a_start"], n["a_final"], c, n["response_time_s"] + extra)
                     for c in closures_s])


def _vs(value: float, reference: float) -> str:
    return f"{value:.3f} ({100 * (value / reference - 1):+.0f}%)"


def limits_markdown(items: list[TipInLimits], command: str = "torqueshape limits") -> str:
    lines = ["# What physics allows on the tip-ins", "", provenance(command), "",
             ("Fastest traversal: minimum time on the reduced model (delay, lag, torque range "
              "and rate, the transmission's impact) with every lash landing no faster than the "
              "clunk bound. Shuffle floor: the least `shuffle_p2p_m_s2` of any acceleration that "
              "rises without falling back, given that last closure and the response allowance. "
              "Formulas: `experiments/limits.py`."), ""]
    for lim in items:
        n = lim.none
        lines += [f"## {lim.scenario}", "",
                  (f"`none`: clunk {n['clunk_rad_s']:.2f} rad/s, shuffle "
                   f"{n['shuffle_p2p_m_s2']:.2f} m/s², response {n['response_time_s']:.3f} s."),
                  "",
                  "| clunk bound | landing [rad/s] | fastest last closure | "
                  + " | ".join(f"shuffle floor, {_allowance_label(e)}"
                               for e in RESPONSE_ALLOWANCES_S) + " |",
                  "|---|---|---|" + "---|" * len(RESPONSE_ALLOWANCES_S)]
        for label, b in lim.traversals.items():
            cells = []
            for e in RESPONSE_ALLOWANCES_S:
                f = lim.floors[label][_allowance_label(e)]
                cells.append(f"{f:.2f} ({100 * (f / n['shuffle_p2p_m_s2'] - 1):+.0f}%)")
            lines.append(f"| {label} | {b.landing_speed_final_drive:.2f} | "
                         f"+{b.last_closure_s * 1e3:.0f} ms | " + " | ".join(cells) + " |")
        lines += ["", "| controller | last closure | clunk | shuffle | response |",
                  "|---|---|---|---|---|"]
        for name, mm in lim.measured.items():
            lines.append(f"| {name} | +{mm['last_closure_s'] * 1e3:.0f} ms | "
                         f"{mm['clunk_rad_s']:.2f} | {mm['shuffle_p2p_m_s2']:.2f} | "
                         f"{mm['response_time_s']:.3f} s |")
        if lim.rises:
            lines += ["", ("Best rise from each controller's own last closure: the commands "
                           "from the next period on chosen by a linear program on the reduced "
                           "model, then replayed on the full plant with the plant's residual "
                           "fed back (`experiments/rise_limits.py`). What a better rise alone "
                           "could give, at the controller's own response bound."), "",
                      ("| controller | response bound | from | floor on the model | "
                       "on the plant: shuffle | response | model error |"),
                      "|---|---|---|---|---|---|---|"]
            ref = n["shuffle_p2p_m_s2"]
            for name, rf in lim.rises.items():
                rep = rf.replayed
                plant = (f"{_vs(rep['shuffle_p2p_m_s2'], ref)} | {rep['response_time_s']:.3f} s"
                         if rep else "— | —")
                model = _vs(rf.floor, ref) if math.isfinite(rf.floor) else "none meets it"
                lines.append(f"| {name} | {rf.response_limit_s:.3f} s | +{rf.start_s * 1e3:.0f} ms"
                             f" | {model} | {plant} | {rf.model_error:.3f} m/s² |")
        lines.append("")
    return "\n".join(lines)


def limits_figure(items: list[TipInLimits]):
    """Per tip-in: the shuffle floor against the last closure for each response allowance, the
    fastest traversals as vertical lines, the controllers' measured points."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(items), figsize=(6.5 * len(items), 4.5), squeeze=False)
    for ax, lim in zip(axes[0], items, strict=True):
        fastest = min(b.last_closure_s for b in lim.traversals.values())
        c = np.linspace(fastest - 0.06, fastest + 0.16, 12)
        for extra, style in zip(RESPONSE_ALLOWANCES_S, ("-", "--"), strict=True):
            ax.plot(c * 1e3, floor_curve(lim, extra, c), "k" + style,
                    label=f"floor, response ≤ {_allowance_label(extra)}")
        for (label, b), col in zip(lim.traversals.items(), ("C3", "C1"), strict=False):
            ax.axvline(b.last_closure_s * 1e3, color=col, lw=1,
                       label=f"fastest traversal, {label}")
        for name, mm in lim.measured.items():
            (dot,) = ax.plot(mm["last_closure_s"] * 1e3, mm["shuffle_p2p_m_s2"], "o", label=name)
            rf = lim.rises.get(name)
            if rf is not None and rf.replayed is not None:
                ax.plot(mm["last_closure_s"] * 1e3, rf.replayed["shuffle_p2p_m_s2"], "x",
                        color=dot.get_color(), label=f"{name}, best rise from its closure")
        ax.axhline(lim.none["shuffle_p2p_m_s2"], color="0.6", lw=0.8, label="none")
        for cut, style in ((0.7, ":"), (0.6, "-.")):
            ax.axhline((1 - cut) * lim.none["shuffle_p2p_m_s2"], color="0.4", lw=0.8, ls=style,
                       label=f"none −{cut:.0%}")
        ax.set_xlabel("last closure after the request change [ms]")
        ax.set_ylabel("shuffle p-p [m/s²]")
        ax.set_title(lim.scenario)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig

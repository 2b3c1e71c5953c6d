"""What the rise after a run's last closure can still do: the best commands from there on.

:func:`rise_floor` takes a closed-loop run of a tip-in and asks whether *any* command sequence
issued from the first controller period at or after its last lash closure (t_s) could have met a
response bound at less shuffle. The driveline is then in positive contact, so its reduced model
(:mod:`torqueshape.reduced.two_inertia`, the positive mode, ZOH at ``sample_time`` with the engine
delay as
states) is linear and the question is a linear program (SciPy HiGHS)::

    min  max_w osc(a)_w − min_w osc(a)_w       w ∈ [t_c, t_c + 1 s]  (shuffle_p2p_m_s2's window)
    over u_0 … u_{N−1}  (one per controller period T from t_s; the final request held after)
    s.t. T_motor ≤ u_j ≤ T_full,  abs(u_j − u_{j−1}) ≤ R·T   (u_{−1}: the run's last command)
         k·(φ_k − α) ≥ T_min                        (the lash stays closed, with a margin)
         a_k ≤ a_final + o·abs(Δa)                  (no surge past the final value)
         a_h ≥ a_start + 90%·Δa  at one sample h ≤ t_change + response limit

the first two rows of constraints from t_s + delay (before that the delay line decides alone),
the third from t_s + delay + lag. z_{k+1} = A z_k + B u + f starts from the run's own state at
t_s (the full plant's, replayed and reduced by :func:`torqueshape.controllers.mpc.reduced_state`),
the
commands the run had already issued in the delay line; a = (r/n)·ω̇₂; osc is
:func:`torqueshape.experiments.metrics.oscillation` over the run's own acceleration before t_s
followed by
the model's. The minimum is over every h on the controller grid.

The constraints are never tighter than the run itself: T_min is at most the run's own least
twist torque on the model, o at least the run's own overshoot (and 2% of abs(Δa), the model's
steady-state offset), so the run's own commands are a candidate and the floor compares rises
no more surging, no closer to the flank than the run's. Unlike
:func:`torqueshape.experiments.limits.shuffle_floor` the acceleration may fall back: the
landing's ring is already in the state. At T_min = 0 the optimum holds the lumped shaft at the
edge of contact and the full plant's final drive opens again (a rattle, which costs far more
shuffle than the margin does), hence the margin.

The optimum is replayed on the full plant (the run's commands up to t_s, the optimum's after)
and its harness metrics are reported next to the model's floor; :func:`rise_floor` can feed
the plant's residual back and solve again (``corrections``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import NamedTuple

import numpy as np

from torqueshape.controllers.base import Controller
from torqueshape.controllers.mpc import reduced_state
from torqueshape.core.errors import ParameterError
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.compare import metrics_row, reference_acceleration
from torqueshape.experiments.metrics import RESPONSE_FRACTION, SHUFFLE_WINDOW_S, oscillation
from torqueshape.reduced.discretize import discretize
from torqueshape.reduced.two_inertia import LASH_ANGLE, build_reduced

__all__ = [
    "MODEL_CHECK_S",
    "MODEL_OFFSET",
    "CommandReplay",
    "RiseFloor",
    "RiseProblem",
    "RiseSolution",
    "rise_floor",
    "rise_problem",
    "run_commands",
    "solve_rise",
]

MODEL_OFFSET = 0.02  # of |Δa|: the reduced model settles ≈0.3% off the plant's a_final
MODEL_CHECK_S = 0.4  # the model against the plant under the run's commands, from t_s [s]


class CommandReplay(Controller):
    """Sends a fixed command sequence, one per period (the last one held after it), and keeps
    the true state it saw at period ``record_at``."""

    name = "replay"
    uses_oracle = True

    def __init__(self, commands: list[float], record_at: int | None = None) -> None:
        if not commands:
            raise ParameterError("replay.commands", commands, "at least one command")
        self.commands = [float(c) for c in commands]
        self.record_at = record_at
        self.recorded: np.ndarray | None = None

    def step(self, t, measurement, driver_request):
        k = round(t / self.context.sample_time)
        if k == self.record_at:
            self.recorded = measurement.state.copy()
        return self.commands[min(k, len(self.commands) - 1)]


def run_commands(result) -> list[float]:
    """The commands a closed-loop run sent, one per controller period [N·m]: the trace's
    ``torque_request`` at each period's middle (it is held over the period)."""
    tr = result.trace
    period = float(tr.info["period_s"])
    n = round(float(tr.time[-1]) / period)
    return [float(np.interp((k + 0.5) * period, tr.time, tr["torque_request"])) for k in range(n)]


@dataclass(frozen=True)
class RiseProblem:
    """The run's rise as an affine function of the commands from t_s (module docstring)."""

    t_change: float
    t_closure: float  # the run's last closure [s]
    t_start: float  # t_s [s]
    a_start: float
    a_final: float
    period: float  # the controller period [s]
    before: tuple[float, ...]  # the run's commands before t_s, one per period [N·m]
    own: np.ndarray  # the run's own commands from t_s, one per period [N·m]
    hold: float  # the final request, held after the free commands [N·m]
    torque_limits: tuple[float, float]  # motoring … full load [N·m]
    time: np.ndarray  # the model's samples from t_s [s]
    acc0: np.ndarray  # a = acc0 + acc_gain @ u on those samples [m/s²]
    acc_gain: np.ndarray
    twist0: np.ndarray  # k·(φ − α) = twist0 + twist_gain @ u [N·m]
    twist_gain: np.ndarray
    osc0: np.ndarray  # osc(a) over the window = osc0 + osc_gain @ u [m/s²]
    osc_gain: np.ndarray
    acting: np.ndarray  # sample indices from t_s + delay
    late: np.ndarray  # ... from t_s + delay + lag
    model_error: float  # max |a_model − a_plant| over MODEL_CHECK_S under the run's commands
    series_time: np.ndarray  # the run's samples before t_s, then the model's [s]
    series: np.ndarray  # the acceleration osc is taken of: the run's, then acc0 [m/s²]
    window: np.ndarray  # indices of the shuffle window in series

    @property
    def last_command(self) -> float:
        """The run's command in the period before t_s [N·m]."""
        return self.before[-1]

    def acceleration(self, u: np.ndarray) -> np.ndarray:
        return self.acc0 + self.acc_gain @ u

    def shuffle(self, u: np.ndarray) -> float:
        return float(np.ptp(self.osc0 + self.osc_gain @ u))

    def corrected(self, offset: np.ndarray) -> RiseProblem:
        """The same problem with ``offset`` [m/s²] added to the model's acceleration from t_s
        (the plant's residual under a replayed rise): osc is linear, so osc0 moves by
        osc(series + offset) − osc(series)."""
        pad = np.concatenate([np.zeros(self.series.size - offset.size), offset])
        d = (oscillation(self.series_time, self.series + pad)
             - oscillation(self.series_time, self.series))[self.window]
        return replace(self, acc0=self.acc0 + offset, osc0=self.osc0 + d)


def rise_problem(scenario, result, sample_time: float = 0.005,
                 horizon_s: float = 1.5) -> RiseProblem:
    """Build the affine maps of the module docstring for ``result`` (a
    :class:`torqueshape.experiments.closed_loop.ClosedLoopResult` of ``scenario``)."""
    closures = result.trace.closures()
    if not closures:
        raise ParameterError("limits.result", result.controller, "a run with a lash closure")
    t_change, a_final = reference_acceleration(scenario)
    t_c = closures[-1].time
    period = float(result.trace.info["period_s"])
    sub = round(period / sample_time)
    cmds = run_commands(result)
    ks = math.ceil(t_c / period - 1e-9)
    t_s = ks * period
    red = build_reduced(scenario.params(), scenario.gear)
    L = red.lumped
    d = discretize(red, sample_time)
    z = _replayed_state(scenario, cmds, ks, sub, len(d.state_names), d.delay_steps)
    hold = float(scenario.request()(scenario.duration))
    n = round(horizon_s / period)
    steps = n * sub + round(1.5 / sample_time)
    Z0, S = _propagate(d.modes["positive"], z, hold, n, sub, steps)
    cont = red.modes["positive"]
    scale = L.rolling_radius / L.total_ratio
    acc0 = Z0[:, :4] @ (scale * cont.A[1]) + scale * cont.f[1]
    acc_gain = np.einsum("i,kij->kj", scale * cont.A[1], S[:, :4, :])
    t_model = t_s + sample_time * np.arange(steps + 1)
    tr = result.trace
    tt, base, win, osc_base, osc_gain = _oscillation_maps(tr, t_s, t_c, t_model, acc0, acc_gain,
                                                          sample_time)
    own = np.array((cmds[ks:] + [hold] * n)[:n])
    check = t_model <= t_s + MODEL_CHECK_S
    error = float(np.max(np.abs((acc0 + acc_gain @ own)[check]
                                - np.interp(t_model[check], tr.time, tr["vehicle_acceleration"]))))
    on_grid = np.arange(0, steps + 1, sub)
    return RiseProblem(
        t_change=t_change, t_closure=t_c, t_start=t_s,
        # as response_time_s takes it: the run's own acceleration at the request change
        a_start=float(np.interp(t_change, tr.time, tr["vehicle_acceleration"])),
        a_final=a_final, period=period, before=tuple(cmds[:ks]), own=own, hold=hold,
        torque_limits=(L.motoring_torque, L.max_torque), time=t_model, acc0=acc0,
        acc_gain=acc_gain, twist0=L.stiffness * (Z0[:, LASH_ANGLE] - L.half_gap),
        twist_gain=L.stiffness * S[:, LASH_ANGLE, :], osc0=osc_base[win], osc_gain=osc_gain,
        acting=on_grid[t_model[on_grid] >= t_s + L.delay - 1e-9],
        late=on_grid[t_model[on_grid] >= t_s + L.delay + L.time_constant - 1e-9],
        model_error=error, series_time=tt, series=base, window=win)


def _replayed_state(scenario, cmds: list[float], ks: int, sub: int, nz: int,
                    delay_steps: int) -> np.ndarray:
    """The reduced state at period ``ks`` of the run's own commands replayed on the full
    plant, with the delay line holding the commands already issued."""
    replay = CommandReplay(cmds, record_at=ks)
    run_closed_loop(scenario, replay)
    z = np.zeros(nz)
    z[:4] = reduced_state(replay.context.state_names, replay.recorded, scenario.params(),
                          scenario.gear)
    for j in range(delay_steps):  # demand_delayed_{j+1}: the command (j + 1) samples ago
        z[4 + j] = cmds[ks - 1 - j // sub]
    return z


def _propagate(pos, z: np.ndarray, hold: float, n: int, sub: int, steps: int):
    """Z0 (free response, the commands after the horizon at ``hold``) and S (∂z/∂u_j) of the
    positive mode over ``steps`` samples, command j held over samples j·sub … (j + 1)·sub."""
    Z0, S = np.empty((steps + 1, z.size)), np.zeros((steps + 1, z.size, n))
    Z0[0], b = z, pos.B.ravel()
    for k in range(steps):
        j = k // sub
        Z0[k + 1] = pos.A @ Z0[k] + pos.f + (b * hold if j >= n else 0.0)
        S[k + 1] = pos.A @ S[k]
        if j < n:
            S[k + 1][:, j] += b
    return Z0, S


def _oscillation_maps(tr, t_s, t_c, t_model, acc0, acc_gain, sample_time):
    """The run's own acceleration before t_s followed by the model's, and the shuffle filter's
    output over the window as an affine map of the commands: (time, base series, window
    indices, osc of the base, ∂osc/∂u)."""
    t_pre = np.arange(float(tr.time[0]), t_s - 1e-9, sample_time)
    tt = np.concatenate([t_pre, t_model])
    base = np.concatenate([np.interp(t_pre, tr.time, tr["vehicle_acceleration"]), acc0])
    osc_base = oscillation(tt, base)
    win = np.flatnonzero((tt >= t_c - 1e-9) & (tt <= t_c + SHUFFLE_WINDOW_S))
    osc_gain = np.empty((win.size, acc_gain.shape[1]))
    pad = np.zeros(t_pre.size)
    for j in range(acc_gain.shape[1]):
        osc_gain[:, j] = (oscillation(tt, base + np.concatenate([pad, acc_gain[:, j]]))
                          - osc_base)[win]
    return tt, base, win, osc_base, osc_gain


@dataclass(frozen=True)
class RiseFloor:
    """The best rise from a run's last closure (module docstring); times from the request change."""

    controller: str
    start_s: float  # t_s [s]
    response_limit_s: float  # 90% of the change by then [s]
    contact_margin: float  # T_min used [N·m]
    overshoot: float  # o used, of |Δa|
    floor: float  # least shuffle_p2p_m_s2 on the reduced model [m/s²]; NaN: no rise makes it
    commands: tuple[float, ...]  # the optimum's, one per period from t_s [N·m]
    replayed: dict[str, float] | None  # the optimum replayed on the full plant: harness metrics
    model_error: float  # max |a_model − a_plant| over MODEL_CHECK_S under the run's commands [m/s²]

    def as_dict(self) -> dict:
        return asdict(self)


class RiseSolution(NamedTuple):
    floor: float  # m/s²; NaN when nothing meets the response limit
    commands: tuple[float, ...]  # () then
    contact_margin: float  # T_min used [N·m]
    overshoot: float  # o used, of |Δa|
    hit: int | None  # the sample index the 90% line is met at


def solve_rise(problem: RiseProblem, response_limit_s: float, contact_margin: float = 20.0,
               torque_limits: tuple[float, float] | None = None,
               torque_rate_limit: float = 5000.0,
               hits: np.ndarray | None = None) -> RiseSolution:
    """The linear program of the module docstring, the least over the 90% samples ``hits``
    (default: every controller period from t_s + delay up to the response limit).
    ``torque_limits`` default to the problem's (motoring … full load)."""
    from scipy.optimize import linprog

    P = problem
    n = P.own.size
    delta = P.a_final - P.a_start
    sign = 1.0 if delta >= 0 else -1.0
    own_acc = P.acceleration(P.own)
    t_min = min(contact_margin, float(np.min((P.twist0 + P.twist_gain @ P.own)[P.acting])))
    over = max(MODEL_OFFSET, float(np.max(sign * (own_acc[P.late] - P.a_final))) / abs(delta))
    blocks = [np.hstack([P.osc_gain, -np.ones((P.osc0.size, 1)), np.zeros((P.osc0.size, 1))]),
              np.hstack([-P.osc_gain, np.zeros((P.osc0.size, 1)), np.ones((P.osc0.size, 1))])]
    rhs = [-P.osc0, P.osc0]
    D = np.eye(n) - np.eye(n, k=-1)
    first = np.zeros(n)
    first[0] = P.last_command
    step = torque_rate_limit * P.period
    blocks += [np.hstack([D, np.zeros((n, 2))]), np.hstack([-D, np.zeros((n, 2))])]
    rhs += [step + first, step - first]
    blocks.append(np.hstack([-P.twist_gain[P.acting], np.zeros((P.acting.size, 2))]))
    rhs.append(P.twist0[P.acting] - t_min)
    blocks.append(np.hstack([sign * P.acc_gain[P.late], np.zeros((P.late.size, 2))]))
    rhs.append(sign * (P.a_final - P.acc0[P.late]) + over * abs(delta))
    A_ub, b_ub = np.vstack(blocks), np.concatenate(rhs)
    c = np.zeros(n + 2)
    c[-2], c[-1] = 1.0, -1.0
    lo, hi = P.torque_limits if torque_limits is None else torque_limits
    bounds = [(None if math.isinf(lo) else lo, None if math.isinf(hi) else hi)] * n
    bounds += [(None, None)] * 2
    target = P.a_start + RESPONSE_FRACTION * delta
    best = None
    if hits is None:
        hits = P.acting[P.time[P.acting] <= P.t_change + response_limit_s + 1e-9]
    for h in hits:
        row = np.hstack([-sign * P.acc_gain[h], [0.0, 0.0]])[None, :]
        res = linprog(c, A_ub=np.vstack([A_ub, row]),
                      b_ub=np.concatenate([b_ub, [sign * (P.acc0[h] - target)]]),
                      bounds=bounds, method="highs")
        if res.status == 0 and (best is None or res.fun < best[0].fun):
            best = (res, int(h))
    if best is None:
        return RiseSolution(math.nan, (), t_min, over, None)
    res, h = best
    return RiseSolution(float(res.fun), tuple(float(u) for u in res.x[:n]), t_min, over, h)


def rise_floor(scenario, result, response_limit_s: float, *, contact_margin: float = 20.0,
               corrections: int = 3, torque_rate_limit: float = 5000.0) -> RiseFloor:
    """The least shuffle of any rise from ``result``'s last closure that covers 90% of the
    acceleration change by ``response_limit_s`` after the request change, on the reduced
    model (``floor``), and that rise replayed on the full plant (``replayed``).

    ``corrections``: after each replay the plant's acceleration residual (plant − model under
    the replayed rise) is added to the model and the program solved again, as iterative
    learning control would; ``replayed`` is the best replay that meets the response limit (the
    lowest shuffle), else the last one. 0: the model's optimum replayed once.
    """
    if not (isinstance(contact_margin, (int, float)) and not isinstance(contact_margin, bool)
            and 0 <= contact_margin < 1e4):
        raise ParameterError("limits.contact_margin", contact_margin, "a torque in [0, 1e4) N·m")
    if not (isinstance(corrections, int) and not isinstance(corrections, bool)
            and 0 <= corrections <= 20):
        raise ParameterError("limits.corrections", corrections, "an integer in [0, 20]")
    P = rise_problem(scenario, result)
    first = solve_rise(P, response_limit_s, contact_margin, None, torque_rate_limit)
    floor, commands, t_min, over, _ = first
    best, best_commands, u = None, commands, commands
    for i in range(corrections + 1):
        if not u:
            break
        rerun = run_closed_loop(scenario, CommandReplay([*P.before, *u, P.hold]))
        m = metrics_row(rerun, (P.t_change, P.a_final)).metrics
        rep = {k: m[k] for k in ("clunk_rad_s", "shuffle_p2p_m_s2", "jerk_peak_m_s3",
                                 "response_time_s")}
        rep["last_closure_s"] = rerun.trace.closures()[-1].time - P.t_change
        meets = rep["response_time_s"] <= response_limit_s + 1e-9
        if (best is None or (meets and not best[0])
                or (meets == best[0] and rep["shuffle_p2p_m_s2"] < best[1]["shuffle_p2p_m_s2"])):
            best, best_commands = (meets, rep), u
        if i == corrections:
            break
        plant = np.interp(P.time, rerun.trace.time, rerun.trace["vehicle_acceleration"])
        Q = P.corrected(plant - P.acceleration(np.asarray(u)))
        # the corrections refine the optimum where it meets the 90% line
        u = solve_rise(Q, response_limit_s, t_min, None, torque_rate_limit,
                       hits=np.array([first.hit])).commands
    return RiseFloor(result.controller, P.t_start - P.t_change, response_limit_s, t_min, over,
                     floor, tuple(best_commands), None if best is None else best[1],
                     P.model_error)

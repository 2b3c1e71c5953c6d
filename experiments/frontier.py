"""The physical frontier: the least response loss of any command sequence at given clunk and
shuffle bounds.

Posed on the reduced model (:class:`~torqueshape.reduced.two_inertia.TwoInertiaModel` and its
sub-gap modes, the road load linearized at the scenario's speed with its grade and wind), with
the engine's delay τ_d, lag and torque range, and without a command-rate limit. The commands
u_k are held over the harness period T from the request change t_c to the window's end W_e,
the last one held after it; before t_c they are the request. On a sub-step grid of h = 1 ms::

    x_{j+1} = Φ_m x_j + Γ_m u(t_j − τ_d) + g_m,   m = the schedule's mode at sub-step j

with the transmission's impact x ← (ω₂ + J_tx/J_fd·(ω₁ − ω₂), ω₂, φ, T) where φ crosses the
sub-gap flank φ_f upwards, as the MPC's model has it. For a fixed contact schedule — the
sub-steps j₁ < j₂ < j₃ at which the lumped lash angle φ leaves its start flank, crosses φ_f
and reaches the other flank — the state is affine in u, and the problem is a linear program
(SciPy HiGHS), on the metrics' own definitions (:mod:`torqueshape.experiments.deviation`)
sampled every ``metric_step`` over W::

    min  Σ_W e_i Δt / abs(Δa_ideal)                          response_loss_s
    e_i ≥ s·(LP(a_ideal)_i − LP(a)_i),  e_i ≥ 0
    abs(BP(a − a_ideal(· − τ))_i − μ) ≤ S/2 + σ_S            shuffle_dev_p2p_m_s2 ≤ S
    s·(T_i − T_ideal,i) ≤ b + σ_b                            overdelivery ≤ its bound
    s·(LP(a)_i − a_final) ≤ surge_none + σ_g                 surge ≤ `none`'s
    s·Δω at each landing ≤ v·n_lash + σ_v                     clunk ≤ v at each lash's shaft
    φ_j in the schedule's region; s·k(φ_j − s·α) ≥ margin − σ_c from j₃ + settle on
    T_motor ≤ u_k ≤ T_full,   σ ≥ 0 at a penalty ρ per unit

with a = (r/n)·ω̇₂, LP and BP the metrics' zero-phase filters written as matrices on the
sample grid, τ the least-squares shift of the start's LP(a) onto LP(a_ideal) (updated once
after the search), and n_lash the ratio to that lash's output shaft. The slacks σ make every
schedule rank (a point counts only when they are zero). The schedule is found by a pattern
search on (j₁, j₂, j₃) from several starts (the schedules the reduced model takes under a set
of plain ramps of the request). A local search on a restricted model: the frontier it gives is
an **upper estimate** of the least loss — a controller may beat it, and then that is reported,
not hidden.

Every point is replayed on the full plant (:class:`~torqueshape.experiments.replay.
CommandReplay` through the harness) and measured by the same code as every controller's row;
the frontier is the set of replayed points, so each of its points is a command sequence that
achieves its figures on the plant.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from torqueshape.controllers import registry
from torqueshape.controllers.mpc import reduced_state
from torqueshape.core.errors import ParameterError
from torqueshape.experiments.closed_loop import HarnessSettings, run_closed_loop
from torqueshape.experiments.compare import metrics_row, reference_acceleration
from torqueshape.experiments.deviation import (
    IdealReference,
    band_pass,
    ideal_reference,
    least_squares_shift,
    low_pass,
    overdelivery_bound_nm,
)
from torqueshape.experiments.open_loop import initial_point
from torqueshape.experiments.replay import CommandReplay
from torqueshape.experiments.scenario import Scenario
from torqueshape.plant.model import DrivelineModel
from torqueshape.reduced.two_inertia import build_reduced

__all__ = [
    "FRONTIER_GRID",
    "FRONTIER_METRICS",
    "Frontier",
    "FrontierPoint",
    "FrontierProblem",
    "add_frontier_gaps",
    "check_frontier_scenario",
    "frontier",
    "frontier_gap",
    "frontier_loss_at",
    "frontier_point",
    "frontier_problem",
    "points_within",
    "replay_metrics",
    "simulate",
]

#: The replayed metrics a frontier point carries (the columns of a comparison row).
FRONTIER_METRICS = ("clunk_rad_s", "clunk_transmission_rad_s", "clunk_final_drive_rad_s",
                    "shuffle_dev_p2p_m_s2", "response_loss_s", "overdelivery_nm", "surge_m_s2",
                    "stalled")
_SUB_STEP = 0.001  # h [s]
_PENALTY = 1e3  # ρ per unit of slack, against a loss of order 0.1 s
# per slack: shuffle [m/s²], overdelivery [N·m], surge [m/s²], landing [rad/s], contact [N·m]
_WEIGHTS = np.array([1.0, 0.01, 1.0, 0.1, 0.01])
_CONTACT_MARGIN = 10.0  # N·m of twist torque kept in the end contact
_HOLD = 1.0  # N·m of twist torque on the start flank until 10 ms before the leave
_CONTACT_SETTLE = 0.05  # s after the last landing before the margin applies
_TAIL = 1.0  # s simulated past W_e, the last command held, so the zero-phase filters see it
_SEARCH_BUDGET = 40  # LPs per search: the frontier is an upper estimate either way
_CORRECTIONS = 2  # re-solves with the bounds tightened by the plant's excess
# a command per period for 0.8 s from 0.3 s before the ideal's torque changes sign, per 50 ms
# before and after
_FINE_S, _BLOCK_S, _LEAD_S = 0.8, 0.05, 0.3
W1, W2, PHI, TQ = range(4)


@dataclass(frozen=True)
class FrontierProblem:
    """One scenario posed for the frontier: every matrix that does not depend on the schedule.

    ``regions`` lists the modes the lumped lash angle runs through, start to end (one entry when
    the request does not cross the gap); ``ratios`` the ratio from the engine-side Δω to each
    landing lash's output shaft, in landing order."""

    scenario: Scenario
    ideal: IdealReference
    none: dict[str, float]
    sign: float
    regions: tuple[str, ...]
    ratios: tuple[float, ...]
    modes: dict  # mode name → (Φ, Γ, g) at the sub-step
    z0: np.ndarray
    period: float
    metric_step: float
    n_sub: int  # sub-steps simulated
    k_change: int  # first free command
    n_free: int  # free commands
    blocks: np.ndarray  # per free command, the decision variable it takes (coarser later on)
    n_var: int
    u_before: float  # the command before t_c
    u_range: tuple[float, float]
    delay_sub: int  # τ_d in sub-steps
    lumped: object
    accel_gain: float  # r/n
    accel_rows: dict  # mode name → (row, constant) of ω̇₂ = row·x + constant
    overdelivery_bound: float  # N·m
    contact_margin: float  # N·m of twist torque kept in the end contact once settled
    sample: np.ndarray  # sub-step index of each metric sample
    in_window: np.ndarray  # bool per metric sample
    lp: np.ndarray  # LP as a matrix on the metric samples
    bp: np.ndarray
    lp_ideal: np.ndarray
    a_ideal: np.ndarray
    torque_ideal: np.ndarray

    @property
    def crosses(self) -> bool:
        return len(self.regions) > 1


def _filter_matrix(n: int, step: float, f) -> np.ndarray:
    t = np.arange(n) * step
    return np.column_stack([f(t, e) for e in np.eye(n)])


def _discrete(mode, h: float, extra_f: np.ndarray):
    """(Φ, Γ, g) of ẋ = A x + B u + f (+ ``extra_f``) held over h, from one exponential."""
    A, B, f = mode.A, mode.B.reshape(-1, 1), (mode.f + extra_f).reshape(-1, 1)
    n = A.shape[0]
    big = np.zeros((n + 2, n + 2))
    big[:n, :n], big[:n, n:n + 1], big[:n, n + 1:] = A, B, f
    E = expm(big * h)
    return E[:n, :n], E[:n, n], E[:n, n + 1]


def _regions(start: str, end: str) -> tuple[str, ...]:
    if start == end:
        return (start,)
    inner = ("gap_transmission", "gap_final_drive")
    return (start, *(inner if start == "negative" else inner[::-1]), end)


def check_frontier_scenario(scenario: Scenario, ideal: IdealReference | None = None) -> None:
    """A ParameterError unless ``scenario`` has a frontier here: a request that changes once,
    and a lock-up clutch that holds (the reduced model has no slip; with ``ideal``, its run is
    checked too). One contact schedule has one traversal."""
    if scenario.final_change_time() > scenario.request_change_time() + 1e-9:
        raise ParameterError("frontier.scenario", scenario.name,
                             "a request that changes once (a tip-in or a tip-out)")
    capacity = scenario.tcc_capacity()
    top = scenario.params().si.full_load_torque_at(scenario.engine_speed)
    held = min(float(capacity(t)) for t in (0.0, scenario.duration))
    peak = max(abs(float(scenario.request()(t))) for t, _ in scenario.request_points)
    if held < min(peak, top) or (ideal is not None and np.max(np.abs(
            ideal.ideal.engine_speed - ideal.ideal.turbine_speed)) > 1.0):
        raise ParameterError("frontier.scenario", scenario.name,
                             "a lock-up clutch that holds the request (the reduced model has "
                             "no slip)")


def frontier_problem(scenario: Scenario, none: dict[str, float] | None = None,
                     ideal: IdealReference | None = None,
                     metric_step: float = 0.005) -> FrontierProblem:
    """Pose ``scenario`` (module docstring). ``none``: `none`'s replayed metrics (run here when
    not given). :func:`check_frontier_scenario` says which scenarios have a frontier."""
    ideal = ideal or ideal_reference(scenario)
    check_frontier_scenario(scenario, ideal)
    period = HarnessSettings().period  # the replays' period: the harness's default
    params = scenario.params()
    op = initial_point(scenario, params)
    red = build_reduced(params, scenario.gear, scenario.engine_speed)
    L = red.lumped
    w0 = red.wheel_speed_ref
    # the grade and wind the affine modes leave out, as a constant on ω̇₂
    extra = np.zeros(4)
    extra[W2] = -(float(L.road_torque(w0, scenario.grade_percent, scenario.wind_speed))
                  - float(L.road_torque(w0))) / L.inertia_wheel
    all_modes = red.modes | red.sub_gap_modes()
    names = ("negative", "gap_transmission", "gap_final_drive", "positive")
    modes = {m: _discrete(all_modes[m], _SUB_STEP, extra) for m in names}
    accel_rows = {m: (all_modes[m].A[W2].copy(), float(all_modes[m].f[W2] + extra[W2]))
                  for m in names}
    z0 = reduced_state(DrivelineModel.state_names, op.x, params, scenario.gear)
    w = ideal.window
    regions = _regions(scenario.contact, w.flank)
    i_t, n = abs(params.gear_ratio(scenario.gear)), L.total_ratio
    ratios = (i_t, n) if scenario.contact == "negative" else (n, i_t)
    t_c, t_end = w.t_change, w.end
    k_change = math.ceil(t_c / period - 1e-9)
    n_free = max(1, math.ceil((t_end - k_change * period) / period - 1e-9))
    blocks = _blocks(ideal, k_change, n_free, period)
    horizon = min(scenario.duration, t_end + _TAIL)
    n_sub = round(horizon / _SUB_STEP)
    ratio = round(metric_step / _SUB_STEP)
    sample = np.arange(0, n_sub + 1, ratio)
    ts = sample * _SUB_STEP
    in_window = (ts >= w.start - 1e-9) & (ts <= w.end + 1e-9)
    lp = _filter_matrix(sample.size, metric_step, low_pass)
    bp = _filter_matrix(sample.size, metric_step, band_pass)
    it = ideal.ideal
    if none is None:
        none = replay_metrics(scenario, None, ideal)
    e = params.engine
    return FrontierProblem(
        scenario=scenario, ideal=ideal, none=none, sign=w.sign, regions=regions,
        ratios=ratios if len(regions) > 1 else (), modes=modes, z0=z0, period=period,
        metric_step=metric_step, n_sub=n_sub, k_change=k_change, n_free=n_free, blocks=blocks,
        n_var=int(blocks[-1]) + 1,
        u_before=float(np.clip(scenario.request()(0.0), e.motoring_torque, L.max_torque)),
        u_range=(L.motoring_torque, L.max_torque), delay_sub=round(e.delay / _SUB_STEP),
        lumped=L, accel_gain=L.rolling_radius / n, accel_rows=accel_rows,
        contact_margin=_end_margin(red, scenario, regions[-1]),
        overdelivery_bound=overdelivery_bound_nm(float(scenario.request()(scenario.duration))
                                                 - float(scenario.request()(0.0))),
        sample=sample, in_window=in_window, lp=lp, bp=bp,
        lp_ideal=np.interp(ts, it.time, low_pass(it.time, it.acceleration)),
        a_ideal=np.interp(ts, it.time, it.acceleration),
        torque_ideal=np.interp(ts, it.time, it.delivered_torque))


def _blocks(ideal: IdealReference, k_change: int, n_free: int, period: float) -> np.ndarray:
    """Per free command, its decision variable: one per period over _FINE_S from _LEAD_S
    before the ideal's delivered torque changes sign (the traversal; t_c without one), one per
    _BLOCK_S before and after."""
    it, t_c = ideal.ideal, ideal.window.t_change
    after = it.time >= t_c
    tq = it.delivered_torque[after]
    flips = np.flatnonzero(np.sign(tq) != np.sign(tq[0]))
    t0 = max(t_c, float(it.time[after][flips[0]]) - _LEAD_S) if flips.size else t_c
    k = np.arange(n_free)
    f0 = max(0, round((t0 - k_change * period) / period))
    f1 = f0 + round(_FINE_S / period)
    per = round(_BLOCK_S / period)
    ids = np.where(k < f0, k // per, 0)
    n_before = (f0 + per - 1) // per if f0 else 0
    ids = np.where((k >= f0) & (k < f1), n_before + k - f0, ids)
    ids = np.where(k >= f1, n_before + (f1 - f0) + (k - f1) // per, ids)
    return ids


def _end_margin(red, scenario: Scenario, end: str) -> float:
    """min(_CONTACT_MARGIN, half the twist torque the final request holds in the end contact)
    [N·m]: a coasting truck's negative twist can be smaller than the margin."""
    L = red.lumped
    final = float(np.clip(scenario.request()(scenario.duration), L.motoring_torque,
                          L.max_torque))
    try:
        x = red.steady_state(scenario.engine_speed, final, end)
    except ParameterError:
        return 0.0
    sign = 1.0 if end == "positive" else -1.0
    return min(_CONTACT_MARGIN, 0.5 * abs(L.stiffness * (x[PHI] - sign * L.half_gap)))


def _command_index(pb: FrontierProblem) -> np.ndarray:
    """Per sub-step, the variable of the command acting on it, u(t_j − τ_d) (−1 before the
    first free command)."""
    j = np.arange(pb.n_sub)
    k = np.floor((j - pb.delay_sub) * _SUB_STEP / pb.period + 1e-9).astype(int) - pb.k_change
    out = pb.blocks[np.clip(k, 0, pb.n_free - 1)]
    out[k < 0] = -1
    return out


def _mode_sequence(pb: FrontierProblem, breaks: tuple[int, ...]) -> np.ndarray:
    """Per sub-step, the index into ``pb.regions`` of the state's region."""
    j = np.arange(pb.n_sub + 1)
    return np.searchsorted(np.asarray(breaks), j, side="right")


def _impact(pb: FrontierProblem) -> np.ndarray:
    L = pb.lumped
    r = L.inertia_upstream_transmission / L.inertia_upstream_final_drive
    M = np.eye(4)
    M[W1] = [r, 1.0 - r, 0.0, 0.0]
    return M


def _condense(pb: FrontierProblem, breaks: tuple[int, ...]):
    """x_j = X0[j] + Xu[j] @ u for every sub-step j (j = 0 … n_sub), the schedule fixed."""
    seq = _mode_sequence(pb, breaks)
    kidx = _command_index(pb)
    X0 = np.empty((pb.n_sub + 1, 4))
    Xu = np.zeros((pb.n_sub + 1, 4, pb.n_var))
    x, xu = pb.z0.astype(float).copy(), np.zeros((4, pb.n_var))
    up = {i for i in range(1, len(pb.regions)) if pb.regions[i - 1] == "gap_transmission"
          and pb.regions[i] == "gap_final_drive"}
    M = _impact(pb)
    X0[0], Xu[0] = x, xu
    for j in range(pb.n_sub):
        Phi, Gam, g = pb.modes[pb.regions[seq[j]]]
        x = Phi @ x + g
        xu = Phi @ xu
        k = kidx[j]
        if k < 0:
            x = x + Gam * pb.u_before
        else:
            xu[:, k] += Gam
        if seq[j + 1] != seq[j] and seq[j + 1] in up:
            x, xu = M @ x, M @ xu
        X0[j + 1], Xu[j + 1] = x, xu
    return seq, X0, Xu


def simulate(pb: FrontierProblem, u: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    """The reduced hybrid model under the decision variables ``u`` (the mode set by φ
    itself): the states and the schedule it took, the sub-steps where φ entered each next
    region of ``pb.regions`` (fewer than the regions less one when it did not get there)."""
    L = pb.lumped
    a, flank = L.half_gap, L.sub_gap_flank
    kidx = _command_index(pb)
    M = _impact(pb)

    def region(phi: float) -> str:
        if phi < -a:
            return "negative"
        if phi > a:
            return "positive"
        return "gap_transmission" if phi < flank else "gap_final_drive"

    x = pb.z0.astype(float).copy()
    X = np.empty((pb.n_sub + 1, 4))
    X[0] = x
    mode = pb.regions[0]
    pos, breaks = 0, []
    for j in range(pb.n_sub):
        Phi, Gam, g = pb.modes[mode]
        k = kidx[j]
        x = Phi @ x + Gam * (pb.u_before if k < 0 else u[k]) + g
        new = region(x[PHI])
        if new != mode:
            if mode == "gap_transmission" and new == "gap_final_drive":
                x = M @ x
            if pos + 1 < len(pb.regions) and new == pb.regions[pos + 1]:
                pos += 1
                breaks.append(j + 1)
            mode = new
        X[j + 1] = x
    return X, tuple(breaks)


def _acceleration_rows(pb: FrontierProblem, seq, X0, Xu):
    """a and T on the metric samples as (a0, Au, T0, Tu)."""
    s = pb.sample
    a0 = np.empty(s.size)
    Au = np.empty((s.size, pb.n_var))
    for i, j in enumerate(s):
        A = pb.accel_rows[pb.regions[seq[j]]]  # ω̇₂ = row·x + constant (no direct input)
        a0[i] = pb.accel_gain * (A[0] @ X0[j] + A[1])
        Au[i] = pb.accel_gain * (A[0] @ Xu[j])
    return a0, Au, X0[s, TQ], Xu[s, TQ]




def _shift(pb: FrontierProblem, a: np.ndarray) -> int:
    """τ in samples: the least-squares shift of LP(a) onto LP(a_ideal) over W, as the metric
    takes it."""
    return least_squares_shift(pb.lp @ a, pb.lp_ideal, np.flatnonzero(pb.in_window),
                               pb.metric_step)


@dataclass(frozen=True)
class _Solution:
    merit: float
    loss: float
    violation: float
    u: np.ndarray
    breaks: tuple[int, ...]
    shift: int  # τ of this solution's own a, in metric samples
    pressure: tuple[float, ...]  # per break: > 0 it would rather come later, < 0 earlier


class _Rows:
    """The LP's inequality rows, A·v ≤ b, over v = (u, e, μ, σ_S, σ_b, σ_g, σ_v, σ_c)."""

    def __init__(self, nu: int, nw: int) -> None:
        self.nu, self.nw, self.nv = nu, nw, nu + nw + 6
        self.mu = nu + nw
        self.iS, self.ib, self.ig, self.iv, self.ic = (nu + nw + i for i in range(1, 6))
        self.rows: list[np.ndarray] = []
        self.rhs: list[np.ndarray] = []

    @property
    def count(self) -> int:
        return sum(r.shape[0] for r in self.rows)

    def add(self, block_u: np.ndarray, const: np.ndarray, extra: dict | None = None,
            e_diag: float = 0.0, col: np.ndarray | None = None, at: int | None = None) -> None:
        """block_u·u + const + Σ extra + e_diag·e_i (+ ``col``·v[``at``]) ≤ 0, one row per
        line of block_u."""
        R = np.zeros((block_u.shape[0], self.nv))
        R[:, :self.nu] = block_u
        for c, v in (extra or {}).items():
            R[:, c] = v
        if e_diag:
            R[np.arange(self.nw), self.nu + np.arange(self.nw)] = e_diag
        if col is not None:
            R[:, at] = col
        self.rows.append(R)
        self.rhs.append(-const)


def _metric_rows(pb: FrontierProblem, R: _Rows, a0, Au, T0, Tu, win, shuffle: float,
                 shift: int) -> None:
    """Loss, deviation shuffle, overdelivery and surge rows on the window's samples."""
    s = pb.sign
    LPa0, LPu = (pb.lp @ a0)[win], (pb.lp @ Au)[win]
    R.add(-s * LPu, s * (pb.lp_ideal[win] - LPa0), e_diag=-1.0)  # e ≥ s(LP a_i − LP a)
    ideal_shift = pb.a_ideal[np.maximum(np.arange(pb.a_ideal.size) - shift, 0)]
    BPa0, BPu = (pb.bp @ (a0 - ideal_shift))[win], (pb.bp @ Au)[win]
    half = shuffle / 2
    R.add(BPu, BPa0 - half, {R.mu: -1.0, R.iS: -1.0})  # BP − μ ≤ S/2 + σ
    R.add(-BPu, -BPa0 - half, {R.mu: 1.0, R.iS: -1.0})
    R.add(s * Tu[win], s * (T0[win] - pb.torque_ideal[win]) - pb.overdelivery_bound,
          {R.ib: -1.0})
    R.add(s * LPu, s * (LPa0 - pb.ideal.window.final) - pb.none["surge_m_s2"], {R.ig: -1.0})


def _landing_rows(pb: FrontierProblem, R: _Rows, breaks, X0, Xu, clunk: float) -> None:
    """s·Δω just before each landing ≤ v·n_lash + σ_v."""
    for b, ratio in zip(breaks[1:], pb.ratios, strict=True):
        j = b - 1  # the last sub-step before the landing
        dw0 = X0[j, W1] - X0[j, W2]
        dwu = Xu[j, W1] - Xu[j, W2]
        R.add(pb.sign * dwu[None, :], np.array([pb.sign * dw0 - clunk * ratio]), {R.iv: -1.0})


def _region_bounds(pb: FrontierProblem, breaks, seq, Xu, stride: int):
    """The sub-steps whose lash angle is bounded, and (lo, hi) there [rad], with the end
    contact's margin once settled (``late``) and the start flank's hold before the leave."""
    L = pb.lumped
    a, flank = L.half_gap, L.sub_gap_flank
    lo = {"negative": -np.inf, "gap_transmission": -a, "gap_final_drive": flank, "positive": a}
    hi = {"negative": -a, "gap_transmission": flank, "gap_final_drive": a, "positive": np.inf}
    js = np.arange(1, pb.n_sub + 1)
    near = np.zeros(js.size, bool)
    for b in breaks:
        near |= np.abs(js - b) <= 10
    # every sub-step by a break, every 5th elsewhere; none the commands cannot reach yet
    js = js[(near | (js % (5 * stride) == 0)) & np.any(Xu[js, PHI] != 0.0, axis=1)]
    names = [pb.regions[seq[j]] for j in js]
    lo_v = np.array([lo[m] for m in names])
    hi_v = np.array([hi[m] for m in names])
    end = pb.regions[-1]
    margin = pb.contact_margin / L.stiffness
    last = breaks[-1] if breaks else 0
    late = (js >= last + round(_CONTACT_SETTLE / _SUB_STEP)) & np.array(
        [m == end for m in names])
    if end == "positive":
        lo_v = np.where(late, a + margin, lo_v)
    else:
        hi_v = np.where(late, -a - margin, hi_v)
    if breaks:
        # the start flank pressed by _HOLD until just before the leave: φ may not hover at
        # the flank at zero force, where the hybrid model's mode is a rounding error
        early = js < breaks[0] - 10
        hold = _HOLD / L.stiffness
        if pb.regions[0] == "negative":
            hi_v = np.where(early, -a - hold, hi_v)
        else:
            lo_v = np.where(early, a + hold, lo_v)
    return js, lo_v, hi_v, late


def _region_rows(pb: FrontierProblem, R: _Rows, X0, Xu, js, lo_v, hi_v, late):
    """The region rows in N·m of twist torque (k·φ, so every row is of order one); the end
    contact, once settled, held softly (σ_c [N·m]): a schedule whose landing rings the lash
    open again still ranks; by the breaks the regions are the schedule, held hard. Returns
    (first row, which sub-steps have an upper row, which a lower)."""
    k = pb.lumped.stiffness
    P0, Pu = k * X0[js, PHI], k * Xu[js, PHI]
    first = R.count
    fin_hi, fin_lo = np.isfinite(hi_v), np.isfinite(lo_v)
    soft = np.where(late, -1.0, 0.0)
    for fin, rows_u, const in ((fin_hi, Pu, P0 - k * hi_v), (fin_lo, -Pu, k * lo_v - P0)):
        R.add(rows_u[fin], const[fin], col=soft[fin], at=R.ic)
    return first, fin_hi, fin_lo


def _solve_schedule(pb: FrontierProblem, breaks: tuple[int, ...], clunk: float,
                    shuffle: float, shift: int, stride: int = 1) -> _Solution | None:
    """The LP of the module docstring for one schedule; None when its regions are infeasible.
    ``stride`` > 1 keeps every stride-th metric sample and region row (the search's coarse
    LP; the loss is then summed at stride·Δt)."""
    from scipy.optimize import linprog

    seq, X0, Xu = _condense(pb, breaks)
    a0, Au, T0, Tu = _acceleration_rows(pb, seq, X0, Xu)
    nu = pb.n_var
    win = np.flatnonzero(pb.in_window)[::stride]
    R = _Rows(nu, win.size)
    _metric_rows(pb, R, a0, Au, T0, Tu, win, shuffle, shift)
    if pb.crosses:
        _landing_rows(pb, R, breaks, X0, Xu, clunk)
    js, lo_v, hi_v, late = _region_bounds(pb, breaks, seq, Xu, stride)
    first, fin_hi, fin_lo = _region_rows(pb, R, X0, Xu, js, lo_v, hi_v, late)
    A_ub, b_ub = np.vstack(R.rows), np.concatenate(R.rhs)
    scale = np.abs(A_ub).max(axis=1)
    scale[scale == 0] = 1.0
    slacks = [R.iS, R.ib, R.ig, R.iv, R.ic]
    c = np.zeros(R.nv)
    c[nu:nu + R.nw] = pb.metric_step * stride / abs(pb.ideal.window.change)
    c[slacks] = _PENALTY * _WEIGHTS
    bounds = [pb.u_range] * nu + [(0, None)] * R.nw + [(None, None)] + [(0, None)] * 5
    res = linprog(c, A_ub=A_ub / scale[:, None], b_ub=b_ub / scale, bounds=bounds,
                  method="highs")
    if res.status != 0:
        return None
    dual = -res.ineqlin.marginals / scale  # ≥ 0: the merit gained per unit of slack
    j_hi, j_lo = js[fin_hi], js[fin_lo]
    d_hi, d_lo = dual[first:first + j_hi.size], dual[first + j_hi.size:]
    pressure = tuple(_pressure(pb, b, j_hi, d_hi, j_lo, d_lo) for b in breaks)
    x = res.x
    return _Solution(float(res.fun), float(c[nu:nu + R.nw] @ x[nu:nu + R.nw]),
                     float(_WEIGHTS @ x[slacks]), x[:nu].copy(), tuple(breaks),
                     _shift(pb, a0 + Au @ x[:nu]), pressure)


def _pressure(pb: FrontierProblem, b: int, j_hi, d_hi, j_lo, d_lo, reach: int = 10) -> float:
    """Which way the break at sub-step ``b`` wants to move: the duals of the region rows that
    hold φ back before it (it would cross earlier: < 0) against those that hold φ across after
    it (later: > 0), within ``reach`` sub-steps."""
    ascending = pb.sign > 0
    before = (j_hi if ascending else j_lo), (d_hi if ascending else d_lo)
    after = (j_lo if ascending else j_hi), (d_lo if ascending else d_hi)
    early = before[1][(before[0] >= b - reach) & (before[0] < b)].sum()
    late = after[1][(after[0] >= b) & (after[0] <= b + reach)].sum()
    return float(late - early)


def _starts(pb: FrontierProblem) -> list[tuple[int, ...]]:
    """The schedules the reduced model takes under plain ramps of the request from t_c."""
    final = float(np.clip(pb.scenario.request()(pb.scenario.duration), *pb.u_range))
    out = []
    for rate in (2000.0, 400.0, 150.0, 60.0):
        t = (pb.k_change + np.arange(pb.n_free)) * pb.period - pb.ideal.window.t_change
        u = pb.u_before + np.clip(rate * t, 0, abs(final - pb.u_before)) * math.copysign(
            1.0, final - pb.u_before)
        first = np.unique(pb.blocks, return_index=True)[1]
        _, breaks = simulate(pb, u[first])
        if len(breaks) == len(pb.regions) - 1 and breaks not in out:
            out.append(breaks)
    return out


def _valid(pb: FrontierProblem, breaks: tuple[int, ...]) -> bool:
    return all(a < b for a, b in zip((0, *breaks), breaks, strict=False)) and (
        not breaks or breaks[-1] < pb.n_sub - 50)


def _pattern_search(pb: FrontierProblem, start: _Solution, solve: Callable,
                    steps=(16, 8, 4, 2, 1), budget: int = _SEARCH_BUDGET) -> _Solution:
    """Move each break the way its region duals push it (:func:`_pressure`), then every break
    together, by halving steps, keeping a move that lowers the merit; at most ``budget`` LPs.
    ``solve(breaks)`` is the (memoized) LP."""
    best, spent = start, 0
    for step in steps:
        improved = True
        while improved and spent < budget:
            improved = False
            d = [int(np.sign(p)) for p in best.pressure]
            moves = [tuple(b + d[i] * step * (i == c) for i, b in enumerate(best.breaks))
                     for c in range(len(d)) if d[c]]
            if any(d):
                joint = int(np.sign(sum(best.pressure)))
                moves.append(tuple(b + joint * step for b in best.breaks))
            for cand in moves:
                if not _valid(pb, cand) or spent >= budget:
                    continue
                spent += 1
                sol = solve(cand)
                if sol is not None and sol.merit < best.merit - 1e-9:
                    best, improved = sol, True
                    break
    return best


def _search(pb: FrontierProblem, starts: list[tuple[int, ...]], clunk: float, shuffle: float,
            n_best: int = 2, stride: int = 2) -> _Solution | None:
    """The best schedule from the ``n_best`` best starts on the coarse LP, then the full LP at
    it, τ taken from the coarse optimum's own acceleration."""
    memo: dict = {}

    def solve(breaks, shift):
        key = (breaks, shift)
        if key not in memo:
            memo[key] = _solve_schedule(pb, breaks, clunk, shuffle, shift, stride)
        return memo[key]

    first = [sol for sol in (solve(b, 0) for b in starts) if sol is not None]
    # each start again at the shift of its own optimum, then the search at that shift
    first = [solve(sol.breaks, sol.shift) or sol for sol in first]
    first.sort(key=lambda sol: sol.merit)
    found = []
    for sol in first[:n_best]:
        shift = sol.shift
        found.append(sol if not pb.crosses else _pattern_search(
            pb, sol, lambda b, shift=shift: solve(b, shift)))
    if not found:
        return None
    best = min(found, key=lambda sol: sol.merit)
    fine = _solve_schedule(pb, best.breaks, clunk, shuffle, best.shift)
    if fine is not None and fine.shift != best.shift:
        fine = _solve_schedule(pb, best.breaks, clunk, shuffle, fine.shift) or fine
    return fine


@dataclass(frozen=True)
class FrontierPoint:
    """One solve: its bounds, the model's figures and the commands' replayed metrics."""

    clunk_bound: float  # rad/s, as posed on the model
    shuffle_bound: float  # m/s²
    model_loss_s: float
    model_violation: float  # weighted slack left on the model; 0: the bounds were met there
    breaks: tuple[int, ...]  # the schedule's sub-steps (a warm start for the next solve)
    schedule_s: tuple[float, ...]  # when φ entered each next region, after t_c [s]
    commands: tuple[float, ...]  # from t_c, one per period [N·m]
    replayed: dict[str, float]
    label: str = "optimized"  # or "request": the unshaped request itself, `none`'s run

    def as_dict(self) -> dict:
        def num(v: float) -> float | None:  # JSON has no inf or NaN
            return v if math.isfinite(v) else None

        return {"label": self.label, "clunk_bound": num(self.clunk_bound),
                "shuffle_bound": num(self.shuffle_bound), "model_loss_s": num(self.model_loss_s),
                "model_violation": self.model_violation, "schedule_s": list(self.schedule_s),
                "replayed": self.replayed, "commands": list(self.commands)}


def replay_metrics(scenario: Scenario, commands: list[float] | None,
                   ideal: IdealReference) -> dict[str, float]:
    """The comparison's metrics of a command sequence from t = 0 replayed on the full plant
    (``None``: the request itself, `none`)."""
    ctrl = registry.make("none") if commands is None else CommandReplay(commands)
    res = run_closed_loop(scenario, ctrl, HarnessSettings())
    ref = reference_acceleration(scenario, slipping=ideal.window.final)
    return metrics_row(res, ref, ideal=ideal).metrics


def frontier_point(pb: FrontierProblem, clunk_bound: float, shuffle_bound: float,
                   starts: list[tuple[int, ...]] | None = None) -> FrontierPoint:
    """The least model loss at (``clunk_bound`` [rad/s], ``shuffle_bound`` [m/s²]) from the
    ``starts`` (schedules; the plain ramps' when not given), its commands replayed on the
    full plant."""
    for name, v, least in (("clunk_bound", clunk_bound, 0.0 if not pb.crosses else 1e-3),
                           ("shuffle_bound", shuffle_bound, 1e-3)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= least):
            raise ParameterError(f"frontier.{name}", v, f"a finite number ≥ {least:g}")
    if not pb.crosses:
        starts = [()]
    elif starts is None:
        starts = _starts(pb)
    if not starts:
        raise RuntimeError(f"frontier: no ramp of the request crosses the gap on "
                           f"{pb.scenario.name}'s reduced model")
    best = _search(pb, starts, clunk_bound, shuffle_bound)
    if best is None:
        raise RuntimeError(f"frontier: every start's schedule is infeasible on "
                           f"{pb.scenario.name}")
    free = best.u[pb.blocks]
    commands = [*([pb.u_before] * pb.k_change), *free.tolist()]
    replayed = replay_metrics(pb.scenario, commands, pb.ideal)
    t_c = pb.ideal.window.t_change
    return FrontierPoint(float(clunk_bound), float(shuffle_bound), best.loss, best.violation,
                         best.breaks, tuple(b * _SUB_STEP - t_c for b in best.breaks),
                         tuple(free.tolist()),
                         {k: float(replayed[k]) for k in FRONTIER_METRICS})


def _meets(p: FrontierPoint, clunk: float, shuffle: float) -> bool:
    r = p.replayed
    return (r["clunk_rad_s"] <= clunk + 1e-12 and r["shuffle_dev_p2p_m_s2"] <= shuffle + 1e-12
            and not r["stalled"] and math.isfinite(r["response_loss_s"]))


def points_within(pb: FrontierProblem, clunk: float, shuffle: float,
                  starts: list[tuple[int, ...]] | None = None,
                  corrections: int = _CORRECTIONS) -> list[FrontierPoint]:
    """Frontier points aimed at replayed figures within (``clunk``, ``shuffle``): the model's
    bounds are tightened by the plant's own excess, ``b ← b·min(1, target/replayed)·0.95``,
    up to ``corrections`` times, each solve warm-started from the last schedule. Every point
    solved is returned: each is a command sequence with its replayed figures."""
    c, s = clunk, shuffle
    out: list[FrontierPoint] = []
    for _ in range(1 + corrections):
        p = frontier_point(pb, c, s, starts)
        out.append(p)
        if _meets(p, clunk, shuffle):
            break
        r = p.replayed
        c *= min(1.0, clunk / max(r["clunk_rad_s"], 1e-9)) * 0.95
        s *= min(1.0, shuffle / max(r["shuffle_dev_p2p_m_s2"], 1e-9)) * 0.95
        starts = [p.breaks] if pb.crosses else None
    return out


@dataclass(frozen=True)
class Frontier:
    """A scenario's frontier points and `none`'s figures."""

    scenario: str
    none: dict[str, float]
    points: tuple[FrontierPoint, ...] = field(default_factory=tuple)

    def loss_at(self, clunk: float, shuffle: float) -> float:
        return frontier_loss_at(self.points, clunk, shuffle)

    def pareto(self) -> list[FrontierPoint]:
        """The points no other point beats on clunk, shuffle and loss at once, by clunk."""
        ok = [p for p in self.points if _meets(p, math.inf, math.inf)]

        def key(p):
            r = p.replayed
            return r["clunk_rad_s"], r["shuffle_dev_p2p_m_s2"], r["response_loss_s"]

        keep = [p for p in ok if not any(
            all(x <= y for x, y in zip(key(q), key(p), strict=True)) and key(q) != key(p)
            for q in ok)]
        return sorted(keep, key=key)

    def as_dict(self) -> dict:
        return {"scenario": self.scenario, "none": self.none,
                "points": [p.as_dict() for p in self.points]}


def frontier_loss_at(points, clunk: float, shuffle: float) -> float:
    """The least replayed ``response_loss_s`` of the points whose replayed clunk and deviation
    shuffle are at most (``clunk``, ``shuffle``) and that did not stall; NaN when none is."""
    ok = [p.replayed["response_loss_s"] for p in points if _meets(p, clunk, shuffle)]
    return min(ok) if ok else math.nan


#: The bounds a scenario's frontier is traced at, as fractions of `none`'s clunk and shuffle.
FRONTIER_GRID = ((0.1, 0.3), (0.3, 0.5))


def frontier(scenario: Scenario, grid=FRONTIER_GRID, targets=(),
             progress: Callable[[str], None] | None = None,
             none: dict[str, float] | None = None,
             ideal: IdealReference | None = None) -> Frontier:
    """The frontier points of ``scenario`` at each (clunk, shuffle) fraction of `none`'s in
    ``grid`` (one solve each), and aimed within each absolute (clunk [rad/s], shuffle [m/s²])
    of ``targets`` (:func:`points_within`: a comparison row's own figures)."""
    progress = progress or (lambda _msg: None)
    pb = frontier_problem(scenario, none, ideal)
    starts = _starts(pb) if pb.crosses else None
    n = pb.none
    points: list[FrontierPoint] = []

    def report(p: FrontierPoint) -> None:
        r = p.replayed
        progress(f"{scenario.name}: frontier at clunk ≤ {p.clunk_bound:.2f} rad/s, shuffle ≤ "
                 f"{p.shuffle_bound:.2f} m/s² on the model: loss {r['response_loss_s']:.3f} s, "
                 f"clunk {r['clunk_rad_s']:.2f}, shuffle {r['shuffle_dev_p2p_m_s2']:.2f} "
                 "on the plant")

    for fc, fs in grid:
        points.append(frontier_point(pb, fc * n["clunk_rad_s"], fs * n["shuffle_dev_p2p_m_s2"],
                                     starts))
        report(points[-1])
    for c, s in targets:
        if math.isfinite(frontier_loss_at(points, c, s)) and any(
                _meets(p, c, s) and p.model_violation == 0 for p in points):
            continue  # already reached by a point that met its own bounds on the model
        near = [p.breaks for p in points if pb.crosses]
        new = points_within(pb, c, s, (near[-1:] + (starts or []))[:3] if near else starts)
        for p in new:
            report(p)
        points += new
    points.append(_request_point(pb))
    return Frontier(scenario.name, {k: float(n[k]) for k in FRONTIER_METRICS}, tuple(points))


def _request_point(pb: FrontierProblem) -> FrontierPoint:
    """The unshaped request is a command sequence too (`none`'s run): within the overdelivery
    bound, at `none`'s surge, so a candidate like any other; it is what the frontier gives at
    `none`'s own figures."""
    t = (pb.k_change + np.arange(pb.n_free)) * pb.period
    request = pb.scenario.request()
    commands = tuple(float(request(tk)) for tk in t)
    return FrontierPoint(math.inf, math.inf, math.nan, 0.0, (), (), commands,
                         {k: float(pb.none[k]) for k in FRONTIER_METRICS}, label="request")


def frontier_gap(row_metrics: dict[str, float], front: Frontier) -> float:
    """``frontier_gap_s``: the row's ``response_loss_s`` minus the frontier's at the row's own
    clunk and deviation shuffle [s]; NaN where no frontier point is within them."""
    return float(row_metrics["response_loss_s"]) - front.loss_at(
        float(row_metrics["clunk_rad_s"]), float(row_metrics["shuffle_dev_p2p_m_s2"]))


def add_frontier_gaps(rows, scenarios: list[Scenario],
                      progress: Callable[[str], None] | None = None) -> dict[str, Frontier]:
    """``compare --frontier``: each scenario's frontier, aimed at its rows' own clunk and
    shuffle, and ``frontier_gap_s`` written into every row (NaN on a scenario without a
    frontier, :func:`check_frontier_scenario`, or a stalled row). Returns the frontiers by
    scenario name."""
    out = {}
    for scn in scenarios:
        mine = [r for r in rows if r.scenario == scn.name]
        none = next((r.metrics for r in mine if r.controller == "none"), None)
        try:
            check_frontier_scenario(scn)
        except ParameterError as exc:
            if progress:
                progress(f"{scn.name}: no frontier ({exc})")
            for r in mine:
                r.metrics["frontier_gap_s"] = math.nan
            continue
        targets = [(r.metrics["clunk_rad_s"], r.metrics["shuffle_dev_p2p_m_s2"]) for r in mine
                   if r.controller != "none" and not r.metrics["stalled"]]
        front = frontier(scn, targets=targets, progress=progress, none=none)
        out[scn.name] = front
        for r in mine:
            r.metrics["frontier_gap_s"] = (math.nan if r.metrics["stalled"]
                                           else frontier_gap(r.metrics, front))
    return out

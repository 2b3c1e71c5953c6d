"""The MPC's condensed QP, built once as CasADi symbolics: one source for Python and for C.

Prediction model, per stage k = 0 … N−1 (:mod:`torqueshape.reduced.discretize`, engine delay as
states)::

    z_{k+1} = J_k (A_{m_k} z_k + B_{m_k} u_k + f_{m_k})

four affine modes switched by the lash angle φ: negative contact (φ < −α), the transmission's
sub-gap (−α ≤ φ < φ_f: engine and turbine move alone), the final drive's (φ_f ≤ φ ≤ α:
everything up to the pinion moves), positive contact (φ > α); φ_f = −α + 2b_tx. J_k is the
plastic impact where stage k crosses φ_f upwards, the engine group meeting the gear set at rest
on the wheel side: Δω⁺ = r·Δω, r = J_e+t / J_up-to-pinion (identity otherwise).

The mode schedule m_0 … m_N comes from rolling this model forward under ``plan`` (the previous
solution, shifted), never back against the side the driver asks for (sign of r_{N−1}); along
that schedule the model is affine in the commands U, so
``z_{k+1} = z_free,k+1 + Σ_{j≤k} G_{k+1,j} u_j`` (condensed: only the commands and one slack per
stage are unknowns). With Δω = ω₁ − ω₂ (row ``R``) and the lash angle φ (row ``Φ``)::

    min  Σ w_r (u_k − r_k)² + w_T (T_{k+1} − r_k)² + w_du (u_k − u_{k−1})²
         + Σ_{contact k+1} w_y Δω_{k+1}² + Σ (ρ s_k + s_k²)      (T: delivered torque)
    s.t. T_motor ≤ u_k ≤ T_full,  |u_k − u_{k−1}| ≤ rate·T                       (hard)
         ±Δω_{k+1} ≤ ω_e + s_k     where stage k closes lash e, in the direction of travel: the
                                   transmission crossing φ_f upwards or landing at −α, the
                                   final drive crossing φ_f downwards or landing at +α (ω_e: its
                                   landing speed, engine side; upwards through φ_f, Δω after
                                   the impact is held to r·ω_e)
         ±Δω_{k+1} + c_k φ_{k+1} ≤ s̄_k + c_k φ̄_{k+1} + s_k   in the gap, the first stages past
                                   the delay: the braking curve (:func:`_flag_function`)
         φ_{k+1} + s_k ≥ α  (or φ_{k+1} − s_k ≤ −α) where stage k lands in contact
         s_k ≥ 0        (no bound where the commands cannot reach yet: k < delay)

Every flag (mode, closure, arrival) is a 0/1 expression of the rolled schedule, so the whole
map (z0, plan, r, u_{−1}, model) → (H, g, A, bounds) is one branch-free ``casadi.Function``
with fixed sparsity: compiled once for every gear and truck, generated to C for an ECU.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from torqueshape.core.jit import compile_function
from torqueshape.reduced.discretize import DiscretePWA

__all__ = [
    "MODE_CODES",
    "MODE_ORDER",
    "PARAMETERS",
    "QP_INPUTS",
    "QP_OUTPUTS",
    "QpShape",
    "driver_direction",
    "mode_code",
    "model_arguments",
    "prediction_function",
    "qp_data_function",
    "schedule_function",
    "shape_of",
]

MODE_ORDER = ("positive", "gap_final_drive", "gap_transmission", "negative")
MODE_CODES = (2.0, 1.0, -1.0, -2.0)  # how a schedule reports each mode
PARAMETERS = ("half_gap", "flank", "impact_ratio", "w_request", "w_delivered", "w_rate",
              "w_twist_rate", "landing_speed_transmission", "landing_speed_final_drive",
              "approach_deceleration", "approach_stages", "slack_penalty", "rate_step",
              "torque_min", "torque_max")
QP_INPUTS = ("z0", "plan", "request", "last",
             *(f"{x}_{m}" for x in "ABf" for m in MODE_ORDER), "p")
QP_OUTPUTS = ("h", "g", "a", "lba", "uba", "lbx", "ubx", "modes")


@dataclass(frozen=True)
class QpShape:
    """What fixes the QP's structure: horizon, state size, where φ sits, A's sparsity."""

    horizon: int
    n_state: int
    lash_index: int
    torque_index: int  # where the delivered engine torque sits in z
    delay_steps: int  # u_k first moves z_{k+d+1}
    a_pattern: tuple[tuple[int, int], ...]  # (row, col) of every possible non-zero of A_m

    def sparsity(self) -> ca.Sparsity:
        rows, cols = zip(*self.a_pattern, strict=True)
        return ca.Sparsity.triplet(self.n_state, self.n_state, list(rows), list(cols))


def shape_of(pwa: DiscretePWA, horizon: int) -> QpShape:
    nz = len(pwa.state_names)
    union = np.zeros((nz, nz), dtype=bool)
    for m in MODE_ORDER:
        union |= _mode(pwa, m).A != 0
    pattern = tuple((int(i), int(j)) for j in range(nz) for i in range(nz) if union[i, j])
    return QpShape(horizon, nz, pwa.lash_index, pwa.state_names.index("delivered_torque"),
                   pwa.delay_steps, pattern)


def _mode(pwa: DiscretePWA, name: str):
    # a model without the sub-gap split: both halves of the gap are the lumped gap
    return pwa.modes.get(name) or pwa.sub_gap_modes.get(name) or pwa.modes["gap"]


def model_arguments(pwa: DiscretePWA) -> list[np.ndarray]:
    """A, B, f of the four modes in :data:`QP_INPUTS` order."""
    ms = [_mode(pwa, m) for m in MODE_ORDER]
    return [*(m.A for m in ms), *(m.B.ravel() for m in ms), *(m.f for m in ms)]


def mode_code(phi, a, flank):
    """The mode of lash angle φ as its :data:`MODE_CODES` value."""
    pos, neg = phi > a, phi < -a
    low = (1 - pos - neg) * (phi < flank)
    return 2 * pos - 2 * neg + (1 - pos - neg) - 2 * low


def _ratchet(code_prev, phi, a, flank, direction):
    """The next stage's mode code: φ's own, but never back against the direction of travel
    (+1: towards positive contact). A schedule rolled from a plan that idles in the gap would
    otherwise drift back over a flank and back again, and its bounds would pin the QP there."""
    raw = mode_code(phi, a, flank)
    return ca.if_else(direction >= 0, ca.fmax(code_prev, raw), ca.fmin(code_prev, raw))


def _weights(code) -> list:
    """0/1 weights in :data:`MODE_ORDER` of a mode code."""
    return [code > 1.5, (code > 0) * (code < 1.5), (code < 0) * (code > -1.5), code < -1.5]


def driver_direction(request):
    """+1 where the request at the horizon's end asks for positive torque, −1 otherwise: the
    side the schedule's ratchet and the departure seed travel towards."""
    return ca.if_else(request[request.numel() - 1] >= 0, 1, -1)


def _stage_symbols(shape: QpShape):
    """The per-stage model inputs: A (as given, and projected on A's sparsity: structural zeros
    cost no operations), B and f per mode, half gap, sub-gap flank, impact ratio, direction."""
    nz = shape.n_state
    A_in = [ca.SX.sym(f"A_{m}", nz, nz) for m in MODE_ORDER]
    A_m = [ca.project(Ai, shape.sparsity()) for Ai in A_in]
    B_m = [ca.SX.sym(f"B_{m}", nz) for m in MODE_ORDER]
    f_m = [ca.SX.sym(f"f_{m}", nz) for m in MODE_ORDER]
    a, flank, ratio = ca.SX.sym("half_gap"), ca.SX.sym("flank"), ca.SX.sym("impact_ratio")
    return A_in, A_m, B_m, f_m, a, flank, ratio, ca.SX.sym("direction")


def _mode_step(shape: QpShape, z, m, u, A_m, B_m, f_m, a, flank, ratio, direction):
    """One step of the four-mode model from z in mode m: the mode's (A, B, f), the next mode
    (:func:`_ratchet`) and the impact map J = I + (r − 1)·e₀(e₀ − e₁)ᵀ where the step crosses
    φ_f upwards (ω₁⁺ = ω₂ + r(ω₁ − ω₂)), from the transmission's sub-gap or, in one step, from
    negative contact: either way the engine group meets the gear set; z⁺ = J (A z + B u + f)."""
    nz, li = shape.n_state, shape.lash_index
    w = _weights(m)
    Ak = sum(wi * Ai for wi, Ai in zip(w, A_m, strict=True))
    Bk = sum(wi * Bi for wi, Bi in zip(w, B_m, strict=True))
    fk = sum(wi * fi for wi, fi in zip(w, f_m, strict=True))
    z_pre = ca.mtimes(Ak, z) + Bk * u + fk
    m_next = _ratchet(m, z_pre[li], a, flank, direction)
    up = (m < 0) * (m_next > 0)
    e0 = ca.DM.zeros(nz)
    e0[0] = 1.0
    J = ca.DM.eye(nz) + up * (ratio - 1) * ca.mtimes(e0, _delta_omega_row(nz))
    return w, Ak, Bk, fk, J, ca.mtimes(J, z_pre), m_next


def _delta_omega_row(nz: int) -> ca.DM:
    """The row that picks Δω = ω₁ − ω₂ out of z."""
    dw = ca.DM.zeros(1, nz)
    dw[0], dw[1] = 1.0, -1.0
    return dw


def _stage_function(shape: QpShape) -> ca.Function:
    """One stage of the schedule roll-out and of the condensing, as a small SX function::

        z⁺ = J (A_m z + B_m u_plan + f_m)      (schedule under the previous plan; m from z)
        G⁺ = J (A_m G + B_m e_kᵀ),  z_free⁺ = J (A_m z_free + f_m)   (z_{k+1} = z_free⁺ + G⁺ U)

    m follows :func:`_ratchet`; J is the impact map where the stage crosses the sub-gap flank
    upwards (module docstring).
    """
    N, nz, li, ti = shape.horizon, shape.n_state, shape.lash_index, shape.torque_index
    z, zf = ca.SX.sym("z", nz), ca.SX.sym("z_free", nz)
    G = ca.SX.sym("G", nz, N)
    m = ca.SX.sym("mode")
    u, e = ca.SX.sym("u_plan"), ca.SX.sym("e_k", N)
    A_in, A_m, B_m, f_m, a, flank, ratio, direction = _stage_symbols(shape)
    w, Ak, Bk, fk, Jk, z_next, m_next = _mode_step(shape, z, m, u, A_m, B_m, f_m, a, flank,
                                                   ratio, direction)
    dw = _delta_omega_row(nz)
    G_next = ca.mtimes(Jk, ca.mtimes(Ak, G) + ca.mtimes(Bk, e.T))
    zf_next = ca.mtimes(Jk, ca.mtimes(Ak, zf) + fk)
    outs = [z_next, G_next, zf_next, m_next, ca.vertcat(*w), z_next[li], ca.mtimes(dw, z_next),
            ca.vertcat(*_weights(m_next)),
            ca.mtimes(dw, G_next).T, G_next[li, :].T, G_next[ti, :].T,
            ca.mtimes(dw, zf_next), zf_next[li], zf_next[ti]]
    return ca.Function("mpc_stage", [z, G, zf, m, u, e, *A_in, *B_m, *f_m, a, flank, ratio,
                                     direction], outs)


def _flag_function() -> ca.Function:
    """Per stage k, from φ and Δω of the rolled schedule and the mode weights at k and k+1:
    which element closes, where the speed bounds apply, their rows and values (module
    docstring). Between closures the bound is the braking curve towards the next flank,
    Δω ≤ √(ω_e² + 2·a_b·d) (d: the distance left), linearized at the rolled φ̄::

        Δω + c·φ ≤ s̄ + c·φ̄   (moving up; ≥ −s̄ + c·φ̄ moving down),  s̄ = √(ω_e² + 2a_b d̄),
        c = a_b/s̄

    — a tangent of the concave curve, so where the schedule is right it is the curve itself,
    and a crossing the schedule places a step late still meets its bound on the way in."""
    ph1, dw1 = ca.SX.sym("phi_next"), ca.SX.sym("dw_next")
    reach = ca.SX.sym("reach")  # 1 where the commands reach z_{k+1} (beyond the delay)
    near = ca.SX.sym("near")  # 1 where the braking curve applies (reach, and not too far)
    w0, w1 = ca.SX.sym("w_k", 4), ca.SX.sym("w_next", 4)  # MODE_ORDER
    off_dw, off_phi = ca.SX.sym("off_dw"), ca.SX.sym("off_phi")
    a, flank, ratio, v_tx, v_fd, a_b = (ca.SX.sym(n) for n in (
        "half_gap", "flank", "impact_ratio", "landing_speed_transmission",
        "landing_speed_final_drive", "approach_deceleration"))
    contact = w1[0] + w1[3]
    in_gap, gap_next, low_next = w0[1] + w0[2], w1[1] + w1[2], w1[2]
    # a bound the commands cannot influence would only fix its own slack (a constant cost) and
    # leave the QP degenerate: bounds start where the commands reach
    land_pos = ca.logic_and(ca.logic_and(in_gap, w1[0]), reach)  # final drive closes at +α
    land_neg = ca.logic_and(ca.logic_and(in_gap, w1[3]), reach)  # transmission at −α
    up = ca.logic_and(ca.logic_and(w0[2], w1[0] + w1[1]), reach)  # transmission at φ_f
    down = ca.logic_and(ca.logic_and(w0[1], w1[2] + w1[3]), reach)  # final drive at φ_f
    closes = ca.logic_or(ca.logic_or(land_pos, land_neg), ca.logic_or(up, down))
    # the closing lash's own landing speed: the transmission's at −α and (after the impact)
    # through φ_f upwards, the final drive's at +α and through φ_f downwards
    speed = ca.if_else(up, ratio * v_tx, ca.if_else(land_neg, v_tx, v_fd))
    # the braking curve inside a sub-gap, towards the flank ahead
    approach = ca.logic_and(ca.logic_and(gap_next, near), 1 - closes)
    ahead = ca.if_else(dw1 > 0, ca.if_else(low_next, flank, a) - ph1,
                       ph1 - ca.if_else(low_next, -a, flank))
    v_end = ca.if_else(low_next, v_tx, v_fd)  # the transmission's sub-gap ends on its closure
    s_bar = ca.sqrt(v_end**2 + 2 * a_b * ca.fmax(ahead, 0))
    c = a_b / s_bar
    coef = ca.if_else(approach, c, 0)
    on = ca.logic_or(closes, approach)
    # one-sided, in the direction of travel: a closure bounds the speed it closes with
    rising = ca.if_else(closes, ca.logic_or(land_pos, up), dw1 > 0)
    value = ca.if_else(closes, speed, s_bar) * ca.if_else(rising, 1, -1) + coef * ph1
    base = -off_dw - coef * off_phi
    inf = ca.inf
    hi = ca.if_else(ca.logic_and(on, rising), value + base, inf)
    lo = ca.if_else(ca.logic_and(on, 1 - rising), value + base, -inf)
    # arrival where a contact is predicted: φ_{k+1} past the flank, so the spring it leans on is
    # real (a sub-gap flank has no spring: no arrival bound there; it would pin the schedule)
    arr_lo, arr_hi = land_pos, land_neg
    outs = [contact, on, coef, ca.if_else(rising, -1, 1) * on, arr_lo, arr_hi, hi, lo,
            ca.if_else(arr_lo, a - off_phi, -inf), ca.if_else(arr_hi, -a - off_phi, inf)]
    return ca.Function("mpc_flags", [ph1, dw1, w0, w1, off_dw, off_phi, reach, near, a, flank,
                                     ratio, v_tx, v_fd, a_b], outs)


@functools.cache
def qp_data_function(shape: QpShape, jit: bool = False) -> ca.Function:
    """(z0, plan, r, u_{−1}, A/B/f per mode, p) → (H, g, A, lba, uba, lbx, ubx, modes), modes
    the schedule as :data:`MODE_CODES` per stage 0 … N; module docstring for the maths."""
    return _build(shape, jit)[0]


@functools.cache
def prediction_function(shape: QpShape) -> ca.Function:
    """(z0, plan, commands U, r, u_{−1}, A/B/f per mode, p) → (Δω, φ, T) at stages 1 … N: the
    condensed model the QP optimizes, z_free + G·U along ``plan``'s schedule."""
    return _build(shape, False)[1]


def _qp_matrices(N: int, P: dict, r, last, R, Phi, Trow, off_dw, off_T, rows):
    """H, g, A and the bounds of the condensed QP over (U, slacks), from the condensed
    prediction (R, Φ, T rows and their offsets) and the per-stage flags of the bound rows."""
    contact, on, coef, slack_sign, arr_up, arr_down, hi, lo, arr_lo, arr_hi = rows
    D = ca.sparsify(ca.DM(np.eye(N) - np.eye(N, k=-1)))
    e0 = ca.DM.zeros(N)
    e0[0] = 1.0
    Wc = P["w_twist_rate"] * contact
    H_uu = (2 * P["w_request"] * ca.DM.eye(N) + 2 * P["w_rate"] * ca.mtimes(D.T, D)
            + 2 * ca.mtimes(R.T, R * ca.repmat(Wc, 1, N))
            + 2 * P["w_delivered"] * ca.mtimes(Trow.T, Trow))
    g_u = (-2 * P["w_request"] * r - 2 * P["w_rate"] * last * e0
           + 2 * ca.mtimes(R.T, Wc * off_dw.T)
           + 2 * P["w_delivered"] * ca.mtimes(Trow.T, off_T.T - r))
    # one slack per stage, shared by its landing and arrival bounds (an ℓ₁ exact penalty)
    H = ca.blockcat([[H_uu, ca.MX(N, N)], [ca.MX(N, N), 2 * ca.DM.eye(N)]])
    g = ca.vertcat(g_u, P["slack_penalty"] * ca.DM.ones(N))
    speed_rows = R * ca.repmat(on, 1, N) + Phi * ca.repmat(coef, 1, N)
    A = ca.vertcat(
        ca.horzcat(D, ca.MX(N, N)),
        ca.horzcat(speed_rows, ca.diag(slack_sign)),
        ca.horzcat(Phi * ca.repmat(arr_up + arr_down, 1, N), ca.diag(arr_up - arr_down)),
    )
    step = P["rate_step"]
    ones = ca.DM.ones(N)
    lba = ca.vertcat(-step * ones + last * e0, lo, arr_lo)
    uba = ca.vertcat(step * ones + last * e0, hi, arr_hi)
    lbx = ca.vertcat(P["torque_min"] * ones, ca.DM.zeros(N))
    ubx = ca.vertcat(P["torque_max"] * ones, ca.inf * ones)
    return H, g, A, lba, uba, lbx, ubx


@functools.cache
def _build(shape: QpShape, jit: bool) -> tuple[ca.Function, ca.Function]:
    """The QP data and the condensed prediction from one graph (:func:`qp_data_function`).

    The per-stage work is two small compiled SX functions looped by ``mapaccum``/``map``; the
    O(N³) products are single MX matrix nodes. (One flat SX graph of the same maths is ~54k
    operations: a 30 s C compile, or 0.3 ms on the VM.)
    """
    N, nz = shape.horizon, shape.n_state
    stage, flags = _stage_function(shape), _flag_function()
    if jit:
        stage = compile_function("mpc_stage", stage.sx_in(), stage.call(stage.sx_in()), True)
        flags = compile_function("mpc_flags", flags.sx_in(), flags.call(flags.sx_in()), True)
    z0, plan = ca.MX.sym("z0", nz), ca.MX.sym("plan", N)
    r, last = ca.MX.sym("request", N), ca.MX.sym("last")
    A_in = [ca.MX.sym(f"A_{m}", nz, nz) for m in MODE_ORDER]
    B_m = [ca.MX.sym(f"B_{m}", nz) for m in MODE_ORDER]
    f_m = [ca.MX.sym(f"f_{m}", nz) for m in MODE_ORDER]
    p = ca.MX.sym("p", len(PARAMETERS))
    P = dict(zip(PARAMETERS, ca.vertsplit(p), strict=True))
    a, flank, ratio = P["half_gap"], P["flank"], P["impact_ratio"]

    direction = driver_direction(r)
    roll = stage.mapaccum("mpc_horizon", N, 4)
    out = roll(z0, ca.MX.zeros(nz, N), z0, mode_code(z0[shape.lash_index], a, flank), plan.T,
               ca.DM.eye(N), *A_in, *B_m, *f_m, a, flank, ratio, direction)
    w_k, phi_next, dw_next, w_next, Rt, Phit, Tt, off_dw, off_phi, off_T = out[4:]
    reach = ca.DM((np.arange(N) >= shape.delay_steps).astype(float)).T
    stages = np.arange(N)
    near = ca.logic_and(reach, ca.DM(stages[None, :]) < shape.delay_steps + P["approach_stages"])
    fl = flags.map(N)(phi_next, dw_next, w_k, w_next, off_dw, off_phi, reach, near,
                      a, flank, ratio, P["landing_speed_transmission"],
                      P["landing_speed_final_drive"], P["approach_deceleration"])
    contact, on, coef, slack_sign, arr_up, arr_down, hi, lo, arr_lo, arr_hi = (x.T for x in fl)
    # the commands u_j only reach the plant d stages later: R, Φ are lower triangular
    tri = ca.Sparsity.lower(N)
    R = ca.project(Rt.T, tri)
    Phi = ca.project(Phit.T, tri)
    Trow = ca.project(Tt.T, tri)

    H, g, A, lba, uba, lbx, ubx = _qp_matrices(
        N, P, r, last, R, Phi, Trow, off_dw, off_T,
        (contact, on, coef, slack_sign, arr_up, arr_down, hi, lo, arr_lo, arr_hi))
    modes = ca.mtimes(ca.DM(MODE_CODES).T, ca.horzcat(w_k, w_next[:, N - 1])).T
    ins = [z0, plan, r, last, *A_in, *B_m, *f_m, p]
    data = ca.Function("mpc_qp_data", ins, [H, g, A, lba, uba, lbx, ubx, modes],
                       list(QP_INPUTS), list(QP_OUTPUTS))
    U = ca.MX.sym("commands", N)
    pred = [ca.mtimes(M, U) + off.T for M, off in ((R, off_dw), (Phi, off_phi), (Trow, off_T))]
    predict = ca.Function("mpc_prediction", [z0, plan, U, *ins[2:]], pred,
                          ["z0", "plan", "commands", *QP_INPUTS[2:]],
                          ["twist_rate", "lash_angle", "delivered_torque"])
    return data, predict


@functools.cache
def schedule_function(shape: QpShape, jit: bool = False) -> ca.Function:
    """(z0, U, request, A/B/f per mode, p) → the mode schedule (:data:`MODE_CODES`, stages
    0 … N) of rolling the model forward under the commands U: the roll-out of
    :func:`qp_data_function` without the condensing."""
    N, nz, li = shape.horizon, shape.n_state, shape.lash_index
    z, u, m = ca.SX.sym("z", nz), ca.SX.sym("u"), ca.SX.sym("mode")
    A_in, A_m, B_m, f_m, a, flank, ratio, direction = _stage_symbols(shape)
    *_, nxt, m_next = _mode_step(shape, z, m, u, A_m, B_m, f_m, a, flank, ratio, direction)
    ins = [z, m, u, *A_in, *B_m, *f_m, a, flank, ratio, direction]
    stage = compile_function("mpc_schedule_stage", ins, [nxt, m_next], jit)
    z0, U, r = ca.MX.sym("z0", nz), ca.MX.sym("commands", N), ca.MX.sym("request", N)
    model = [ca.MX.sym(f"A_{m}", nz, nz) for m in MODE_ORDER] + [
        ca.MX.sym(f"B_{m}", nz) for m in MODE_ORDER] + [ca.MX.sym(f"f_{m}", nz) for m in MODE_ORDER]
    p = ca.MX.sym("p", len(PARAMETERS))
    P = dict(zip(PARAMETERS, ca.vertsplit(p), strict=True))
    m0 = mode_code(z0[li], P["half_gap"], P["flank"])
    direction = driver_direction(r)
    _, codes = stage.mapaccum("mpc_schedule", N, 2)(z0, m0, U.T, *model, P["half_gap"],
                                                     P["flank"], P["impact_ratio"], direction)
    return ca.Function("mpc_schedule", [z0, U, r, *model, p], [ca.horzcat(m0, codes).T],
                       ["z0", "commands", "request", *QP_INPUTS[4:]], ["modes"])

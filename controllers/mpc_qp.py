"""The MPC's condensed QP, built once as CasADi symbolics: one source for Python and for C.

Prediction model, per stage k = 0 … N−1 (:mod:`reduced.discretize`, engine delay as states)::

    z_{k+1} = A_{m_k} z_k + B_{m_k} u_k + f_{m_k},   m_k = positive | gap | negative by φ_k ≷ ±α

The mode schedule m_0 … m_N comes from rolling this model forward under ``plan`` (the previous
solution, shifted); along that schedule the model is affine in the commands U, so
``z_{k+1} = z_free,k+1 + Σ_{j≤k} G_{k+1,j} u_j`` (condensed: only the commands and one slack per
stage are unknowns). With Δω = ω₁ − ω₂ (row ``R``) and the lash angle φ (row ``Φ``)::

    min  Σ w_r (u_k − r_k)² + w_T (T_{k+1} − r_k)² + w_du (u_k − u_{k−1})²
         + Σ_{contact k+1} w_y Δω_{k+1}² + Σ (ρ s_k + s_k²)      (T: delivered torque)
    s.t. T_motor ≤ u_k ≤ T_full,  |u_k − u_{k−1}| ≤ rate·T                       (hard)
         |Δω_{k+1}| ≤ ω_land + s_k  where stage k lands (gap → contact), and all through the
                                    first sub-gap (its impact is invisible to the lumped gap)
         φ_{k+1} + s_k ≥ α  (or φ_{k+1} − s_k ≤ −α) where stage k lands: the contact is real
         s_k ≥ 0        (no bound where the commands cannot reach yet: k < delay)

Every flag (contact, landing, arrival) is a 0/1 expression of the rolled schedule, so the whole
map (z0, plan, r, u_{−1}, model) → (H, g, A, bounds) is one branch-free ``casadi.Function``
with fixed sparsity: compiled once for every gear and truck, generated to C for an ECU.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from plant.jit import compile_function
from reduced.discretize import DiscretePWA

MODE_ORDER = ("positive", "gap", "negative")
PARAMETERS = ("half_gap", "flank_up", "flank_down", "w_request", "w_delivered", "w_rate",
              "w_twist_rate", "landing_speed", "slack_penalty", "rate_step", "torque_min",
              "torque_max")
QP_INPUTS = ("z0", "plan", "request", "last", "A_positive", "A_gap", "A_negative",
             "B_positive", "B_gap", "B_negative", "f_positive", "f_gap", "f_negative", "p")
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
    for m in pwa.modes.values():
        union |= m.A != 0
    pattern = tuple((int(i), int(j)) for j in range(nz) for i in range(nz) if union[i, j])
    return QpShape(horizon, nz, pwa.lash_index, pwa.state_names.index("delivered_torque"),
                   pwa.delay_steps, pattern)


def model_arguments(pwa: DiscretePWA) -> list[np.ndarray]:
    """A, B, f of the three modes in :data:`QP_INPUTS` order."""
    As = [pwa.modes[m].A for m in MODE_ORDER]
    Bs = [pwa.modes[m].B.ravel() for m in MODE_ORDER]
    fs = [pwa.modes[m].f for m in MODE_ORDER]
    return [*As, *Bs, *fs]


def _stage_function(shape: QpShape) -> ca.Function:
    """One stage of the schedule roll-out and of the condensing, as a small SX function::

        z⁺ = A_m z + B_m u_plan + f_m          (schedule under the previous plan; m from z)
        G⁺ = A_m G + B_m e_kᵀ,  z_free⁺ = A_m z_free + f_m       (z_{k+1} = z_free⁺ + G⁺ U)
    """
    N, nz, li, ti = shape.horizon, shape.n_state, shape.lash_index, shape.torque_index
    z, zf = ca.SX.sym("z", nz), ca.SX.sym("z_free", nz)
    G = ca.SX.sym("G", nz, N)
    u, e = ca.SX.sym("u_plan"), ca.SX.sym("e_k", N)
    A_in = [ca.SX.sym(f"A_{m}", nz, nz) for m in MODE_ORDER]
    A_m = [ca.project(Ai, shape.sparsity()) for Ai in A_in]  # structural zeros: fewer ops
    B_m = [ca.SX.sym(f"B_{m}", nz) for m in MODE_ORDER]
    f_m = [ca.SX.sym(f"f_{m}", nz) for m in MODE_ORDER]
    a = ca.SX.sym("half_gap")

    def weights(x: ca.SX) -> list[ca.SX]:
        pos, neg = x[li] > a, x[li] < -a
        return [pos, 1 - pos - neg, neg]

    w = weights(z)
    Ak = sum(wi * Ai for wi, Ai in zip(w, A_m, strict=True))
    Bk = sum(wi * Bi for wi, Bi in zip(w, B_m, strict=True))
    fk = sum(wi * fi for wi, fi in zip(w, f_m, strict=True))
    z_next = ca.mtimes(Ak, z) + Bk * u + fk
    G_next = ca.mtimes(Ak, G) + ca.mtimes(Bk, e.T)
    zf_next = ca.mtimes(Ak, zf) + fk
    dw = ca.DM.zeros(1, nz)
    dw[0], dw[1] = 1.0, -1.0  # Δω = ω₁ − ω₂
    outs = [z_next, G_next, zf_next, ca.vertcat(*w), z_next[li], ca.vertcat(*weights(z_next)),
            ca.mtimes(dw, G_next).T, G_next[li, :].T, G_next[ti, :].T,
            ca.mtimes(dw, zf_next), zf_next[li], zf_next[ti]]
    return ca.Function("mpc_stage", [z, G, zf, u, e, *A_in, *B_m, *f_m, a], outs)


def _flag_function() -> ca.Function:
    """Per stage k, from φ_k, φ_{k+1} and the mode weights at k and k+1: the contact, landing
    and arrival flags and the landing/arrival bounds (module docstring)."""
    ph0, ph1 = ca.SX.sym("phi_k"), ca.SX.sym("phi_next")
    reach = ca.SX.sym("reach")  # 1 where the commands reach z_{k+1} (beyond the delay)
    w0, w1 = ca.SX.sym("w_k", 3), ca.SX.sym("w_next", 3)
    off_dw, off_phi = ca.SX.sym("off_dw"), ca.SX.sym("off_phi")
    a, up, down, w_land = (ca.SX.sym(n) for n in ("half_gap", "flank_up", "flank_down",
                                                   "landing_speed"))
    contact = 1 - w1[1]
    lands = ca.logic_and(w0[1], contact)
    crosses = ca.logic_or(ca.logic_and(ca.logic_and(ph1 > -a, ph1 <= up), ph1 > ph0),
                          ca.logic_and(ca.logic_and(ph1 >= down, ph1 < a), ph1 < ph0))
    # a bound the commands cannot influence would only fix its own slack (a constant cost) and
    # leave the QP degenerate: bounds start where the commands reach
    lands = ca.logic_and(lands, reach)
    landing = ca.logic_or(lands, ca.logic_and(crosses, reach))
    arr_pos, arr_neg = ca.logic_and(lands, w1[0]), ca.logic_and(lands, w1[2])
    inf = ca.inf
    outs = [contact, landing, arr_pos, arr_neg,
            ca.if_else(landing, w_land - off_dw, inf), ca.if_else(landing, -w_land - off_dw, -inf),
            ca.if_else(arr_pos, a - off_phi, -inf), ca.if_else(arr_neg, -a - off_phi, inf)]
    return ca.Function("mpc_flags", [ph0, ph1, w0, w1, off_dw, off_phi, reach, a, up, down,
                                     w_land], outs)


@functools.cache
def qp_data_function(shape: QpShape, jit: bool = False) -> ca.Function:
    """(z0, plan, r, u_{−1}, A/B/f per mode, p) → (H, g, A, lba, uba, lbx, ubx, modes), modes
    coded +1 positive, 0 gap, −1 negative per stage 0 … N; module docstring for the maths.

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
    a = P["half_gap"]

    roll = stage.mapaccum("mpc_horizon", N, 3)
    out = roll(z0, ca.MX.zeros(nz, N), z0, plan.T, ca.DM.eye(N), *A_in, *B_m, *f_m, a)
    w_k, phi_next, w_next, Rt, Phit, Tt, off_dw, off_phi, off_T = out[3:]
    phi = ca.horzcat(z0[shape.lash_index], phi_next)  # 1 × (N+1)
    reach = ca.DM((np.arange(N) >= shape.delay_steps).astype(float)).T
    fl = flags.map(N)(phi[:, :N], phi_next, w_k, w_next, off_dw, off_phi, reach, a,
                      P["flank_up"], P["flank_down"], P["landing_speed"])
    contact, landing, arr_pos, arr_neg, land_hi, land_lo, arr_lo, arr_hi = (x.T for x in fl)
    # the commands u_j only reach the plant d stages later: R, Φ are lower triangular
    tri = ca.Sparsity.lower(N)
    R = ca.project(Rt.T, tri)
    Phi = ca.project(Phit.T, tri)
    Trow = ca.project(Tt.T, tri)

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
    land_rows = R * ca.repmat(landing, 1, N)
    A = ca.vertcat(
        ca.horzcat(D, ca.MX(N, N)),
        ca.horzcat(land_rows, -ca.diag(landing)),
        ca.horzcat(land_rows, ca.diag(landing)),
        ca.horzcat(Phi * ca.repmat(arr_pos + arr_neg, 1, N), ca.diag(arr_pos - arr_neg)),
    )
    step = P["rate_step"]
    ones = ca.DM.ones(N)
    lba = ca.vertcat(-step * ones + last * e0, -ca.inf * ones, land_lo, arr_lo)
    uba = ca.vertcat(step * ones + last * e0, land_hi, ca.inf * ones, arr_hi)
    lbx = ca.vertcat(P["torque_min"] * ones, ca.DM.zeros(N))
    ubx = ca.vertcat(P["torque_max"] * ones, ca.inf * ones)
    w_all = ca.horzcat(w_k, w_next[:, N - 1])
    modes = (w_all[0, :] - w_all[2, :]).T
    ins = [z0, plan, r, last, *A_in, *B_m, *f_m, p]
    return ca.Function("mpc_qp_data", ins, [H, g, A, lba, uba, lbx, ubx, modes],
                       list(QP_INPUTS), list(QP_OUTPUTS))

"""An independent implementation of the MPC's QP: the schedule, the condensing and the bound
rows in plain NumPy from the maths of :mod:`torqueshape.controllers.mpc_qp`'s docstring, solved
by quadprog (Goldfarb–Idnani). It shares no generated code, no CasADi graph and no solver with
the controller or the C module; the tests hold their commands against it."""

from __future__ import annotations

import numpy as np
import quadprog

POSITIVE, GAP_FD, GAP_TX, NEGATIVE = range(4)  # MODE_ORDER's indices


def mode_of(phi: float, a: float, flank: float) -> int:
    """+2 positive contact, +1 the final drive's sub-gap, −1 the transmission's, −2 negative."""
    if phi > a:
        return 2
    if phi < -a:
        return -2
    return -1 if phi < flank else 1


def model_index(code: int) -> int:
    return {2: POSITIVE, 1: GAP_FD, -1: GAP_TX, -2: NEGATIVE}[code]


class Reference:
    """One gear's QP, from the controller's model arrays (A, B, f per mode) and its
    parameter vector, in :data:`torqueshape.controllers.mpc_qp.PARAMETERS` order."""

    def __init__(self, model, p, names, horizon: int, lash: int, torque: int, delay: int):
        self.A = [np.asarray(model[i], float) for i in range(4)]
        self.B = [np.asarray(model[4 + i], float).ravel() for i in range(4)]
        self.f = [np.asarray(model[8 + i], float).ravel() for i in range(4)]
        self.P = dict(zip(names, np.asarray(p, float), strict=True))
        self.N, self.li, self.ti, self.d = horizon, lash, torque, delay
        self.nz = self.A[0].shape[0]

    def _step(self, z, code, u, direction):
        """z⁺ = J (A z + B u + f), the ratcheted next mode, J the impact up through φ_f."""
        P, m = self.P, model_index(code)
        pre = self.A[m] @ z + self.B[m] * u + self.f[m]
        raw = mode_of(pre[self.li], P["half_gap"], P["flank"])
        nxt = max(code, raw) if direction >= 0 else min(code, raw)
        J = np.eye(self.nz)
        if code < 0 < nxt:
            J[0, 0] += P["impact_ratio"] - 1
            J[0, 1] -= P["impact_ratio"] - 1
        return J, pre, nxt

    def schedule(self, z0, U, direction) -> list[int]:
        codes = [mode_of(z0[self.li], self.P["half_gap"], self.P["flank"])]
        z = np.array(z0, float)
        for k in range(self.N):
            J, pre, nxt = self._step(z, codes[-1], U[k], direction)
            z = J @ pre
            codes.append(nxt)
        return codes

    def departure_plan(self, z0, plan, request, last, direction):
        steps = self.P["rate_step"] * np.arange(1, self.N + 1)
        pushed = np.minimum(np.maximum(request, last - steps), last + steps)
        own, asked = self.schedule(z0, plan, direction), self.schedule(z0, pushed, direction)

        def leading(codes):
            n = 0
            while n < len(codes) and codes[n] == codes[0]:
                n += 1
            return n

        leaving = abs(own[0]) > 1.5 and own[0] * direction < 0
        return pushed if leaving and leading(asked) < leading(own) else np.asarray(plan, float)

    def qp(self, z0, plan, request, last):
        """(H, g, rows, lower, upper, lbx, ubx): min ½xᵀHx + gᵀx, lower ≤ rows·x ≤ upper."""
        N, P = self.N, self.P
        request = np.asarray(request, float)
        direction = 1 if request[-1] >= 0 else -1
        plan = self.departure_plan(np.asarray(z0, float), plan, request, last, direction)
        z, zf, G = np.array(z0, float), np.array(z0, float), np.zeros((self.nz, N))
        code = mode_of(z[self.li], P["half_gap"], P["flank"])
        R, Phi, T = np.zeros((N, N)), np.zeros((N, N)), np.zeros((N, N))
        off = np.zeros((N, 3))
        codes = [code]
        for k in range(N):
            m = model_index(code)
            J, pre, nxt = self._step(z, code, plan[k], direction)
            z = J @ pre
            e = np.zeros(N)
            e[k] = 1.0
            G = J @ (self.A[m] @ G + np.outer(self.B[m], e))
            zf = J @ (self.A[m] @ zf + self.f[m])
            R[k], Phi[k], T[k] = G[0] - G[1], G[self.li], G[self.ti]
            off[k] = (zf[0] - zf[1], zf[self.li], zf[self.ti])
            code = nxt
            codes.append(code)
        rows = [self._flags(k, codes[k], codes[k + 1], R[k] @ plan + off[k, 0],
                            Phi[k] @ plan + off[k, 1], off[k]) for k in range(N)]
        return self._matrices(request, last, R, Phi, T, off, rows), codes

    def _flags(self, k, code, nxt, dw1, ph1, off):
        """The bound rows of stage k (mpc_qp._flag_function's law)."""
        P, a, flank = self.P, self.P["half_gap"], self.P["flank"]
        reach = k >= self.d
        near = reach and k < self.d + P["approach_stages"]
        in_gap, gap_next, low_next = abs(code) == 1, abs(nxt) == 1, nxt == -1
        land_pos = in_gap and nxt == 2 and reach
        land_neg = in_gap and nxt == -2 and reach
        up = code == -1 and nxt in (2, 1) and reach
        down = code == 1 and nxt in (-1, -2) and reach
        closes = land_pos or land_neg or up or down
        v_tx, v_fd = P["landing_speed_transmission"], P["landing_speed_final_drive"]
        speed = P["impact_ratio"] * v_tx if up else (v_tx if land_neg else v_fd)
        approach = gap_next and near and not closes
        ahead = ((flank if low_next else a) - ph1) if dw1 > 0 else (
            ph1 - (-a if low_next else flank))
        s_bar = np.sqrt((v_tx if low_next else v_fd) ** 2
                        + 2 * P["approach_deceleration"] * max(ahead, 0.0))
        coef = P["approach_deceleration"] / s_bar if approach else 0.0
        on = closes or approach
        rising = (land_pos or up) if closes else dw1 > 0
        value = (speed if closes else s_bar) * (1 if rising else -1) + coef * ph1
        bound = value - off[0] - coef * off[1]
        return {"contact": abs(nxt) == 2, "on": on, "coef": coef,
                "slack": (-1 if rising else 1) * on, "hi": bound if on and rising else np.inf,
                "lo": bound if on and not rising else -np.inf, "land_pos": land_pos,
                "land_neg": land_neg}

    def _matrices(self, r, last, R, Phi, T, off, rows):
        N, P = self.N, self.P
        D = np.eye(N) - np.eye(N, k=-1)
        e0 = np.eye(N)[0]
        Wc = P["w_twist_rate"] * np.array([float(x["contact"]) for x in rows])
        Huu = (2 * P["w_request"] * np.eye(N) + 2 * P["w_rate"] * D.T @ D
               + 2 * R.T @ (Wc[:, None] * R) + 2 * P["w_delivered"] * T.T @ T)
        gu = (-2 * P["w_request"] * r - 2 * P["w_rate"] * last * e0 + 2 * R.T @ (Wc * off[:, 0])
              + 2 * P["w_delivered"] * T.T @ (off[:, 2] - r))
        H = np.block([[Huu, np.zeros((N, N))], [np.zeros((N, N)), 2 * np.eye(N)]])
        g = np.concatenate([gu, P["slack_penalty"] * np.ones(N)])
        on = np.array([float(x["on"]) for x in rows])
        coef = np.array([x["coef"] for x in rows])
        slack = np.array([float(x["slack"]) for x in rows])
        pos = np.array([float(x["land_pos"]) for x in rows])
        neg = np.array([float(x["land_neg"]) for x in rows])
        a = P["half_gap"]
        speed = on[:, None] * R + coef[:, None] * Phi
        A = np.block([[D, np.zeros((N, N))], [speed, np.diag(slack)],
                      [(pos + neg)[:, None] * Phi, np.diag(pos - neg)]])
        step = P["rate_step"]
        lower = np.concatenate([-step + last * e0, [x["lo"] for x in rows],
                                np.where(pos > 0, a - off[:, 1], -np.inf)])
        upper = np.concatenate([step + last * e0, [x["hi"] for x in rows],
                                np.where(neg > 0, -a - off[:, 1], np.inf)])
        lbx = np.concatenate([np.full(N, P["torque_min"]), np.zeros(N)])
        ubx = np.concatenate([np.full(N, P["torque_max"]), np.full(N, np.inf)])
        return H, g, A, lower, upper, lbx, ubx


def solve(H, g, A, lower, upper, lbx, ubx) -> np.ndarray:
    """quadprog on lower ≤ A x ≤ upper, lbx ≤ x ≤ ubx (each finite side one row of Cᵀx ≥ b)."""
    rows = np.vstack([A, np.eye(len(g))])
    lo, hi = np.concatenate([lower, lbx]), np.concatenate([upper, ubx])
    C, b = [], []
    for row, low, high in zip(rows, lo, hi, strict=True):
        if not np.any(row):
            continue
        if np.isfinite(low):
            C.append(row)
            b.append(low)
        if np.isfinite(high):
            C.append(-row)
            b.append(-high)
    x, *_ = quadprog.solve_qp(H, -g, np.array(C).T, np.array(b), 0)
    return x

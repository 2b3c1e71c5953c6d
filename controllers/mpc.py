"""``mpc``: linear MPC on the piecewise-affine reduced model (work in progress, issue 7).

Registered, and declared an oracle (it reads the plant's full state); not yet the issue's
finished controller: no C code generation, no estimator, targets not all met.

Prediction model: the reduced two-inertia model discretized at the controller period with the
engine delay as shift-register states (:mod:`reduced.discretize`), three affine modes switched
by the lash angle. Each step the mode schedule along the horizon is re-derived by rolling the
PWA model forward under the previous solution (shifted), and the QP is posed on the
time-varying affine model along that schedule (condensed: the commands are the unknowns).

QP (one per step, CasADi ``conic``, qpOASES by default, warm-started)::

    min  Σ w_r (u_k − r)² + w_du (u_k − u_{k−1})² + Σ_contact w_y Δω_k² + Σ ρ s_k + w_s s_k²
    s.t. T_motor ≤ u_k ≤ T_full,  |u_k − u_{k−1}| ≤ rate·T         (hard)
         |Δω_k| ≤ ω_land + s_k,  s_k ≥ 0  at each predicted contact, and all through the
                                          first sub-gap, whose impact the lumped gap cannot see
         φ_k ± s_k reaches the flank at a predicted contact      (soft: the contact is real)

State: the full true state (declared oracle), mapped onto the reduced states: engine speed,
wheel-side speed n·v/r, the lash angle as the sum of all twists from engine to road (engine
side frame), the delivered torque; the past commands come from the controller's own memory.
A failed or over-budget solve returns the safe fallback (the harness counts it).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.base import Controller, ControllerContext, Measurement, check_positive
from plant.errors import ParameterError
from reduced.discretize import discretize
from reduced.validate import build_reduced

SOLVERS = ("daqp", "qpoases", "osqp", "qrqp")


@dataclass(frozen=True)
class MpcSettings:
    """Weights, horizon and solver, validated at construction."""

    horizon: int = 30  # steps (300 ms at 10 ms: the 50 ms delay plus two shuffle periods)
    w_request: float = 1.0  # per (N·m)²: follow the driver's torque
    w_rate: float = 0.02  # per (N·m)² of command change
    w_twist_rate: float = 400.0  # per (rad/s)² of Δω in contact: no shaft oscillation
    landing_speed: float = 1.0  # rad/s engine side at a predicted contact (soft bound)
    slack_penalty: float = 1e4  # exact (linear) penalty per rad/s over the landing speed
    torque_rate_limit: float = 5000.0  # N·m/s, hard
    solver: str = "daqp"

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and 5 <= self.horizon <= 200):
            raise ParameterError("mpc.horizon", self.horizon, "an integer in [5, 200]")
        for name in ("w_request", "w_rate", "w_twist_rate", "landing_speed", "slack_penalty",
                     "torque_rate_limit"):
            check_positive(f"mpc.{name}", getattr(self, name))
        if self.solver not in SOLVERS:
            raise ParameterError("mpc.solver", self.solver, f"one of {', '.join(SOLVERS)}")


def reduced_state(model_names: tuple[str, ...], x: np.ndarray, params, gear) -> np.ndarray:
    """Full plant state → reduced (ω₁, ω₂, φ, T), engine-side frame."""
    s = {n: x[i] for i, n in enumerate(model_names)}
    i_t = params.gear_ratio(gear)
    n = i_t * params.final_drive.ratio
    r = params.tire.rolling_radius
    w1 = s["engine_speed"]
    w2 = n * s["vehicle_speed"] / r
    half = 0.5
    phi = (s["damper_deflection"] + s["transmission_rel_angle"] + i_t * s["propshaft_twist"]
           + n * s["final_drive_rel_angle"]
           + n * half * (s["driveshaft_twist_left"] + s["driveshaft_twist_right"]
                         + s["tire_twist_left"] + s["tire_twist_right"]))
    return np.array([w1, w2, phi, s["delivered_torque"]])


class LinearMpc(Controller):
    name = "mpc"
    uses_oracle = True

    def __init__(self, settings: MpcSettings | None = None) -> None:
        self.settings = settings or MpcSettings()
        self._times: list[float] = []

    @classmethod
    def with_aggressiveness(cls, a: float) -> LinearMpc:
        return cls(MpcSettings(landing_speed=0.3 + 2.7 * a))

    def describe(self) -> str:
        return f"mpc (N = {self.settings.horizon}, lands at {self.settings.landing_speed} rad/s)"

    def solve_times_ms(self) -> list[float]:
        return list(self._times)

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        st = self.settings
        red = build_reduced(context.params, context.gear)
        self._pwa = discretize(red, context.sample_time)
        self._lumped = red.lumped
        self._d = self._pwa.delay_steps
        self._past = deque([context.initial_request] * self._d, maxlen=self._d)
        self._last = context.initial_request
        N = st.horizon
        self._u_prev_plan = np.full(N, context.initial_request)
        nv = 2 * N  # commands and slacks
        H = ca.Sparsity.dense(nv, nv)
        A = ca.Sparsity.dense(4 * N, nv)
        opts = {"printLevel": "none"} if st.solver == "qpoases" else {}
        if st.solver == "qrqp":
            opts = {"print_iter": False, "print_header": False, "print_info": False}
        if st.solver == "osqp":
            opts = {"osqp": {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7}}
        self._qp = ca.conic("mpc_qp", st.solver, {"h": H, "a": A}, opts)
        self._x0 = np.zeros(nv)
        self._times = []

    def _z0(self, measurement: Measurement) -> np.ndarray:
        x = measurement.state
        base = reduced_state(self.context.state_names, x, self.context.params, self.context.gear)
        # shift register: u_{k-1} … u_{k-d}
        return np.concatenate([base, list(reversed(self._past))])

    def _schedule(self, z0: np.ndarray, plan: np.ndarray) -> tuple[list[str], np.ndarray]:
        """Modes along the horizon under ``plan``, and the lash angle at every stage."""
        modes, z, phis = [], z0.copy(), [z0[2]]
        for u in plan:
            m = self._pwa.mode_of(z)
            modes.append(m)
            z = self._pwa.modes[m].A @ z + self._pwa.modes[m].B.ravel() * u + self._pwa.modes[m].f
            phis.append(z[2])
        modes.append(self._pwa.mode_of(z))
        return modes, np.array(phis)

    def _intermediate_flanks(self) -> tuple[float, float]:
        """Inside the lumped gap, the flank met first: moving up (a tip-in) the transmission
        closes 2·b_tx after the negative end; moving down (a tip-out) the final drive closes
        2·n·b_fd after the positive end (engine-side frame)."""
        p = self.context.params
        a = self._lumped.half_gap
        b_tx = np.radians(p.transmission.backlash_deg)
        b_fd = np.radians(p.final_drive.backlash_deg) * self._lumped.total_ratio
        return -a + 2 * b_tx, a - 2 * b_fd

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        st = self.settings
        N, T = st.horizon, self.context.sample_time
        L = self._lumped
        z0 = self._z0(measurement)
        plan = np.concatenate([self._u_prev_plan[1:], self._u_prev_plan[-1:]])
        modes, phis = self._schedule(z0, plan)
        up, down = self._intermediate_flanks()
        nz = z0.size
        # condensed prediction z_k = P_k z0 + G_k U + c_k, k = 1..N (Δω row picked below)
        Pk = np.eye(nz)
        Gk = np.zeros((nz, N))
        ck = np.zeros(nz)
        rows_dw = np.zeros((N, N))
        offs_dw = np.zeros(N)
        rows_phi = np.zeros((N, N))
        offs_phi = np.zeros(N)
        arrive = np.zeros(N)  # the flank the plan must reach at that stage (0: none)
        contact = np.zeros(N, dtype=bool)
        landing = np.zeros(N, dtype=bool)
        dw_row = np.zeros(nz)  # Δω = ω₁ − ω₂
        dw_row[0], dw_row[1] = 1.0, -1.0
        for k in range(N):
            md = self._pwa.modes[modes[k]]
            Pk = md.A @ Pk
            Gk = md.A @ Gk
            Gk[:, k] += md.B.ravel()
            ck = md.A @ ck + md.f
            rows_dw[k] = dw_row @ Gk
            offs_dw[k] = dw_row @ (Pk @ z0 + ck)
            rows_phi[k] = Gk[2]
            offs_phi[k] = (Pk @ z0 + ck)[2]
            contact[k] = modes[k + 1] != "gap"
            # the first sub-gap (transmission on a tip-in, final drive on a tip-out) ends in an
            # impact the lumped model cannot see: bound the speed all through it
            a = L.half_gap
            crosses = ((-a < phis[k + 1] <= up and phis[k + 1] > phis[k])
                       or (down <= phis[k + 1] < a and phis[k + 1] < phis[k]))
            lands = modes[k] == "gap" and modes[k + 1] != "gap"
            landing[k] = lands or crosses
            if lands:  # the plan must really get there, or the landing slides away forever
                arrive[k] = L.half_gap if modes[k + 1] == "positive" else -L.half_gap
        # cost ½ vᵀHv + gᵀv over v = [U, S]
        H = np.zeros((2 * N, 2 * N))
        g = np.zeros(2 * N)
        H[:N, :N] += 2 * st.w_request * np.eye(N)
        g[:N] += -2 * st.w_request * driver_request
        D = np.eye(N) - np.eye(N, k=-1)
        H[:N, :N] += 2 * st.w_rate * D.T @ D
        g[0] += -2 * st.w_rate * self._last
        W = np.diag(contact.astype(float) * st.w_twist_rate)
        H[:N, :N] += 2 * rows_dw.T @ W @ rows_dw
        g[:N] += 2 * rows_dw.T @ W @ offs_dw
        H[N:, N:] += 2.0 * np.eye(N)  # small quadratic on slacks keeps H positive definite
        g[N:] += st.slack_penalty
        # constraints: rate (N rows), landing ± (2N rows), arrival (N rows)
        A = np.zeros((4 * N, 2 * N))
        lba, uba = np.full(4 * N, -np.inf), np.full(4 * N, np.inf)
        step = st.torque_rate_limit * T
        A[:N, :N] = D
        lba[:N], uba[:N] = -step, step
        lba[0] += self._last
        uba[0] += self._last
        for k in range(N):
            if landing[k]:
                A[N + k, :N], A[N + k, N + k] = rows_dw[k], -1.0
                uba[N + k] = st.landing_speed - offs_dw[k]
                A[2 * N + k, :N], A[2 * N + k, N + k] = rows_dw[k], 1.0
                lba[2 * N + k] = -st.landing_speed - offs_dw[k]
            if arrive[k] > 0:  # φ_{k+1} + s ≥ α
                A[3 * N + k, :N], A[3 * N + k, N + k] = rows_phi[k], 1.0
                lba[3 * N + k] = arrive[k] - offs_phi[k]
            elif arrive[k] < 0:  # φ_{k+1} − s ≤ −α
                A[3 * N + k, :N], A[3 * N + k, N + k] = rows_phi[k], -1.0
                uba[3 * N + k] = arrive[k] - offs_phi[k]
        lbx = np.concatenate([np.full(N, L.motoring_torque), np.zeros(N)])
        ubx = np.concatenate([np.full(N, L.max_torque), np.full(N, np.inf)])
        start = time.perf_counter()
        sol = self._qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=self._x0)
        self._times.append(1e3 * (time.perf_counter() - start))
        if not self._qp.stats().get("success", False):
            raise RuntimeError(f"QP failed: {self._qp.stats().get('return_status')}")
        v = np.array(sol["x"]).ravel()
        u = float(v[0])
        self._x0 = v
        self._u_prev_plan = v[:N]
        self._past.append(u)
        self._last = u
        self.mode = modes[0]
        return u

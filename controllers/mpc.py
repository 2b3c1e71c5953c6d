"""``mpc``: backlash-aware linear MPC on the piecewise-affine reduced model.

Prediction model: the reduced two-inertia model discretized at the controller period with the
engine delay as shift-register states (:mod:`reduced.discretize`), three affine modes switched
by the lash angle. Each step the mode schedule along the horizon is re-derived by rolling the
PWA model forward under the previous solution (shifted), and the QP is posed on the
time-varying affine model along that schedule (condensed: the commands are the unknowns); the
maths and the one symbolic Function that builds it are in :mod:`controllers.mpc_qp`.

Objective: the delivered torque follows the driver's request (extrapolated along its current
rate over the horizon, clipped to the engine's range), the command stays near it, command steps
and the twist rate Δω in contact are penalized; hard torque and rate bounds; soft bounds on the
relative speed at each predicted contact and all through the first sub-gap, with exact (ℓ₁)
penalties, so the QP is always feasible.

Solver: one QP per step through CasADi ``conic`` (DAQP by default; qpOASES, OSQP, qrqp
selectable; HPIPM needs stage-wise variables, not a condensed QP), built once per horizon
and state size and bound to NumPy buffers; the previous plan warm-starts it. A failed solve
raises, and the harness counts the fallback.

State: the full true state (declared oracle), mapped onto the reduced states by
:func:`reduced_state`; the past commands come from the controller's own memory. An estimator can
fill the same four numbers from production sensors.
"""

from __future__ import annotations

import functools
import math
import time
from collections import deque
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.base import Controller, ControllerContext, Measurement, check_positive
from controllers.mpc_qp import PARAMETERS, QpShape, model_arguments, qp_data_function, shape_of
from plant.errors import ParameterError
from plant.jit import Buffered
from reduced.discretize import DiscretePWA, discretize
from reduced.two_inertia import TwoInertiaParams
from reduced.validate import build_reduced

SOLVERS = ("daqp", "qpoases", "osqp", "qrqp")
PREVIEWS = ("hold", "ramp")
_MODE_NAMES = {1: "positive", 0: "gap", -1: "negative"}  # the step's mode codes


@dataclass(frozen=True)
class MpcSettings:
    """Weights, horizon and solver, validated at construction."""

    horizon: int = 30  # steps (300 ms at 10 ms: the 50 ms delay plus two shuffle periods)
    w_request: float = 0.05  # per (N·m)² of command away from the request
    w_delivered: float = 1.0  # per (N·m)² of delivered torque away from the request
    w_rate: float = 0.02  # per (N·m)² of command change
    w_twist_rate: float = 400.0  # per (rad/s)² of Δω in contact: no shaft oscillation
    landing_speed: float = 1.0  # rad/s engine side at a predicted contact (soft bound)
    slack_penalty: float = 2e4  # exact (ℓ₁) penalty per rad/s over the landing speed
    torque_rate_limit: float = 5000.0  # N·m/s, hard
    preview: str = "ramp"  # the request over the horizon: held, or extrapolated at its rate
    solver: str = "daqp"

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and 5 <= self.horizon <= 200):
            raise ParameterError("mpc.horizon", self.horizon, "an integer in [5, 200]")
        for name in ("w_request", "w_delivered", "w_rate", "w_twist_rate", "landing_speed",
                     "slack_penalty", "torque_rate_limit"):
            check_positive(f"mpc.{name}", getattr(self, name))
        if self.preview not in PREVIEWS:
            raise ParameterError("mpc.preview", self.preview, f"one of {', '.join(PREVIEWS)}")
        if self.solver not in SOLVERS:
            raise ParameterError("mpc.solver", self.solver, f"one of {', '.join(SOLVERS)}")


def solver_options(solver: str) -> dict:
    """Quiet, exact settings per QP plugin; a failed solve raises (the caller falls back)."""
    opts: dict = {"error_on_fail": True}
    if solver == "qpoases":
        opts["printLevel"] = "none"
    elif solver == "qrqp":
        opts.update(print_iter=False, print_header=False, print_info=False)
    elif solver == "osqp":
        opts["osqp"] = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000,
                        "polish": True}
    return opts


@functools.cache
def step_function(shape: QpShape, solver: str, jit: bool = True) -> ca.Function:
    """One MPC step as a Function: (z0, plan, request[N], u_{−1}, model…, p) → (U, modes).

    ``plan`` is the previous solution shifted (it sets the mode schedule and warm-starts)."""
    data = qp_data_function(shape, jit)
    ins = data.mx_in()
    H, g, A, lba, uba, lbx, ubx, modes = data.call(ins)
    qp = ca.conic("mpc_qp", solver, {"h": H.sparsity(), "a": A.sparsity()},
                  solver_options(solver))
    x0 = ca.vertcat(ins[1], ca.DM.zeros(shape.horizon))  # commands: the plan; slacks: 0
    sol = qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=x0)
    N = shape.horizon
    return ca.Function("mpc_step", ins, [sol["x"][:N], modes],
                       data.name_in(), ["commands", "modes"])


def intermediate_flanks(lumped: TwoInertiaParams, params) -> tuple[float, float]:
    """Inside the lumped gap, the flank met first: moving up (a tip-in) the transmission
    closes 2·b_tx after the negative end; moving down (a tip-out) the final drive closes
    2·n·b_fd after the positive end (engine-side frame) [rad]."""
    a = lumped.half_gap
    b_tx = math.radians(params.transmission.backlash_deg)
    b_fd = math.radians(params.final_drive.backlash_deg) * lumped.total_ratio
    return -a + 2 * b_tx, a - 2 * b_fd


def parameter_vector(settings: MpcSettings, lumped: TwoInertiaParams, params,
                     sample_time: float) -> np.ndarray:
    """The QP's numbers in :data:`controllers.mpc_qp.PARAMETERS` order."""
    up, down = intermediate_flanks(lumped, params)
    values = {"half_gap": lumped.half_gap, "flank_up": up, "flank_down": down,
              "rate_step": settings.torque_rate_limit * sample_time,
              "torque_min": lumped.motoring_torque, "torque_max": lumped.max_torque}
    return np.array([values[n] if n in values else getattr(settings, n) for n in PARAMETERS])


@dataclass(frozen=True)
class MpcProblem:
    """Everything one gear's MPC step needs besides the state: built once per reset."""

    pwa: DiscretePWA
    lumped: TwoInertiaParams
    shape: QpShape
    model: list[np.ndarray]
    p: np.ndarray


def build_problem(settings: MpcSettings, params, gear, sample_time: float) -> MpcProblem:
    red = build_reduced(params, gear)
    pwa = discretize(red, sample_time)
    shape = shape_of(pwa, settings.horizon)
    return MpcProblem(pwa, red.lumped, shape, model_arguments(pwa),
                      parameter_vector(settings, red.lumped, params, sample_time))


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

    def __init__(self, settings: MpcSettings | None = None, record: bool = False) -> None:
        """``record``: keep every step's (inputs, command) in ``recorded`` — test vectors for
        the generated C step."""
        self.settings = settings or MpcSettings()
        self.record = record
        self.recorded: list[tuple[tuple, float]] = []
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
        self.problem = build_problem(st, context.params, context.gear, context.sample_time)
        self._d = self.problem.pwa.delay_steps
        self._past = deque([context.initial_request] * self._d, maxlen=self._d)
        self._last = context.initial_request
        self._last_request = context.initial_request
        self._plan = np.full(st.horizon, context.initial_request)
        self._step = Buffered(step_function(self.problem.shape, st.solver))
        self._times = []
        self.recorded = []
        self.last_inputs: tuple | None = None

    def state(self, measurement: Measurement) -> np.ndarray:
        """z0: the reduced state and the commands still in the delay, newest first."""
        c = self.context
        base = reduced_state(c.state_names, measurement.state, c.params, c.gear)
        return np.concatenate([base, list(reversed(self._past))])

    def reference(self, driver_request: float) -> np.ndarray:
        """The request over the horizon: held, or extrapolated at its rate over the last period
        and clipped to what the engine can deliver [N·m]."""
        N, T = self.settings.horizon, self.context.sample_time
        if self.settings.preview == "hold":
            return np.full(N, driver_request)
        rate = (driver_request - self._last_request) / T
        L = self.problem.lumped
        ref = driver_request + rate * T * np.arange(1, N + 1)
        return np.clip(ref, L.motoring_torque, L.max_torque)

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        z0 = self.state(measurement)
        plan = np.concatenate([self._plan[1:], self._plan[-1:]])
        ref = self.reference(driver_request)
        self._last_request = driver_request
        self.last_inputs = (z0, plan, ref, self._last)
        start = time.perf_counter()
        commands, modes = self._step(z0, plan, ref, self._last, *self.problem.model,
                                     self.problem.p)
        self._times.append(1e3 * (time.perf_counter() - start))
        commands = commands.ravel()
        u = float(commands[0])
        self._plan = commands
        self._past.append(u)
        self._last = u
        self.mode = _MODE_NAMES[round(float(modes.ravel()[0]))]
        if self.record:
            self.recorded.append((self.last_inputs, u))
        return u

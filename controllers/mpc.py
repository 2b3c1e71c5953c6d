"""``mpc``: backlash-aware linear MPC on the piecewise-affine reduced model.

Prediction model: the reduced two-inertia model discretized at the controller period with the
engine delay as shift-register states (:mod:`torqueshape.reduced.discretize`), four affine modes
switched
by the lash angle: both contacts and the lumped gap split where the transmission's sub-gap ends
(engine and turbine move alone below it; the gear set and its losses join them above it, after
a plastic impact). Each step the mode schedule along the horizon is re-derived by rolling that
model forward under the previous solution (shifted), never back against the side the driver
asks for, and the QP is posed on the time-varying affine model along that schedule (condensed:
the commands are the unknowns); the maths and the one symbolic Function that builds it are in
:mod:`torqueshape.controllers.mpc_qp`.

Objective: the delivered torque follows the driver's request (extrapolated along its current
rate over the horizon, clipped to the engine's range), the command stays near it, command steps
and the twist rate Δω in contact are penalized (k·Δω is most of the shaft torque's rate, so of
the jerk); hard torque and rate bounds; soft bounds, with ℓ₁ penalties so the QP is always
feasible: Δω in the direction of travel at each predicted closure within the
closing lash's landing speed (set at its output shaft, as the harness measures clunk), and
inside the gap a braking curve towards the flank ahead.

Solver: one QP per step through CasADi ``conic`` (DAQP by default; qpOASES, OSQP, qrqp
selectable; HPIPM needs stage-wise variables, not a condensed QP), built once per horizon
and state size and bound to NumPy buffers; the previous plan is its initial guess x0 (DAQP, the
default, starts cold: CasADi's DAQP interface does not read x0; ~0.2 ms a solve). Optionally
(``max_solves``) the QP is posed again on its solution's own schedule. A failed solve raises,
and the harness counts the fallback.

State: the estimator's (:mod:`torqueshape.estimation`): by default the backlash Kalman filter on
the production sensors, reset with the controller's own model; the past commands come from the
controller's own memory. The QP tracks the request less the torque signal's estimated offset,
so the signal settles on the request. While the estimator reports a faulty sensor the command
is the request at ``fault_rate``, one hand-over counted per episode. A tip-in that stalls in the
gap (:mod:`torqueshape.controllers.stall`) has the estimator take the flank ahead as closed,
one fallback counted per stall. :class:`OracleMpc`
(``mpc-oracle``) is the same MPC on the plant's true state (:class:`StateFeedback`), a
reference row.
"""

from __future__ import annotations

import functools
import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from torqueshape.controllers.base import (
    Controller,
    ControllerContext,
    FaultGuard,
    Measurement,
    SlipGuard,
    fault_rate_setting,
    rate_limit,
    slip_limit_setting,
)
from torqueshape.controllers.mpc_qp import (
    MODE_CODES,
    MODE_ORDER,
    PARAMETERS,
    QpShape,
    driver_direction,
    mode_code,
    model_arguments,
    qp_data_function,
    schedule_function,
    shape_of,
)
from torqueshape.controllers.stall import StallGuard
from torqueshape.core.jit import Buffered, compile_external
from torqueshape.core.settings import Settings, choice, flag, integer, number, positive
from torqueshape.estimation.backlash_kalman import BacklashKalman
from torqueshape.estimation.base import Estimate, Estimator, StateFeedback, reduced_state
from torqueshape.reduced.discretize import DiscretePWA, discretize
from torqueshape.reduced.two_inertia import TwoInertiaParams, build_reduced

__all__ = [
    "PREVIEWS",
    "RISE_RATE_FLOOR",
    "SOLVERS",
    "LinearMpc",
    "MpcProblem",
    "MpcSettings",
    "OracleMpc",
    "build_problem",
    "compiled_step",
    "daqp_build_flags",
    "daqp_files",
    "parameter_vector",
    "reduced_state",
    "rise_shaped",
    "solver_options",
    "step_function",
]

SOLVERS = ("daqp", "qpoases", "osqp", "qrqp")
RISE_RATE_FLOOR = 300.0  # N·m/s: the slowest post-closure rise, whatever the pedal's pace
PREVIEWS = ("hold", "ramp")
_MODE_NAMES = dict(zip(MODE_CODES, MODE_ORDER, strict=True))  # the step's mode codes


@dataclass(frozen=True)
class MpcSettings(Settings):
    """Weights, horizon and solver, validated at construction (``[mpc]`` in a settings file)."""

    group = "mpc"
    horizon: int = integer(
        30, 5, 200, doc="prediction horizon (at 10 ms: the 50 ms delay plus two shuffle "
                        "periods) [steps]")
    w_request: float = positive(0.05, "weight per (N·m)² of command away from the request")
    w_delivered: float = positive(
        1.0, "weight per (N·m)² of delivered torque away from the request")
    w_rate: float = positive(0.02, "weight per (N·m)² of command change")
    w_twist_rate: float = positive(
        400.0, "weight per (rad/s)² of twist rate in contact: no shaft oscillation")
    landing_speed: float = positive(
        0.45, "soft bound on the transmission's relative speed at its output shaft when it "
              "closes, as the harness's clunk [rad/s]")
    landing_speed_final_drive: float = positive(
        0.7, "… and the final drive's, at its output shaft [rad/s]")
    approach_deceleration: float = positive(
        8.0, "deceleration of the braking curve towards the flank ahead, engine side [rad/s²]")
    approach_stages: int = integer(
        10, 0, 200, doc="stages past the delay the braking curve bounds: further out, on a "
                        "schedule rolled from a plan that idles in the gap, every push would "
                        "look like a run-away and be pinned there [-]")
    slack_penalty: float = positive(
        5e4, "exact (ℓ₁) penalty per rad/s (engine side) over a soft bound")
    torque_rate_limit: float = positive(5000.0, "command rate limit, hard [N·m/s]")
    preview: str = choice("ramp", PREVIEWS,
                          doc="the request over the horizon: held, or extrapolated at its rate")
    rise_per_request_rate: float = number(
        2.0, 0.0, 100.0,
        doc="from a closure on the request's side the QP tracks the request no faster than a "
            "ramp from zero (a torque step at the closure rings the shafts), of this many times "
            "the fastest request rate of the last second (0: always rise_rate) [-]")
    rise_rate: float = number(
        1850.0, 0.0, 1e5, doc="… and never faster than this (0: no shaping) [N·m/s]")
    solver: str = choice("daqp", SOLVERS, doc="QP solver (CasADi plugin)")
    max_solves: int = integer(
        1, 1, 10, doc="QPs per step: re-posed on the solution's own mode schedule while it "
                      "differs (1: never) [-]")
    seed_departure: bool = flag(
        True, doc="at a departure from the start contact, take the first schedule from the "
                  "request itself when it leaves sooner than the previous plan's")
    disturbance_time_constant: float = number(
        0.25, 0.0, 10.0,
        doc="time constant of the additive state disturbance estimated in contact from the "
            "model's one-step prediction errors, added to every mode's affine term: what the "
            "reduced model gets wrong at steady state no longer offsets the torque (0: off) [s]")
    twist_rate_dead_band: float = number(
        0.05, 0.0, 10.0,
        doc="settled in one contact (the request unchanged, the last schedule in that contact "
            "over the whole horizon) on production sensors, the QP acts only on the estimated "
            "twist rate beyond this: the scatter tooth-period speeds leave in ω̂₁ − ω̂₂, which "
            "would otherwise move the command at rest (0: off) [rad/s]")
    slip_limit: float = slip_limit_setting()
    fault_rate: float = fault_rate_setting()
    stall_time: float = number(
        0.5, 0.05, 10.0,
        doc="a tip-in whose request has been above stall_request this long without the "
            "driveline reaching the drive flank has stalled in the gap (a closure too slow "
            "to show in the speeds): the estimator takes the flank ahead as closed, each "
            "time counted as a fallback [s]")
    stall_request: float = number(
        20.0, 0.0, 1e4, doc="the drive torque asked for above which a gap's dwell counts "
                            "towards stall_time [N·m]")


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


def _stages_before_departure(modes: ca.MX) -> ca.MX:
    """How many leading stages of a schedule keep its first mode."""
    same = modes == modes[0]
    count, run = ca.MX(0), ca.MX(1)
    for k in range(modes.numel()):
        run = run * same[k]
        count = count + run
    return count


def _departure_plan(schedule: ca.Function, z0, plan, request, last, model, p, N: int):
    """The plan that sets the first schedule: the shifted previous plan, or — while the
    driveline still rests on the flank the driver asks to leave — the request itself (rate
    limited from the last command) if its roll-out leaves that contact sooner. A contact-only
    previous plan would pose the first QPs of a tip-in without the gap ahead: they push as if
    the shafts took the torque, and the transmission then closes faster than planned."""
    P = dict(zip(PARAMETERS, ca.vertsplit(p), strict=True))
    steps = P["rate_step"] * ca.DM(np.arange(1, N + 1))
    pushed = ca.fmin(ca.fmax(request, last - steps), last + steps)
    own, asked = schedule(z0, plan, request, *model, p), schedule(z0, pushed, request, *model, p)
    direction = driver_direction(request)
    start = own[0]
    leaving = ca.logic_and(ca.fabs(start) > 1.5, start * direction < 0)
    sooner = _stages_before_departure(asked) < _stages_before_departure(own)
    return ca.if_else(ca.logic_and(leaving, sooner), pushed, plan)


@functools.cache
def step_function(shape: QpShape, solver: str, jit: bool = True, max_solves: int = 1,
                  seed_departure: bool = True) -> ca.Function:
    """One MPC step as a Function: (z0, plan, request[N], u_{−1}, model…, p) →
    (commands U, modes, solves).

    ``plan`` (the previous solution, shifted) sets the first mode schedule and is x0;
    with ``seed_departure``, :func:`_departure_plan` may replace it when a tip-in or tip-out
    begins. While the solution's own roll-out follows another schedule, the QP is posed again
    on that one (at most ``max_solves`` QPs; the re-solves are conditional, so a step whose
    schedule holds costs one QP and one roll-out). ``modes``: the schedule U was solved on;
    ``solves``: how many QPs it took."""
    data = qp_data_function(shape, jit)
    schedule = schedule_function(shape, jit)
    N = shape.horizon
    ins = data.mx_in()
    z0, rest = ins[0], ins[2:]
    model, p = ins[4:-1], ins[-1]
    plan = ins[1]
    if seed_departure:
        plan = _departure_plan(schedule, z0, plan, ins[2], ins[3], model, p, N)
    qp = None

    def solve(first_plan):
        nonlocal qp
        H, g, A, lba, uba, lbx, ubx, modes = data(z0, first_plan, *rest)
        if qp is None:
            qp = ca.conic("mpc_qp", solver, {"h": H.sparsity(), "a": A.sparsity()},
                          solver_options(solver))
        x0 = ca.vertcat(first_plan, ca.DM.zeros(N))  # commands: the plan; slacks: 0
        sol = qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=x0)
        return sol["x"][:N], modes

    U, modes = solve(plan)
    once = ca.Function("mpc_solve", ins, [U, modes])
    U_in, modes_in, count = ca.MX.sym("U", N), ca.MX.sym("modes", N + 1), ca.MX.sym("solves")
    keep = ca.Function("mpc_keep", [U_in, modes_in, count, *ins],
                       [U_in, modes_in, count])
    again = ca.Function("mpc_again", [U_in, modes_in, count, *ins],
                        [*once(z0, U_in, *rest), count + 1])
    branch = ca.Function.conditional("mpc_resolve", [keep], again)
    solves = ca.MX(1)
    for _ in range(max_solves - 1):
        own = schedule(z0, U, rest[0], *model, p)
        changed = ca.sum1(ca.fabs(own - modes)) > 0
        U, modes, solves = branch(changed, U, modes, solves, *ins)
    return ca.Function("mpc_step", ins, [U, modes, solves], data.name_in(),
                       ["commands", "modes", "solves"])


def daqp_files() -> tuple[Path, Path] | None:
    """DAQP's header folder (``…/include/daqp``) and static library inside the CasADi wheel,
    or None where the wheel lacks them."""
    root = Path(ca.__file__).parent
    include, lib = root / "include" / "daqp", root / "libdaqpstat.a"
    if not ((include / "api.h").is_file() and lib.is_file()):
        return None
    return include, lib


def daqp_build_flags() -> list[str] | None:
    """gcc flags that build generated C against DAQP from the CasADi wheel."""
    files = daqp_files()
    return None if files is None else [f"-I{files[0].parent}", str(files[1])]


@functools.cache
def compiled_step(shape: QpShape, solver: str, max_solves: int = 1,
                  seed_departure: bool = True) -> ca.Function:
    """:func:`step_function` as C: QP data and DAQP generated together, built and loaded back,
    so no interpreted call sits between them. Other solvers, or no compiler: the JIT'd
    :func:`step_function`."""
    flags = daqp_build_flags() if solver == "daqp" else None
    fn = None
    if flags is not None:
        fn = compile_external(step_function(shape, solver, False, max_solves, seed_departure),
                              flags)
    return fn or step_function(shape, solver, True, max_solves, seed_departure)


def parameter_vector(settings: MpcSettings, lumped: TwoInertiaParams, params,
                     sample_time: float) -> np.ndarray:
    """The QP's numbers in :data:`torqueshape.controllers.mpc_qp.PARAMETERS` order. The landing
    speed is
    set at each lash's output shaft (as ``clunk_rad_s`` measures it) and seen from the engine
    side: ×i_t for the transmission, ×i_t·i_fd for the final drive."""
    i_t = abs(params.gear_ratio(lumped.gear))
    ratio = (lumped.inertia_upstream_transmission / lumped.inertia_upstream_final_drive
             if lumped.inertia_upstream_final_drive > 0 else 1.0)
    values = {"half_gap": lumped.half_gap, "flank": lumped.sub_gap_flank, "impact_ratio": ratio,
              "landing_speed_transmission": settings.landing_speed * i_t,
              "landing_speed_final_drive": settings.landing_speed_final_drive
              * lumped.total_ratio,
              "rate_step": settings.torque_rate_limit * sample_time,
              "torque_min": lumped.motoring_torque, "torque_max": lumped.max_torque}
    return np.array([values[n] if n in values else getattr(settings, n) for n in PARAMETERS])


def rise_shaped(ref: np.ndarray, contact_ahead: np.ndarray, elapsed: int, sample_time: float,
                rate: float) -> np.ndarray:
    """r̃_k = sign(r_k)·min(abs(r_k), R·n_k·T) [N·m], k = 0 … N−1, where n_k > 0 stages up to
    k+1 lie in the contact since the closure: n_k = elapsed + k once it has begun (``elapsed``
    ≥ 1 periods, the current one included), else the count of ``contact_ahead`` (stage j+1
    predicted in that contact) for j ≤ k. R = ``rate`` [N·m/s]. Stages before the closure keep
    r_k: it is what pushes the driveline across the gap."""
    ref = np.asarray(ref, float)
    k = np.arange(len(ref))
    n = elapsed + k if elapsed > 0 else np.cumsum(np.asarray(contact_ahead, bool))
    ramp = np.sign(ref) * np.minimum(np.abs(ref), rate * n * sample_time)
    return np.where(n > 0, ramp, ref)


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


class LinearMpc(Controller):
    """The MPC on the estimator's state (module docstring); ``estimator``: the backlash Kalman
    filter on the sensors by default, :class:`OracleMpc` for the full-state reference."""

    name = "mpc"

    def __init__(self, settings: MpcSettings | None = None, record: bool = False,
                 estimator: Estimator | None = None) -> None:
        """``record``: keep every step's (inputs, command) in ``recorded`` — test vectors for
        the generated C step."""
        self.settings = settings or MpcSettings()
        self.record = record
        self.estimator = estimator or BacklashKalman()
        self.uses_oracle = self.estimator.uses_oracle
        self.estimator_name = self.estimator.name
        self.recorded: list[tuple[tuple, float]] = []
        self._times: list[float] = []

    @classmethod
    def with_aggressiveness(cls, a: float) -> LinearMpc:
        # landing faster and rising faster together: a = 0.2 is about the defaults
        return cls(MpcSettings(landing_speed=0.2 + 1.3 * a,
                               landing_speed_final_drive=0.3 + 1.7 * a, rise_rate=8500.0 * a,
                               rise_per_request_rate=10.0 * a))

    def describe(self) -> str:
        st = self.settings
        rise = ""
        if st.rise_rate > 0:
            rise = (f", rises at {st.rise_per_request_rate:g}× the pedal's rate ≤ "
                    f"{st.rise_rate:g} N·m/s" if st.rise_per_request_rate > 0
                    else f", rises at {st.rise_rate:g} N·m/s")
        return (f"mpc (N = {st.horizon}, lands at {st.landing_speed:g}/"
                f"{st.landing_speed_final_drive:g} rad/s{rise})")

    def solve_times_ms(self) -> list[float]:
        return list(self._times)

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        st = self.settings
        self.problem = build_problem(st, context.params, context.gear, context.sample_time)
        self._d = self.problem.pwa.delay_steps
        # the request held before the run, as the engine delivers it: a request below the
        # motoring torque in the model's linear delay line would read as torque still to come,
        # and the first QP would push against it
        L = self.problem.lumped
        r0 = min(max(context.initial_request, L.motoring_torque), L.max_torque)
        self._past = deque([r0] * self._d, maxlen=self._d)
        self._last = r0
        self._last_request = context.initial_request
        self._plan = np.full(st.horizon, r0)
        # periods in contact on the request's side: a run starts settled there (no rise)
        self._in_contact = 10**6
        # |request rate| over the last second [N·m/s], for the rise's pace
        self._request_rates = deque([0.0] * max(1, round(1.0 / context.sample_time)),
                                    maxlen=max(1, round(1.0 / context.sample_time)))
        self._modes = np.full(st.horizon + 1, 0.0)  # the last solution's schedule
        # d̂ per contact side, model units: a bias learned on one flank is not the other's
        self.disturbance = {side: np.zeros(len(self.problem.pwa.state_names))
                            for side in ("positive", "negative")}
        self._previous: tuple[np.ndarray, float] | None = None  # (z, u) of the last step
        self._slip = SlipGuard(st.slip_limit)
        self._pedal_moved = False
        self._bind_step(context)
        self._times = []
        self.solves: list[int] = []  # QPs per step
        self.recorded = []
        # per recorded step, the (positive, negative) contact offsets the QP's model carried
        self.recorded_offsets: list[tuple[np.ndarray, np.ndarray]] = []
        self.last_inputs: tuple | None = None
        self.estimator.reset(context.estimator_context())
        self.estimate: Estimate | None = None
        self._faults = FaultGuard()
        self._stall = StallGuard(st.stall_request,
                                 max(1, round(st.stall_time / context.sample_time)))

    def _bind_step(self, context: ControllerContext) -> None:
        """The compiled QP step (:func:`compiled_step`), bound to its buffers once."""
        st = self.settings
        self._step = Buffered(compiled_step(self.problem.shape, st.solver, st.max_solves,
                                            st.seed_departure))

    def observe(self, t: float, measurement: Measurement) -> Estimate:
        """The estimator's update with this sample and the command applied last period."""
        self.estimate = self.estimator.update(t, measurement, self._last)
        return self.estimate

    def state(self, estimate: Estimate) -> np.ndarray:
        """z0: the estimated reduced state and the commands still in the delay, newest
        first."""
        return np.concatenate([estimate.x, list(reversed(self._past))])

    def sensor_faults(self) -> list[str]:
        return list(self.estimate.faults) if self.estimate is not None else []

    def reference(self, driver_request: float) -> np.ndarray:
        """The request over the horizon: held, or extrapolated at its rate over the last period
        and clipped to what the engine can deliver [N·m]."""
        N, T = self.settings.horizon, self.context.sample_time
        if self.settings.preview == "hold":
            return np.full(N, float(driver_request))
        rate = (driver_request - self._last_request) / T
        L = self.problem.lumped
        ref = driver_request + rate * T * np.arange(1, N + 1)
        return np.clip(ref, L.motoring_torque, L.max_torque)

    def physical(self, ref: np.ndarray, estimate: Estimate) -> np.ndarray:
        """The model torque to track: the QP tracks the model's T, the torque signal reads
        T + its estimated offset, so a request inside the engine's range becomes
        clip(r − offset); one at the motoring torque or at full load stays there (the engine's
        limit is what is asked, whatever the signal's offset) [N·m]."""
        L = self.problem.lumped
        shifted = np.clip(ref - estimate.signal_offset, L.motoring_torque, L.max_torque)
        return np.where(ref <= L.motoring_torque, L.motoring_torque,
                        np.where(ref >= L.max_torque, L.max_torque, shifted))

    def _contact_steps(self, z0: np.ndarray, side: int) -> int:
        """Periods spent in contact on the request's ``side`` (±2) since this traversal's
        closure, counting this one; 0 while that closure is still ahead. The opposite contact
        starts a traversal (0), a gap pauses the count (a bounce does not restart the rise)."""
        L = self.problem.lumped
        code = mode_code(float(z0[self.problem.pwa.lash_index]), L.half_gap, L.sub_gap_flank)
        if code == side:
            self._in_contact += 1
        elif code == -side:
            self._in_contact = 0
        return self._in_contact

    def _on_drive_flank(self, z0: np.ndarray, estimate: Estimate) -> bool:
        """The drive (positive) flank reached, by the lash angle the QP sees or by the
        estimator's mode."""
        L = self.problem.lumped
        code = mode_code(float(z0[self.problem.pwa.lash_index]), L.half_gap, L.sub_gap_flank)
        return code == 2 or estimate.mode == "positive"

    def current_rise_rate(self) -> float:
        """The ramp's rate [N·m/s]: ``rise_per_request_rate`` × the fastest request rate of
        the last second, at least 300 N·m/s (a creeping pedal) and at most ``rise_rate``."""
        st = self.settings
        if st.rise_per_request_rate <= 0:
            return st.rise_rate
        paced = st.rise_per_request_rate * max(self._request_rates)
        return min(st.rise_rate, max(paced, RISE_RATE_FLOOR))

    def tracked_request(self, ref: np.ndarray, z0: np.ndarray) -> np.ndarray:
        """The request the QP tracks: ``ref``, shaped by :func:`rise_shaped` along the last
        solution's schedule (shifted a period) at :meth:`current_rise_rate`; ``ref`` itself when
        ``rise_rate`` is 0."""
        if self.settings.rise_rate <= 0:
            return ref
        rate = self.current_rise_rate()
        side = 2 if ref[-1] >= 0 else -2
        elapsed = self._contact_steps(z0, side)
        N = len(ref)
        ahead = self._modes[np.minimum(np.arange(N) + 2, N)] == side
        return rise_shaped(ref, ahead, elapsed, self.context.sample_time, rate)

    def update_disturbance(self, z0: np.ndarray) -> None:
        """d̂ ← d̂ + (T/τ_d)·(z0 − (A z + B u + f + d̂)) over the physical states, where the last
        step and this one are in the same contact, one estimate per side (the affine contact
        mode is the model there; across a gap the one-step error is the lashes', not a steady
        bias, and the gaps' modes keep their own affine terms)."""
        tau = self.settings.disturbance_time_constant
        if tau <= 0 or self._previous is None:
            return
        z, u = self._previous
        pwa, L = self.problem.pwa, self.problem.lumped
        li = pwa.lash_index
        code, now = (mode_code(float(x[li]), L.half_gap, L.sub_gap_flank) for x in (z, z0))
        if code != now or abs(code) != 2:
            return
        side = "positive" if code > 0 else "negative"
        m, d = pwa.modes[side], self.disturbance[side]
        error = z0 - (m.A @ z + m.B.ravel() * u + m.f + d)
        gain = min(1.0, self.context.sample_time / tau)
        n = len(pwa.state_names) - pwa.delay_steps
        d[:n] += gain * error[:n]

    def settled_state(self, z0: np.ndarray, driver_request: float) -> np.ndarray:
        """z0 with the twist rate Δω = ω₁ − ω₂ soft-thresholded by ``twist_rate_dead_band``
        while settled (the request unchanged since the last period, the last schedule in one
        contact over the whole horizon) on production sensors: Δω' = sign(Δω)·max(abs(Δω) − δ, 0),
        moved about the momentum-weighted mean speed (J₁ω₁ + J₂ω₂)/(J₁ + J₂), which stays."""
        delta = self.settings.twist_rate_dead_band
        settled = (driver_request == self._last_request and abs(self._modes[0]) == 2.0
                   and bool(np.all(self._modes == self._modes[0])))
        if delta <= 0 or not settled or self.context.sensors.kind == "ideal":
            return z0
        L = self.problem.lumped
        j1, j2 = L.inertia_engine, L.inertia_wheel
        dw = float(z0[0] - z0[1])
        mean = (j1 * z0[0] + j2 * z0[1]) / (j1 + j2)
        kept = math.copysign(max(abs(dw) - delta, 0.0), dw)
        z = z0.copy()
        z[0], z[1] = mean + j2 / (j1 + j2) * kept, mean - j1 / (j1 + j2) * kept
        return z

    def model_with_disturbance(self) -> list[np.ndarray]:
        """The QP's model arguments, with the contact's d̂ added to its affine term while the
        pedal is held and the last schedule stays in that contact over the whole horizon: at
        rest on a flank, not through a departure or a traversal, whose gap modes have no
        estimate to match (and a departure starts from the nominal model). Only once the pedal
        has moved: the start is settled as it is, and the run's first departure is then planned
        on the nominal model alone."""
        model = list(self.problem.model)
        if self._request_rates[-1] > 1e-6:
            self._pedal_moved = True
        if not self._pedal_moved or self._request_rates[-1] > 1e-6:
            return model
        for side, code in (("positive", 2.0), ("negative", -2.0)):
            if np.all(self._modes == code):
                i = 2 * len(MODE_ORDER) + MODE_ORDER.index(side)
                model[i] = model[i] + self.disturbance[side]
        return model

    def own_fallbacks(self) -> list[str]:
        return list(self._slip.events) + self._faults.events + self._stall.events

    def applied(self, command: float, own: bool) -> None:
        """A refused or failed step: the delay line holds the fallback's command, and there is
        no one-step prediction error to learn from."""
        self._hold_applied(self._past, command, own)
        if not own:
            self._previous = None

    def _pass_through(self, driver_request: float, rate: float | None = None) -> float:
        """The request, rate limited (at ``rate``, else the command's limit), with the delay
        line and the plan following it; nothing is learned across it (the disturbance
        estimate skips these steps)."""
        u = rate_limit(self._last, driver_request, rate or self.settings.torque_rate_limit,
                       self.context.sample_time)
        self._plan = np.full(self.settings.horizon, u)
        self._previous = None
        self._past.append(u)
        self._issued += 1
        self._last = u
        self._last_request = driver_request
        return u

    def _stalled(self, t: float, z0: np.ndarray, estimate: Estimate,
                 driver_request: float) -> bool:
        """A stalled tip-in (:mod:`torqueshape.controllers.stall`): the estimator takes the
        flank ahead as closed, and the QP carries on from there; where it cannot, the request
        at ``fault_rate`` until the drive flank is reached. Each stall is one fallback."""
        if not self._stall.stalled(driver_request, self._on_drive_flank(z0, estimate)):
            return self._stall.unresolved
        closed = self.estimator.assume_closed(t, 1.0)
        if closed is not None:
            self.estimate = closed
            self._stall.events.append(
                f"t = {t:.3f} s: tip-in stalled in the gap: the flank ahead taken as closed")
            return False
        self._stall.events.append(f"t = {t:.3f} s: tip-in stalled in the gap: safe shaping")
        self._stall.unresolved = True
        return True

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        estimate = self.observe(t, measurement)
        held = self._guarded(t, measurement, estimate, driver_request)
        if held is not None:
            return held
        return self._planned(estimate, driver_request)

    def _guarded(self, t: float, measurement: Measurement, estimate: Estimate,
                 driver_request: float) -> float | None:
        """The command of a period the guards hold (a slipping converter, a faulty sensor, a
        stalled tip-in: :meth:`_pass_through`), else None; a stall the estimator resolves
        leaves its new estimate in ``self.estimate``."""
        if self._slip.slipping(t, measurement):  # the model's locked clutch does not hold
            return self._pass_through(driver_request)
        if self._faults.degraded(t, estimate):  # a faulty sensor: the request, slowly
            return self._pass_through(driver_request, self.settings.fault_rate)
        if self._stalled(t, self.state(estimate), estimate, driver_request):
            return self._pass_through(driver_request, self.settings.fault_rate)
        return None

    def _set_modes(self, modes) -> None:
        """The schedule the command was solved on, and ``mode`` its first stage's."""
        self._modes = np.asarray(modes, float).ravel()
        self.mode = _MODE_NAMES[round(float(self._modes[0]))]

    def recorded_model(self, k: int) -> list[np.ndarray]:
        """The QP's model arguments at the k-th recorded step: the nominal model with the
        contact offsets it carried (``record``)."""
        model = list(self.problem.model)
        base = 2 * len(MODE_ORDER)
        for side, offset in zip(("positive", "negative"), self.recorded_offsets[k],
                                strict=True):
            model[base + MODE_ORDER.index(side)] = model[base + MODE_ORDER.index(side)] + offset
        return model

    def _planned(self, estimate: Estimate, driver_request: float) -> float:
        """One QP step on the estimator's state (``self.estimate``, the torque signal's
        offset from ``estimate``, the period's own)."""
        z0 = self.state(self.estimate)
        self.update_disturbance(z0)
        plan = np.concatenate([self._plan[1:], self._plan[-1:]])
        self._request_rates.append(abs(driver_request - self._last_request)
                                   / self.context.sample_time)
        ref = self.tracked_request(self.physical(self.reference(driver_request), estimate), z0)
        start_state = self.settled_state(z0, driver_request)
        self._last_request = driver_request
        self.last_inputs = (start_state, plan, ref, self._last)
        start = time.perf_counter()
        model = self.model_with_disturbance()
        commands, modes, solves = self._step(start_state, plan, ref, self._last, *model,
                                             self.problem.p)
        self._times.append(1e3 * (time.perf_counter() - start))
        commands = commands.ravel()
        u = float(commands[0])
        self._plan = commands
        self._previous = (z0, u)
        self._past.append(u)
        self._issued += 1
        self._last = u
        self._set_modes(modes)
        self.solves.append(round(float(solves.ravel()[0])))
        if self.record:
            k = 2 * len(MODE_ORDER)
            self.recorded.append((self.last_inputs, u))
            self.recorded_offsets.append(tuple(
                model[k + MODE_ORDER.index(side)] - self.problem.model[k + MODE_ORDER.index(side)]
                for side in ("positive", "negative")))
        return u


class OracleMpc(LinearMpc):
    """``mpc-oracle``: the same MPC on the plant's full true state (:class:`StateFeedback`) and
    the truck's own parameters — a reference row, not a controller a truck could run."""

    name = "mpc-oracle"
    reference_row = True

    def __init__(self, settings: MpcSettings | None = None, record: bool = False) -> None:
        super().__init__(settings, record, StateFeedback())

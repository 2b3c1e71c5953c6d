"""Simulation of the full-order plant: a fast fixed-step RK4 and a tight CVODES reference.

Fixed step: classic RK4, ``x_{j+1} = x_j + h/6·(k1 + 2k2 + 2k3 + k4)``, inputs held over each
sub-step (zero-order hold at the sub-step, sampled at its midpoint). Ten sub-steps are unrolled
into one block, JIT-compiled to C once (with common subexpressions shared); ``mapaccum`` loops
the block over a chunk, and CasADi's buffer interface binds the chunk to NumPy arrays, so a
whole trajectory is a handful of compiled calls with no conversion in between.

Step size. Default ``h = 0.5 ms``. The stiffest mode of the default truck (the final-drive
contact against the differential, abs(λ) ≈ 1.6e3 rad/s, 250 Hz) sits at h·abs(λ) ≈ 0.8, inside
RK4's stability limit (2.8 on the imaginary axis); :class:`Simulator` refuses a step with
h·abs(λ) > 2. ``tests/test_simulate.py`` holds the seed's tip-in through both backlashes to
CVODES (engine speed and every closure time). RK4's own damping of that mode, about
(h·abs(λ))⁶/144 per step, is small against the truck's physical damping at 0.5 ms; the
undamped energy-conservation check needs h ≤ 0.1 ms.

Reference: CVODES (BDF, Newton) with rtol = atol = 1e-10 (settable) on the same model and the
same piecewise-constant inputs, for checking the fast simulator.

Transport delay: the engine's request delay is applied here, outside the ODE. The demand that
reaches the lag at time t is ``request(t − τ)``, with ``τ = delay + crank_angle / ω_e``; when
the crank-angle part is non-zero, ω_e is frozen over each 10 ms chunk.

Two ways in: :meth:`Simulator.run` over a whole open-loop request trace, and
:meth:`Simulator.session` for a closed loop that advances one controller period at a time.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from torqueshape.core.errors import ParameterError
from torqueshape.core.jit import Buffered, compile_function
from torqueshape.core.settings import Settings, flag, integer, number, positive
from torqueshape.plant.model import DrivelineModel, model_for
from torqueshape.plant.modes import linearize
from torqueshape.plant.parameters import DrivelineParams, validate_gear
from torqueshape.plant.trace import BacklashEvent, Trace, detect_backlash_events

__all__ = [
    "RK4_BLOCK",
    "RK4_STABLE_PRODUCT",
    "PiecewiseLinear",
    "PlantSession",
    "SimulationSettings",
    "Simulator",
    "evaluate_outputs",
    "rk4_chunk",
    "stiffest_mode",
]

Signal = Callable[[np.ndarray], np.ndarray] | float


@dataclass(frozen=True)
class SimulationSettings(Settings):
    """Integration settings, validated at construction.

    ``step``: RK4 sub-step [s]. ``output_interval``: spacing of the stored trace [s], a whole
    multiple of ``step``. ``chunk``: sub-steps per compiled call in whole-trace runs. ``jit``:
    compile the RK4 chunk to C (falls back to CasADi's VM, with a warning, when no C compiler
    works).
    """

    group = "simulation"
    step: float = number(5e-4, 0.0, 1e-3, lo_open=True, doc="RK4 sub-step [s]")
    output_interval: float = positive(1e-3, "spacing of the stored trace [s]")
    chunk: int = integer(400, 1, 100_000, doc="sub-steps per compiled call [-]")
    jit: bool = flag(True, doc="compile the RK4 chunk to C")
    cvodes_tolerance: float = number(1e-10, 0.0, 1e-4, lo_open=True,
                                     doc="CVODES relative and absolute tolerance [-]")

    def check(self) -> None:
        ratio = self.output_interval / self.step
        if not (ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ParameterError("simulation.output_interval", self.output_interval,
                                 f"a whole multiple (≥ 1) of simulation.step = {self.step} s")

    @property
    def decimation(self) -> int:
        return round(self.output_interval / self.step)


class PiecewiseLinear:
    """A signal through ``[time, value]`` points, held constant before the first and after the last.

    Times must be non-decreasing (a repeated time makes a step); every value finite.
    """

    def __init__(self, points, name: str = "signal") -> None:
        arr = np.asarray(points, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
            raise ParameterError(name, points, "a list of [time_s, value] pairs")
        if not np.all(np.isfinite(arr)):
            raise ParameterError(name, points, "finite times and values")
        if np.any(np.diff(arr[:, 0]) < 0):
            raise ParameterError(name, points, "non-decreasing times")
        self.times, self.values = arr[:, 0].copy(), arr[:, 1].copy()

    def __call__(self, t):
        # np.interp with a repeated time gives the step, right-continuous at the step itself
        return np.interp(np.asarray(t, dtype=float), self.times, self.values)


def _as_signal(sig: Signal) -> Callable[[np.ndarray], np.ndarray]:
    if callable(sig):
        return sig
    value = float(sig)
    return lambda t: np.full(np.shape(t), value)


# Sub-steps unrolled into one compiled block: a call through mapaccum costs about as much as a
# whole RK4 step of this model, so the loop over blocks is what mapaccum runs.
RK4_BLOCK = 10


@functools.cache
def _rk4_block(model: DrivelineModel, n: int, jit: bool) -> ca.Function:
    """(x0, U[nu×n], p, h) -> (x_n, X[nx×n]): n RK4 sub-steps, unrolled."""
    x0 = ca.SX.sym("x", model.nx)
    U = ca.SX.sym("u", model.nu, n)
    p = ca.SX.sym("p", model.f.size1_in(2))
    h = ca.SX.sym("h")
    x, cols = x0, []
    for j in range(n):
        u = U[:, j]
        k1 = model.f(x, u, p)
        k2 = model.f(x + 0.5 * h * k1, u, p)
        k3 = model.f(x + 0.5 * h * k2, u, p)
        k4 = model.f(x + h * k3, u, p)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        cols.append(x)
    return compile_function(f"rk4_block{n}", [x0, U, p, h], [x, ca.horzcat(*cols)], jit)


@functools.cache
def rk4_chunk(model: DrivelineModel, n_steps: int, jit: bool = True) -> ca.Function:
    """``X = F(x0, U, p, h)``: n RK4 sub-steps, U is nu×n (one column per sub-step), X nx×n."""
    if n_steps % RK4_BLOCK == 0:
        block, n_blocks = _rk4_block(model, RK4_BLOCK, jit), n_steps // RK4_BLOCK
    else:
        block, n_blocks = _rk4_block(model, 1, jit), n_steps
    looped = block.mapaccum(f"rk4_loop_{n_steps}", n_blocks)
    x0 = ca.MX.sym("x0", model.nx)
    U = ca.MX.sym("U", model.nu, n_steps)
    p = ca.MX.sym("p", model.f.size1_in(2))
    h = ca.MX.sym("h")
    X = looped(x0, U, ca.repmat(p, 1, n_blocks), ca.repmat(h, 1, n_blocks))[1]
    return ca.Function(f"rk4_chunk_{n_steps}", [x0, U, p, h], [X], ["x0", "U", "p", "h"], ["X"])


_OUTPUT_BLOCK = 1000


@functools.cache
def _output_block(model: DrivelineModel, jit: bool) -> Buffered:
    ins = model.h.sx_in()
    h = compile_function("outputs", ins, model.h.call(ins), jit).map(_OUTPUT_BLOCK)
    X = ca.MX.sym("X", model.nx, _OUTPUT_BLOCK)
    U = ca.MX.sym("U", model.nu, _OUTPUT_BLOCK)
    p = ca.MX.sym("p", model.f.size1_in(2))
    fn = ca.Function("outputs_block", [X, U, p], [h(X, U, ca.repmat(p, 1, _OUTPUT_BLOCK))])
    return Buffered(fn)


def evaluate_outputs(model: DrivelineModel, X: np.ndarray, U: np.ndarray, p: np.ndarray,
                     jit: bool = True) -> np.ndarray:
    """``h(x, u, p)`` on every column of X, U; returns ny × n."""
    n = X.shape[1]
    F = _output_block(model, jit)
    out = []
    for k in range(0, n, _OUTPUT_BLOCK):
        xs, us = X[:, k : k + _OUTPUT_BLOCK], U[:, k : k + _OUTPUT_BLOCK]
        m = xs.shape[1]
        if m < _OUTPUT_BLOCK:  # pad the tail by repeating its last column
            xs = np.hstack([xs, np.repeat(xs[:, -1:], _OUTPUT_BLOCK - m, axis=1)])
            us = np.hstack([us, np.repeat(us[:, -1:], _OUTPUT_BLOCK - m, axis=1)])
        out.append(F(xs, us, p)[0][:, :m])
    return np.hstack(out)


def _cvodes_chunk(model: DrivelineModel, n_steps: int, h: float, tol: float) -> ca.Function:
    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u", model.nu)
    p = ca.SX.sym("p", model.f.size1_in(2))
    dae = {"x": x, "u": u, "p": p, "ode": model.f(x, u, p)}
    grid = [h * (k + 1) for k in range(n_steps)]
    opts = {"abstol": tol, "reltol": tol, "max_num_steps": 1_000_000}
    return ca.integrator("reference", "cvodes", dae, 0.0, grid, opts)


RK4_STABLE_PRODUCT = 2.0  # h·|λ|max allowed; RK4's limit is 2.8 on the imaginary axis


def stiffest_mode(model: DrivelineModel, p: np.ndarray) -> float:
    """Largest abs(eigenvalue) [rad/s] of the plant with every contact closed (its stiffest state).

    Evaluated at a synthetic state (speeds kinematically consistent at 200 rad/s, every flank
    just in contact), where the elastic structure alone sets the fast modes.
    """
    names = list(model.parameter_names)
    i_t, i_fd = p[names.index("gear_ratio")], p[names.index("final_drive_ratio")]
    r = p[names.index("rolling_radius")]
    x = np.zeros(model.nx)
    s = model.state_index
    w = 200.0
    for n in ("engine_speed", "turbine_speed", "gearset_speed"):
        x[s(n)] = w
    x[s("pinion_speed")] = w / i_t
    for n in ("differential_speed", "hub_speed_left", "hub_speed_right"):
        x[s(n)] = w / (i_t * i_fd)
    x[s("vehicle_speed")] = r * w / (i_t * i_fd)
    x[s("transmission_rel_angle")] = p[names.index("transmission_half_gap")] + 1e-3
    x[s("final_drive_rel_angle")] = p[names.index("final_drive_half_gap")] + 1e-3
    x[s("damper_deflection")] = p[names.index("damper_clearance")] + 1e-3
    u = np.array([0.0, 1e6, 0.0, 0.0])
    A, _ = linearize(model, x, u, p)
    return float(np.max(np.abs(np.linalg.eigvals(A))))


class _DelayLine:
    """Request history as a step function (value k holds from time k on)."""

    def __init__(self, t0: float, value: float) -> None:
        self.times = [t0]
        self.values = [float(value)]

    def record(self, t: float, value: float) -> None:
        if t < self.times[-1]:
            raise ValueError("request history must move forward in time")
        self.times.append(t)
        self.values.append(float(value))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        # bisect on the lists: a long closed loop must not copy its whole history every call
        out = np.empty(np.shape(t))
        for i, ti in enumerate(np.ravel(t)):
            out.flat[i] = self.values[max(bisect.bisect_right(self.times, ti) - 1, 0)]
        return out


@dataclass
class _Record:
    """Everything a run produced, at the full sub-step rate until turned into a Trace."""

    t: list[np.ndarray] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    request: list[np.ndarray] = field(default_factory=list)


class Simulator:
    """The full-order plant of one parameter set in one gear, ready to simulate."""

    def __init__(
        self,
        params: DrivelineParams,
        gear: int | str,
        settings: SimulationSettings | None = None,
    ) -> None:
        self.params = params
        self.gear = validate_gear(gear)
        self.settings = settings or SimulationSettings()
        self.model = model_for(params)
        self.p = self.model.parameters(params, self.gear)
        e = params.engine
        self._delay = e.delay
        self._crank = params.si.delay_crank_angle
        self._i_fd = params.final_drive.ratio
        self._b_tx = params.si.transmission_half_gap
        self._b_fd = params.si.final_drive_half_gap
        self.stiffest_mode = stiffest_mode(self.model, self.p)
        if self.settings.step * self.stiffest_mode > RK4_STABLE_PRODUCT:
            raise ParameterError(
                "step", self.settings.step,
                f"at most {RK4_STABLE_PRODUCT / self.stiffest_mode:.3g} s for this plant "
                f"(stiffest mode {self.stiffest_mode:.0f} rad/s)",
            )

    # ---- delay ---------------------------------------------------------------------------
    def delay_at(self, engine_speed: float) -> float:
        """Transport delay τ = delay + crank_angle/ω_e [s] at ``engine_speed`` [rad/s]."""
        if self._crank == 0.0:
            return self._delay
        return self._delay + self._crank / max(abs(engine_speed), 1.0)

    # ---- core ----------------------------------------------------------------------------
    def _integrate(self, x0: np.ndarray, U: np.ndarray, method: str) -> np.ndarray:
        n = U.shape[1]
        h = self.settings.step
        if method == "rk4":
            cache = self.__dict__.setdefault("_rk4_cache", {})
            if n not in cache:
                cache[n] = Buffered(rk4_chunk(self.model, n, self.settings.jit))
            return cache[n](x0, U, self.p, h)[0]
        if method == "cvodes":
            key = (n, h, self.settings.cvodes_tolerance)
            cache = self.__dict__.setdefault("_cv_cache", {})
            if key not in cache:
                cache[key] = _cvodes_chunk(self.model, n, h, self.settings.cvodes_tolerance)
            res = cache[key](x0=x0, u=U, p=self.p)
            return np.array(res["xf"])
        raise ParameterError("method", method, "'rk4' or 'cvodes'")

    def run(
        self,
        x0: np.ndarray,
        duration: float,
        request: Signal,
        *,
        tcc_capacity: Signal = 700.0,
        grade_percent: Signal = 0.0,
        wind_speed: Signal = 0.0,
        method: str = "rk4",
        t0: float = 0.0,
    ) -> Trace:
        """Open loop from ``x0`` over ``duration`` [s]; ``request`` is the torque request [N·m]
        before the engine's delay, a function of time (or a constant).

        Examples
        --------
        >>> from torqueshape.core.units import REFERENCE_ENGINE_SPEED
        >>> from torqueshape.plant.steady_state import solve_operating_point
        >>> params = DrivelineParams()
        >>> op = solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, 50.0)
        >>> sim = Simulator(params, 5, SimulationSettings(jit=False))
        >>> trace = sim.run(op.x, 0.2, 50.0)
        >>> round(float(trace.time[-1]), 3), trace.closures()
        (0.2, [])
        """
        if not (math.isfinite(duration) and duration > 0):
            raise ParameterError("duration", duration, "(0, inf) s")
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.shape != (self.model.nx,) or not np.all(np.isfinite(x0)):
            raise ParameterError("x0", "<array>", f"{self.model.nx} finite states")
        req, cap = _as_signal(request), _as_signal(tcc_capacity)
        grade, wind = _as_signal(grade_percent), _as_signal(wind_speed)
        h = self.settings.step
        n_total = round(duration / h)
        chunk = self.settings.chunk
        if self._crank != 0.0:
            chunk = max(1, round(0.01 / h))  # speed-dependent delay: freeze ω_e per 10 ms
        if method == "cvodes":
            chunk = min(n_total, 4000)
        rec = _Record()
        x = x0
        done = 0
        while done < n_total:
            n = min(chunk, n_total - done)
            # the tail runs as a full chunk and is cut, so one compiled length serves all runs
            n_run = chunk if method == "rk4" else n
            t_mid = t0 + (done + np.arange(n_run) + 0.5) * h
            tau = self.delay_at(x[self.model.state_index("engine_speed")])
            U = np.vstack([req(t_mid - tau), cap(t_mid), grade(t_mid), wind(t_mid)])
            X = self._integrate(x, U, method)[:, :n]
            U, t_mid = U[:, :n], t_mid[:n]
            rec.t.append(t0 + (done + np.arange(1, n + 1)) * h)
            rec.x.append(X)
            rec.u.append(U)
            rec.request.append(req(t_mid))
            x = X[:, -1]
            done += n
        w0 = x0[self.model.state_index("engine_speed")]
        x0_u = np.array([req(np.array([t0 - self.delay_at(w0)]))[0], cap(np.array([t0]))[0],
                         grade(np.array([t0]))[0], wind(np.array([t0]))[0]])
        return self._to_trace(x0, x0_u, float(req(np.array([t0]))[0]), t0, rec, method)

    def session(
        self,
        x0: np.ndarray,
        initial_request: float,
        *,
        tcc_capacity: float = 700.0,
        grade_percent: float = 0.0,
        wind_speed: float = 0.0,
        t0: float = 0.0,
    ) -> PlantSession:
        """A closed-loop session from the settled state ``x0`` with the request held before t0."""
        return PlantSession(self, x0, initial_request, tcc_capacity, grade_percent, wind_speed, t0)

    # ---- results -------------------------------------------------------------------------
    def _to_trace(
        self, x0: np.ndarray, u0: np.ndarray, req0: float, t0: float, rec: _Record, method: str
    ) -> Trace:
        m = self.model
        t_full = np.concatenate([[t0], *rec.t])
        X_full = np.hstack([x0[:, None], *rec.x])
        U_full = np.hstack([u0[:, None], *rec.u])
        R_full = np.concatenate([[req0], *rec.request])
        events = self._events(t_full, X_full)
        d = self.settings.decimation
        sel = np.arange(0, t_full.size, d)
        Y = evaluate_outputs(m, X_full[:, sel], U_full[:, sel], self.p, self.settings.jit)
        signals = {"torque_request": R_full[sel]}
        units = {"torque_request": "N·m"}
        for i, name in enumerate(m.output_names):
            signals[name] = Y[i]
            units[name] = m.output_units[name]
        signals["tcc_capacity"] = U_full[m.input_index("tcc_capacity"), sel]
        units["tcc_capacity"] = "N·m"
        info = {"method": method, "step_s": self.settings.step, "gear": self.gear,
                "final_state": X_full[:, -1].copy()}
        return Trace(time=t_full[sel], signals=signals, units=units, events=events, info=info)

    def _events(self, t: np.ndarray, X: np.ndarray) -> list[BacklashEvent]:
        m = self.model
        s = m.state_index
        tx_speed = X[s("turbine_speed")] - X[s("gearset_speed")]
        fd_speed = X[s("pinion_speed")] / self._i_fd - X[s("differential_speed")]
        ev = detect_backlash_events(t, X[s("transmission_rel_angle")], tx_speed, self._b_tx,
                                    "transmission")
        ev += detect_backlash_events(t, X[s("final_drive_rel_angle")], fd_speed, self._b_fd,
                                     "final_drive")
        ev.sort(key=lambda e: e.time)
        return ev


class PlantSession:
    """A plant advanced one controller period at a time (zero-order-hold request).

    ``advance(request, n_steps)`` holds ``request`` [N·m] from now for ``n_steps`` RK4
    sub-steps, through the engine's transport delay, and returns the state at the end.
    ``trace()`` gives everything so far as a :class:`Trace`.
    """

    def __init__(self, sim: Simulator, x0, initial_request, tcc, grade, wind, t0) -> None:
        self.sim = sim
        self.x = np.asarray(x0, dtype=float).ravel().copy()
        self.t = float(t0)
        self._t0 = float(t0)
        self._x0 = self.x.copy()
        self._history = _DelayLine(-math.inf, initial_request)
        self._req0 = float(initial_request)
        self._u_rest = np.array([tcc, grade, wind], dtype=float)
        self._rec = _Record()
        self._steps = 0

    def output(self) -> dict[str, float]:
        """Named outputs (SI) at the current state."""
        m = self.sim.model
        u = np.concatenate([[self._demand(np.array([self.t]))[0]], self._u_rest])
        y = np.array(m.h(self.x, u, self.sim.p)).ravel()
        return dict(zip(m.output_names, y, strict=False))

    def _demand(self, t: np.ndarray) -> np.ndarray:
        tau = self.sim.delay_at(self.x[self.sim.model.state_index("engine_speed")])
        return self._history(t - tau)

    def advance(self, request: float, n_steps: int) -> np.ndarray:
        if not math.isfinite(request):
            raise ParameterError("request", request, "a finite torque in N·m")
        h = self.sim.settings.step
        self._history.record(self.t, request)
        t_mid = self.t + (np.arange(n_steps) + 0.5) * h
        U = np.vstack([self._demand(t_mid), np.tile(self._u_rest[:, None], (1, n_steps))])
        X = self.sim._integrate(self.x, U, "rk4")
        self._rec.t.append(self.t + np.arange(1, n_steps + 1) * h)
        self._rec.x.append(X)
        self._rec.u.append(U)
        self._rec.request.append(np.full(n_steps, float(request)))
        self._steps += n_steps
        self.t = self._t0 + self._steps * h
        self.x = X[:, -1].copy()
        return self.x

    def last_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """(times [s], states, one column per sub-step) of the last ``advance``."""
        return self._rec.t[-1], self._rec.x[-1]

    def trace(self) -> Trace:
        u0 = np.concatenate([[self._req0], self._u_rest])
        return self.sim._to_trace(self._x0, u0, self._req0, self._t0, self._rec, "rk4")

"""Pre-loaded initial state: every speed kinematically consistent, every shaft at its steady torque.

For a gear, an engine speed, a delivered torque, a TCC capacity, road grade, wind and a contact
side, the driveline is in *quasi-steady* motion: all inertias accelerate together at the rate
``a`` the vehicle gets from that torque, so every twist rate is zero and each element carries
exactly the torque that accelerates what is downstream of it (plus losses and road load).
Unknowns: the twists, the acceleration ``a`` (or, for cruise, the delivered torque at a = 0);
equations: Newton's law per inertia with the kinematic accelerations, plus the closure of the
left/right loop (both half-shaft + tire paths join the differential to the road). Solved by
Newton (CasADi ``rootfinder``) from a guess on the requested flanks.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from torqueshape.core.errors import OperatingPointError, ParameterError
from torqueshape.plant.model import DrivelineModel, model_for
from torqueshape.plant.parameters import DrivelineParams, validate_gear

__all__ = [
    "OperatingPoint",
    "solve_operating_point",
]

Contact = Literal["positive", "negative"]

_TWISTS = (
    "damper_deflection",
    "transmission_rel_angle",
    "propshaft_twist",
    "final_drive_rel_angle",
    "driveshaft_twist_left",
    "driveshaft_twist_right",
    "tire_twist_left",
    "tire_twist_right",
)
# Speed states and their kinematic factor to the hub speed (ω = factor · v / r).
_SPEEDS = (
    "engine_speed",
    "turbine_speed",
    "gearset_speed",
    "pinion_speed",
    "differential_speed",
    "hub_speed_left",
    "hub_speed_right",
    "vehicle_speed",
)


@dataclass(frozen=True)
class OperatingPoint:
    """The quasi-steady point found: state ``x``, input ``u``, and the common acceleration."""

    x: np.ndarray
    u: np.ndarray
    acceleration: float  # vehicle, m/s²
    delivered_torque: float  # N·m


def _factors(i_t, i_fd, r) -> dict:
    """ω_state = factor · (v / r); vehicle speed itself has factor r (v = r · v/r)."""
    return {
        "engine_speed": i_t * i_fd,
        "turbine_speed": i_t * i_fd,
        "gearset_speed": i_t * i_fd,
        "pinion_speed": i_fd,
        "differential_speed": 1.0,
        "hub_speed_left": 1.0,
        "hub_speed_right": 1.0,
        "vehicle_speed": r,
    }


@functools.cache
def _residual(model: DrivelineModel, solve_torque: bool) -> ca.Function:
    """(G, dG/dz)(z, [v/r, a-or-T0, p, u_rest]), z = twists + (a or T0); G = 0 at the point."""
    nx = model.nx
    z = ca.SX.sym("z", len(_TWISTS) + 1)
    w_hub = ca.SX.sym("w_hub")
    given = ca.SX.sym("given")  # T0 when solving for a; a when solving for T0
    p = ca.SX.sym("p", model.f.size1_in(2))
    u_rest = ca.SX.sym("u_rest", model.nu - 1)  # tcc, grade, wind
    names = list(model.parameter_names)
    i_t, i_fd = p[names.index("gear_ratio")], p[names.index("final_drive_ratio")]
    r = p[names.index("rolling_radius")]
    fac = _factors(i_t, i_fd, r)
    if solve_torque:
        accel, torque = given, z[-1]
    else:
        accel, torque = z[-1], given
    x = [None] * nx
    for i, n in enumerate(_TWISTS):
        x[model.state_index(n)] = z[i]
    for n in _SPEEDS:
        x[model.state_index(n)] = fac[n] * w_hub
    x[model.state_index("delivered_torque")] = torque
    x[model.state_index("damper_hysteresis_torque")] = ca.SX(0)
    xv = ca.vertcat(*x)
    u = ca.vertcat(torque, u_rest)
    xdot = model.f(xv, u, p)
    res = [xdot[model.state_index(n)] - fac[n] * accel / r for n in _SPEEDS]
    loop = (z[_TWISTS.index("driveshaft_twist_left")] + z[_TWISTS.index("tire_twist_left")]) - (
        z[_TWISTS.index("driveshaft_twist_right")] + z[_TWISTS.index("tire_twist_right")]
    )
    res.append(loop)
    g = ca.vertcat(*res)
    args = ca.vertcat(w_hub, given, p, u_rest)
    return ca.Function("steady_residual", [z, args], [g, ca.jacobian(g, z)])


def _newton(fn: ca.Function, z0: np.ndarray, args: np.ndarray, tol: float = 1e-10,
            max_iter: int = 60) -> np.ndarray | None:
    """Damped Newton with backtracking; returns None (never loops forever) on failure.

    The residual is piecewise smooth (backlash, damper stop), so a full step can overshoot a
    kink; halving the step until the residual norm drops keeps it on the right piece.
    """
    z = z0.astype(float).copy()
    g, J = (np.array(v) for v in fn(z, args))
    g = g.ravel()
    norm = np.linalg.norm(g)
    for _ in range(max_iter):
        if not np.isfinite(norm):
            return None
        if norm < tol * (1.0 + np.abs(z).max()):
            return z
        try:
            dz = np.linalg.solve(J, -g)
        except np.linalg.LinAlgError:
            return None
        step = 1.0
        for _ in range(30):
            z_try = z + step * dz
            g_try, J_try = (np.array(v) for v in fn(z_try, args))
            g_try = g_try.ravel()
            n_try = np.linalg.norm(g_try)
            if np.isfinite(n_try) and n_try < norm * (1.0 - 1e-4 * step):
                break
            step *= 0.5
        else:
            return None
        z, g, J, norm = z_try, g_try, J_try, n_try
    return z if norm < 1e-8 * (1.0 + np.abs(z).max()) else None


def solve_operating_point(
    params: DrivelineParams,
    gear: int | str,
    engine_speed: float,
    delivered_torque: float | None = None,
    *,
    contact: Contact = "positive",
    tcc_capacity: float = 700.0,
    grade_percent: float = 0.0,
    wind_speed: float = 0.0,
) -> OperatingPoint:
    """Quasi-steady pre-loaded state at ``engine_speed`` [rad/s].

    Every speed is a fixed ratio of the hub's and every twist carries its share of the torque,
    so ẋ = 0 but for the common acceleration: f(x, u, p) = (ratio_i · a / r) on the speeds.

    Parameters
    ----------
    params : DrivelineParams
        The truck.
    gear : int or str
        1..10 or "R".
    engine_speed : float
        Engine speed at the point [rad/s].
    delivered_torque : float, optional
        Delivered engine torque [N·m]; the acceleration follows. None: the torque that holds
        the truck at constant speed (cruise) is solved for.
    contact : {"positive", "negative"}
        The flanks both lashes rest on.
    tcc_capacity, grade_percent, wind_speed : float
        Lock-up clutch capacity [N·m], road grade [%], head wind [m/s].

    Returns
    -------
    OperatingPoint
        The state ``x``, input ``u``, the acceleration [m/s²] and the delivered torque [N·m].

    Raises
    ------
    OperatingPointError
        The point cannot exist: torque against the contact side, the clutch slipping, the
        torque outside the engine's range.
    ParameterError
        A bad argument, named.

    Examples
    --------
    >>> from torqueshape.core.units import REFERENCE_ENGINE_SPEED
    >>> op = solve_operating_point(DrivelineParams(), 5, REFERENCE_ENGINE_SPEED, -10.0,
    ...                            contact="negative")
    >>> op.delivered_torque, op.acceleration < 0
    (-10.0, True)
    """
    gear = validate_gear(gear)
    _check_arguments(engine_speed, delivered_torque, contact, tcc_capacity, grade_percent,
                     wind_speed)
    if delivered_torque is not None:
        _check_engine_range(params, engine_speed, float(delivered_torque))
    model = model_for(params)
    p = model.parameters(params, gear)
    i_t = params.gear_ratio(gear)
    i_fd, r = params.final_drive.ratio, params.tire.rolling_radius
    w_hub = engine_speed / (i_t * i_fd)
    # "positive" contact: the flanks that positive engine torque loads; in reverse the
    # transmission output turns backwards, so those are the negative final-drive flanks.
    sign = 1.0 if contact == "positive" else -1.0
    sign_fd = sign * np.sign(i_t)
    b_tx = params.si.transmission_half_gap
    b_fd = params.si.final_drive_half_gap
    z0 = _initial_guess(sign * (b_tx + 1e-3), sign_fd * (b_fd + 1e-4))
    solve_torque = delivered_torque is None
    given = 0.0 if solve_torque else float(delivered_torque)
    u_rest = [tcc_capacity, grade_percent, wind_speed]
    fn, args = _residual(model, solve_torque), np.concatenate([[w_hub, given], p, u_rest])

    def fail() -> None:
        _explain_failure(fn, z0, args, len(p), solve_torque, given, contact, tcc_capacity, gear,
                         engine_speed)

    z = _newton(fn, z0, args)
    if z is None:
        fail()
    fac = _factors(i_t, i_fd, r)
    torque = z[-1] if solve_torque else given
    accel = given if solve_torque else z[-1]
    x = _state(model, z, fac, w_hub, torque)
    u = np.array([torque, *u_rest])
    xdot = np.array(model.f(x, u, p)).ravel()
    resid = [xdot[model.state_index(n)] - fac[n] * accel / r for n in _SPEEDS]
    if max(abs(v) for v in resid) > 1e-6 * (1.0 + abs(torque)):
        fail()
    _check_contact_and_clutch(model, x, xdot, ((sign, b_tx), (sign_fd, b_fd)), torque,
                              contact, tcc_capacity)
    _check_engine_range(params, engine_speed, torque)
    return OperatingPoint(x=x, u=u, acceleration=float(accel), delivered_torque=float(torque))


def _initial_guess(transmission_angle: float, final_drive_angle: float) -> np.ndarray:
    """Newton's start: every twist 0 but the two lashes just past their flanks."""
    z0 = np.zeros(len(_TWISTS) + 1)
    z0[_TWISTS.index("transmission_rel_angle")] = transmission_angle
    z0[_TWISTS.index("final_drive_rel_angle")] = final_drive_angle
    return z0


def _check_arguments(engine_speed: float, delivered_torque: float | None, contact: str,
                     tcc_capacity: float, grade_percent: float, wind_speed: float) -> None:
    """Each argument finite and in range, or a ParameterError naming it."""
    if contact not in ("positive", "negative"):
        raise ParameterError("contact", contact, "'positive' or 'negative'")
    for name, val in (("engine_speed", engine_speed), ("tcc_capacity", tcc_capacity),
                      ("grade_percent", grade_percent), ("wind_speed", wind_speed)):
        if not np.isfinite(val):
            raise ParameterError(name, val, "a finite number")
    if not engine_speed > 0:
        raise ParameterError("engine_speed", engine_speed, "(0, inf) rad/s")
    if tcc_capacity < 0:
        raise ParameterError("tcc_capacity", tcc_capacity, "[0, inf) N·m")
    if delivered_torque is not None and not np.isfinite(delivered_torque):
        raise ParameterError("delivered_torque", delivered_torque, "a finite number")


def _check_contact_and_clutch(model, x: np.ndarray, xdot: np.ndarray, flanks, torque: float,
                              contact: str, tcc_capacity: float) -> None:
    """Both lashes on the requested flanks (``flanks``: (side, half gap) of the transmission
    and of the final drive), and the lock-up clutch not slipping; else OperatingPointError."""
    (sign, b_tx), (sign_fd, b_fd) = flanks
    if (sign * x[model.state_index("transmission_rel_angle")] <= b_tx
            or sign_fd * x[model.state_index("final_drive_rel_angle")] <= b_fd):
        raise OperatingPointError(
            f"the steady torque at {torque:.2f} N·m delivered loads the driveline against the "
            f"requested '{contact}' contact: choose the other contact side or another torque"
        )
    if abs(xdot[model.state_index("damper_deflection")]) > 1e-9:
        raise OperatingPointError(
            f"the lock-up clutch slips at this point (capacity {tcc_capacity} N·m is too low)"
        )


def _state(model, z: np.ndarray, fac: dict[str, float], w_hub: float,
           torque: float) -> np.ndarray:
    """The full state from Newton's twists, every speed a fixed ratio of the hub's."""
    x = np.zeros(model.nx)
    for i, n in enumerate(_TWISTS):
        x[model.state_index(n)] = z[i]
    for n in _SPEEDS:
        x[model.state_index(n)] = fac[n] * w_hub
    x[model.state_index("delivered_torque")] = torque
    return x


def _explain_failure(fn, z0, args, n_p, solve_torque, given, contact, tcc_capacity, gear,
                     engine_speed) -> None:
    """Newton found no point: say why (wrong flank, slipping clutch, or neither) and raise."""
    flipped = z0.copy()
    flipped[:-1] *= -1.0
    if _newton(fn, flipped, args) is not None:
        what = "the cruise torque" if solve_torque else f"a delivered torque of {given} N·m"
        raise OperatingPointError(
            f"{what} loads the driveline against the requested '{contact}' contact: choose "
            "the other contact side or another torque")
    locked_args = args.copy()
    locked_args[2 + n_p] = 1e9  # the same point with an unslippable clutch
    if _newton(fn, z0, locked_args) is not None:
        raise OperatingPointError(
            f"the lock-up clutch slips at this point: capacity {tcc_capacity} N·m is below the "
            "torque it must carry (an open or slipping converter has no such steady state: "
            "raise tcc capacity)")
    raise OperatingPointError(
        f"no quasi-steady state at gear {gear}, {engine_speed:.1f} rad/s, "
        f"{'cruise' if solve_torque else f'{given} N·m'}, '{contact}' contact "
        "(Newton did not converge)")


def _check_engine_range(params: DrivelineParams, engine_speed: float, torque: float) -> None:
    lo = params.engine.motoring_torque
    hi = params.si.full_load_torque_at(engine_speed)
    if not lo - 1e-9 <= torque <= hi + 1e-9:
        raise OperatingPointError(
            f"delivered torque {torque:.2f} N·m is outside the engine's range [{lo}, {hi:.1f}] N·m"
        )

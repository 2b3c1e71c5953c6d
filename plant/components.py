"""Driveline component laws, each a small function of its arguments.

Every function works on Python floats, NumPy arrays and CasADi symbols (SX/MX/DM) alike, so the
same code serves simulation, linearization and optimization. Torques in N·m, angles in rad,
speeds in rad/s. Sign convention: a positive relative angle/speed across an element means the
input side leads, and a positive torque drives the output side forward.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "backlash_position",
    "converter_torques",
    "dahl_hysteresis_rate",
    "dead_zone",
    "elastic_backlash",
    "elastic_backlash_energy",
    "engine_torque_rate",
    "full_load_torque",
    "lockup_clutch",
    "road_load_force",
    "smooth_sign",
    "spring_damper",
]

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


class _NumpyOps:
    fmax = staticmethod(np.maximum)
    fmin = staticmethod(np.minimum)
    tanh = staticmethod(np.tanh)
    fabs = staticmethod(np.abs)
    sqrt = staticmethod(np.sqrt)


class _CasadiOps:
    fmax = staticmethod(ca.fmax)
    fmin = staticmethod(ca.fmin)
    tanh = staticmethod(ca.tanh)
    fabs = staticmethod(ca.fabs)
    sqrt = staticmethod(ca.sqrt)


def _ops(*args: Any) -> type:
    """CasADi's functions if any argument is a CasADi value, else NumPy's.

    A law passes exactly the arguments that reach one of these functions; the others only meet
    ``+ − × ÷``, which works on either type.
    """
    return _CasadiOps if any(isinstance(a, _CASADI_TYPES) for a in args) else _NumpyOps


def _scalar_back(result: Any, *args: Any) -> Any:
    """Plain floats in, plain float out (NumPy would hand back a 0-d float64)."""
    if all(isinstance(a, (int, float)) for a in args):
        return float(result)
    return result


def dead_zone(rel_angle: Any, half_gap: Any) -> Any:
    """Penetration past the flanks: δ = φ − clip(φ, −b, b) [rad]; 0 inside the gap."""
    op = _ops(rel_angle, half_gap)
    return rel_angle - op.fmin(op.fmax(rel_angle, -half_gap), half_gap)


def backlash_position(rel_angle: Any, half_gap: Any) -> Any:
    """Position inside the gap, clip(φ, −b, b) [rad]: ±b in contact, as the seed's plots show."""
    op = _ops(rel_angle, half_gap)
    return op.fmin(op.fmax(rel_angle, -half_gap), half_gap)


def elastic_backlash(
    rel_angle: Any, rel_speed: Any, half_gap: Any, stiffness: Any, damping: Any
) -> Any:
    """Torque through an elastic dead zone (Modelica ``ElastoBacklash``, non-sticking) [N·m].

    With φ the relative angle, ω its rate, b the half gap, τc = k·(φ ∓ b), τd = d·ω::

        |φ| ≤ b : τ = 0
        φ >  b  : τ = max(0, τc + min(τc, τd))
        φ < −b  : τ = min(0, τc + max(τc, τd))

    Exactly zero in the gap, continuous at contact onset (τ → 0 as φ → ±b), and the damping
    part never exceeds the spring part, so a separating contact never pulls the flanks
    together (the plain law k·(φ ∓ b) + d·ω does). The two branches are added: each is zero
    when the other is active, which keeps the law branch-free for CasADi.
    """
    op = _ops(rel_angle, rel_speed, half_gap, stiffness, damping)
    delta = dead_zone(rel_angle, half_gap)
    tau_d = damping * rel_speed
    tau_c_pos = stiffness * op.fmax(delta, 0.0)
    tau_c_neg = stiffness * op.fmin(delta, 0.0)
    positive = op.fmax(0.0, tau_c_pos + op.fmin(tau_c_pos, tau_d))
    negative = op.fmin(0.0, tau_c_neg + op.fmax(tau_c_neg, tau_d))
    return _scalar_back(positive + negative, rel_angle, rel_speed, half_gap, stiffness, damping)


def elastic_backlash_energy(rel_angle: Any, half_gap: Any, stiffness: Any) -> Any:
    """Elastic energy stored in the contact, ½·k·δ² [J]."""
    delta = dead_zone(rel_angle, half_gap)
    return _scalar_back(0.5 * stiffness * delta**2, rel_angle, half_gap, stiffness)


def spring_damper(twist: Any, twist_rate: Any, stiffness: Any, damping: Any) -> Any:
    """Damped torsional flexibility T = k·Δθ + c·Δω [N·m] (seed eqs. 12, 16, 17)."""
    return stiffness * twist + damping * twist_rate


def engine_torque_rate(
    delivered: Any, demand: Any, time_constant: Any, lower: Any, upper: Any
) -> Any:
    """First-order engine lag, dT/dt = (sat(T_dem, T_motor, T_full) − T) / τ [N·m/s] (seed eq. 1).

    ``demand`` is the request after the transport delay; saturating the lag's input keeps the
    delivered torque inside [motoring, full load] whenever it starts there.
    """
    op = _ops(demand, lower, upper)
    target = op.fmin(op.fmax(demand, lower), upper)
    return (target - delivered) / time_constant


def full_load_torque(engine_speed: Any, speed_points: Any, torque_points: Any) -> Any:
    """Full-load torque [N·m] at ``engine_speed`` [rad/s], piecewise linear, held at the ends."""
    if isinstance(engine_speed, _CASADI_TYPES) or isinstance(speed_points, _CASADI_TYPES):
        s = ca.fmin(ca.fmax(engine_speed, speed_points[0]), speed_points[-1])
        return ca.pw_lin(s, speed_points, torque_points)
    return np.interp(engine_speed, np.asarray(speed_points), np.asarray(torque_points))


def converter_torques(
    impeller_speed: Any,
    turbine_speed: Any,
    pump_coefficient: Any,
    stall_torque_ratio: Any,
    coupling_speed_ratio: Any,
) -> tuple[Any, Any]:
    """Open-converter torques (impeller T_p, turbine T_t) [N·m] (seed eqs. 3-5).

    T_p = κ·(ω_p·abs(ω_p) − ω_t·abs(ω_t)), i.e. (N_p/K)² with K(SR) = K_stall/sqrt(1 − SR²): zero at
    SR = 1, reversing in overrun (SR > 1), defined at standstill. κ = 1/K_stall² in SI.
    TR falls linearly from TR_stall at SR = 0 to 1 at the coupling point, then stays 1:
    T_t = TR·T_p, with SR = ω_t/ω_p computed on a floored abs(ω_p) so standstill stays finite.
    """
    op = _ops(impeller_speed, turbine_speed, coupling_speed_ratio)
    t_p = pump_coefficient * (
        impeller_speed * op.fabs(impeller_speed) - turbine_speed * op.fabs(turbine_speed)
    )
    speed_ratio = turbine_speed / op.fmax(op.fabs(impeller_speed), 1.0)
    speed_ratio = op.fmin(op.fmax(speed_ratio, 0.0), coupling_speed_ratio)
    torque_ratio = stall_torque_ratio - (stall_torque_ratio - 1.0) * (
        speed_ratio / coupling_speed_ratio
    )
    return t_p, torque_ratio * t_p


def dahl_hysteresis_rate(torque: Any, twist_rate: Any, stiffness: Any, max_torque: Any) -> Any:
    """Dahl friction hysteresis dH/dt = σ·ω − σ·abs(ω)·H/H_max [N·m/s] (clutch damper, Fig. 2.9).

    H stays in [−H_max, H_max] and traces a loop against the twist whose slope at reversal is
    σ: the friction of the damper springs on their seats. σ = 0 switches it off.
    """
    op = _ops(twist_rate, max_torque)
    return stiffness * twist_rate - stiffness * op.fabs(twist_rate) * torque / op.fmax(
        max_torque, 1e-9
    )


def lockup_clutch(
    slip_speed: Any, spring_torque: Any, damping: Any, capacity: Any
) -> tuple[Any, Any]:
    """Lock-up clutch in series with the damper (massless clutch disc): (T_clutch, dφ/dt).

    The disc sits between the friction interface (capacity C ≥ 0) and the damper whose elastic
    + friction torque is S and viscous rate c. If locked the disc moves with the engine, so the
    damper torque would be T_lock = S + c·ω_slip. The clutch passes T = clip(T_lock, −C, C),
    and the disc (hence the damper deflection φ) moves so that S + c·dφ/dt = T::

        dφ/dt = ω_slip − (T_lock − T)/c

    Locked (abs(T_lock) ≤ C): dφ/dt = ω_slip exactly, whatever c. Slipping: T = ±C.
    One continuous law for locked, slipping and open (C = 0); c is floored for the slip branch.
    """
    op = _ops(slip_speed, spring_torque, damping, capacity)
    t_lock = spring_torque + damping * slip_speed
    t = op.fmin(op.fmax(t_lock, -capacity), capacity)
    return t, slip_speed - (t_lock - t) / op.fmax(damping, 1e-3)


def road_load_force(
    speed: Any,
    mass: Any,
    gravity: Any,
    rolling: Any,
    rolling_quadratic: Any,
    air_density: Any,
    frontal_area: Any,
    drag_coefficient: Any,
    grade_percent: Any,
    wind_speed: Any,
) -> Any:
    """Road load F = F_RR + F_DR + F_GR [N] (seed eqs. 18-20), positive against forward motion.

    F_RR = m·g·cos α·(a + b·v²)·σ(v), σ(v) = v/sqrt(v² + v0²), v0 = 0.1 m/s (smoothed sign:
    no push at standstill), F_DR = ½·ρ·A·Cd·v_air·abs(v_air) with v_air = v + v_wind (head wind
    positive), F_GR = m·g·sin α with α = atan(grade/100) (uphill positive). sin α and cos α are
    written algebraically (g/sqrt(1 + g²), 1/sqrt(1 + g²)): exact, and far cheaper to evaluate
    than the trigonometric functions inside an integrator.
    """
    op = _ops(speed, grade_percent, wind_speed)
    slope = grade_percent / 100.0
    secant = op.sqrt(1.0 + slope**2)
    cos_a, sin_a = 1.0 / secant, slope / secant
    rolling_force = (
        mass * gravity * cos_a * (rolling + rolling_quadratic * speed**2) * smooth_sign(speed, 0.1)
    )
    v_air = speed + wind_speed
    drag = 0.5 * air_density * frontal_area * drag_coefficient * v_air * op.fabs(v_air)
    return rolling_force + drag + mass * gravity * sin_a


def smooth_sign(value: Any, scale: Any) -> Any:
    """σ(x) = x / sqrt(x² + s²): a smooth sign, ±1 for abs(x) ≫ s, slope 1/s at 0."""
    op = _ops(value, scale)
    return value / op.sqrt(value**2 + scale**2)

"""Tip-in: the push into the transmission's gap, checked on a model of the crossing.

The crossing (95–130 ms) is shorter than the pipeline (delay + lag, 130 ms), and the motoring
torque can barely brake the engine side, so the transmission's landing is decided by the
commands issued before the gap opens. This module predicts it, from production sensors and the
reduced model, and finds the fastest push that lands soft enough.

Crossing model (engine-side frame, SI), stepped at ``step`` seconds:

- the delivered torque is the first-order lag τ of the commands in arrival order (the delay
  line first): T_d ← T_d + (c − T_d)·(1 − e^{−h/τ});
- in contact (the start flank loaded) the lumped two-inertia shaft (k, c, J₁, J₂), with the
  road torque T_road held: ẏ = (T_d − k·θ − c·y)/J₁ − (k·θ + c·y − T_road)/J₂, θ̇ = y; the
  transmission opens when the shaft torque k·θ + c·y reaches zero;
- in the gap the engine side J_tx alone, ẏ = T_d/J_tx + T_road/J₂ (the wheels keep slowing
  down), while the output side rings freely from the motion it had at the opening:
  r(s) = e^{−σs}·(r₀·cos ω s + (ṙ₀ + σ·r₀)/ω·sin ω s), r₀ = y, ṙ₀ = ẏ there, with ω, σ the
  plant's ring (:func:`torqueshape.plant.modes.transmission_open_ring`);
- the gap closes when ∫(y − r) ds reaches its width 2·b_tx; the landing is y − r there;
- the final drive's push (the PID's pre-push) starts, as the PID starts it, the period after
  a sample finds the flank within ``pre_push``·y·(delay + lag), and ramps at the torque-rate
  limit to hold + its push torque.

Against the full plant, driven by the PID's own commands, the prediction lands within
0.15 rad/s (engine side) and 4 ms of the crossing in 3rd, 5th and 8th gear, and predicts
`none`'s landing (the pedal alone) within 1% (tests/test_pid_plan.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "CrossingModel",
    "Plan",
    "pedal_landing",
    "plan_push",
    "predict_landing",
]


@dataclass(frozen=True)
class CrossingModel:
    sample_time: float  # s, the controller's period
    delay_steps: int  # the engine's delay in periods
    time_constant: float  # τ [s]
    stiffness: float  # k [N·m/rad], lumped
    damping: float  # c [N·m·s/rad], lumped
    inertia_engine: float  # J₁ [kg·m²], lumped engine side
    inertia_wheel: float  # J₂ [kg·m²]
    inertia_gap: float  # J_tx [kg·m²], what moves alone in the transmission's gap
    gap: float  # 2·b_tx [rad]
    ring_frequency: float  # ω [rad/s], damped
    ring_decay: float  # σ [1/s]
    pre_push: float  # the PID's pre-push fraction of the pipeline travel
    rate_step: float  # N·m per period, the torque-rate limit
    motoring: float  # N·m
    full_load: float  # N·m
    step: float = 0.001  # s
    horizon: float = 0.4  # s

    @property
    def pipeline_time(self) -> float:
        return self.delay_steps * self.sample_time + self.time_constant

    def contact_twist(self, delivered: float, road: float) -> float:
        """θ of the loaded shaft when the whole driveline accelerates together under T_d."""
        a = (delivered - road) / (self.inertia_engine + self.inertia_wheel)
        return (delivered - self.inertia_engine * a) / self.stiffness


def predict_landing(m: CrossingModel, arrivals: list[float], delivered: float, theta: float,
                    y: float, road: float, pre_push_level: float | None = None
                    ) -> tuple[float | None, float | None]:
    """(landing speed [rad/s], time from now [s]) at the transmission's far flank, or
    (None, None) if it is not reached within the horizon. ``arrivals``: the commands in the
    order they arrive, one per period (the delay line first); past its end the last is held,
    or, once the final drive's push is due, ramped to ``pre_push_level``."""
    h, T = m.step, m.sample_time
    lag = 1.0 - math.exp(-h / m.time_constant)
    k, c, j1, j2, jg = m.stiffness, m.damping, m.inertia_engine, m.inertia_wheel, m.inertia_gap
    w, sig = m.ring_frequency, m.ring_decay
    arr = list(arrivals)
    torque = delivered
    opened, s_open, r0, rd0, x = False, 0.0, 0.0, 0.0, 0.0
    push_from = None  # arrival index from which the final drive's push arrives
    per = max(1, round(T / h))  # sub-steps per period: the PID checks its trigger at its samples
    for i in range(int(m.horizon / h)):
        t = i * h
        n = int(t / T + 1e-9)
        while n >= len(arr):
            last = arr[-1]
            if pre_push_level is not None and push_from is not None and len(arr) >= push_from:
                last = min(last + m.rate_step, pre_push_level)
            arr.append(min(max(last, m.motoring), m.full_load))
        torque += (arr[n] - torque) * lag
        if not opened:
            shaft = k * theta + c * y
            ydot = (torque - shaft) / j1 - (shaft - road) / j2
            y += h * ydot
            theta += h * y
            if k * theta + c * y >= 0.0:
                opened, s_open, r0, rd0 = True, t, y, ydot
            continue
        y += h * (torque / jg + road / j2)
        s = t - s_open
        r = math.exp(-sig * s) * (r0 * math.cos(w * s) + (rd0 + sig * r0) / w * math.sin(w * s))
        x += h * (y - r)
        if (push_from is None and i % per == 0
                and m.gap - x <= m.pre_push * max(y, 0.0) * m.pipeline_time):
            push_from = n + 1 + m.delay_steps  # issued next period, arriving a delay later
        if x >= m.gap:
            return y - r, t
    return None, None


def pedal_landing(m: CrossingModel, request: float, rate: float, delivered: float,
                  theta: float, y: float, road: float) -> float | None:
    """The landing the pedal alone would give (`none`): the request at its present rate,
    extrapolated back over the delay line and forward over the horizon, within the torque
    range."""
    n = int(m.horizon / m.sample_time) + m.delay_steps + 1
    arrivals = [min(max(request + rate * (k - m.delay_steps) * m.sample_time, m.motoring),
                    m.full_load) for k in range(n)]
    land, _ = predict_landing(m, arrivals, delivered, theta, y, road)
    return land


@dataclass(frozen=True)
class Plan:
    commands: list[float]  # from now on, one per period
    pulse_periods: int
    push: float  # N·m above hold
    brake_periods: int
    landing: float  # rad/s, predicted
    time_to_close: float  # s, predicted


def plan_push(m: CrossingModel, pipeline: list[float], last: float, hold: float,
              pre_push_level: float, delivered: float, theta: float, y: float, road: float,
              target: float, pulse_periods: int = 2) -> Plan | None:
    """The push that closes the transmission's gap soonest with a predicted landing of at
    most ``target``: hold + P for ``pulse_periods``, the motoring torque for B periods, then
    hold (P = 30 … 150 N·m, B = 0 … 9), each rate limited. None if no such push lands soft
    enough within the horizon."""
    best: Plan | None = None
    for push in range(30, 151, 10):
        for brake in range(10):
            commands, c = [], last
            for k in range(pulse_periods + brake + 3):
                goal = hold + push if k < pulse_periods else (
                    m.motoring if k < pulse_periods + brake else hold)
                c = min(max(goal, c - m.rate_step, m.motoring), c + m.rate_step, m.full_load)
                commands.append(c)
            land, t_close = predict_landing(m, list(pipeline) + commands, delivered, theta, y,
                                            road, pre_push_level)
            if land is None or land > target:
                continue
            if best is None or t_close < best.time_to_close:
                best = Plan(commands, pulse_periods, float(push), brake, land, t_close)
    return best

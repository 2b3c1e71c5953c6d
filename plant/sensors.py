"""The powertrain controller's sensors: what a 10R80 F-150's engine and transmission controllers
measure, modelled from the plant's states at every integration sub-step.

- **Speeds from tooth wheels.** A wheel of N equally spaced teeth (less ``missing`` ones: the
  crank's 60-2 gap) on a shaft of angle θ(t) = ∫ω dt gives an edge each time θ passes
  m·2π/N (the missing teeth give none). The edge times are latched by a timer of
  resolution Δ (``floor(t/Δ)·Δ``). At a sample time t the controller computes, as an ECU
  does, ω̂ = (θ_e,last − θ_e,last−n)/(t_e,last − t_e,last−n) over the last n edges, the angle
  known from the tooth count (a gap counts its missing teeth). So ω̂ is a mean over the last
  n edges' time: late by about half of it, quantized by Δ/t_span, and 0 when fewer than
  n + 1 edges came in the last ``timeout_s`` (a shaft at rest).
  Wheels: the crank (60-2, engine speed), the turbine and output speed sensors, and the four
  ABS tone rings (the rear hubs' speeds stand for the axle; the fronts roll free at the
  vehicle speed).
- **The ABS wheel speeds come over the vehicle bus.** The ABS module computes them as above
  and sends every ``bus_period_s``; the powertrain controller uses the last message that has
  arrived, ``bus_latency_s`` after it was sent.
- **The delivered-torque signal** is the ECU's model of its own torque, not a measurement:
  T̂(t) = (1 + g)·T(t − τ_s) + b + w, w ~ N(0, σ²) drawn per sample from the run's seeded
  generator (so bit-for-bit repeatable).

``SensorSettings()`` (``kind = "ideal"``) returns the exact states at the sample instant (the
reference rows and the metric tests); ``SensorSettings.production()`` applies every model
above with the defaults documented on each field (``docs/estimation.md`` gives their
sources).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from torqueshape.core.settings import Settings, choice, integer, number

__all__ = ["AbsRing", "CrankWheel", "OutputWheel", "SensorFaults", "SensorSettings", "SensorSuite",
           "ToothWheel", "TorqueSignal", "TurbineWheel", "speed_from_edges", "tooth_edges"]


def _teeth(default: int) -> int:
    return integer(default, 1, 1000, doc="tooth pitches per revolution (missing ones included)")


@dataclass(frozen=True)
class ToothWheel(Settings):
    """One tooth wheel and the speed the controller computes from it."""

    group = "sensors.wheel"
    teeth: int = _teeth(60)
    missing: int = integer(0, 0, 10, doc="teeth left out (the crank's reference gap)")
    edges: int = integer(6, 1, 200, doc="edges the speed is averaged over")
    timer_resolution_s: float = number(1e-6, 0.0, 1e-3, doc="edge time-stamp resolution [s]")
    timeout_s: float = number(0.2, 0.0, 10.0, lo_open=True,
                               doc="no edges for this long: the speed reads 0 [s]")

    def check(self) -> None:
        from torqueshape.core.errors import ParameterError

        if self.missing >= self.teeth:
            raise ParameterError(self._name("missing"), self.missing,
                                 f"fewer than teeth = {self.teeth}")


@dataclass(frozen=True)
class CrankWheel(ToothWheel):
    """The crank's 60-2 wheel (engine speed)."""

    group = "sensors.crank"
    missing: int = integer(2, 0, 10, doc="teeth left out (the reference gap)")


@dataclass(frozen=True)
class TurbineWheel(ToothWheel):
    """The turbine (input) speed sensor's wheel."""

    group = "sensors.turbine"
    teeth: int = _teeth(30)


@dataclass(frozen=True)
class OutputWheel(ToothWheel):
    """The output speed sensor's wheel."""

    group = "sensors.output"
    teeth: int = _teeth(30)


@dataclass(frozen=True)
class AbsRing(ToothWheel):
    """An ABS tone ring at a wheel hub."""

    group = "sensors.abs_ring"
    teeth: int = _teeth(48)
    edges: int = integer(8, 1, 200, doc="edges the speed is averaged over")


@dataclass(frozen=True)
class TorqueSignal(Settings):
    """The ECU's delivered-torque signal: T̂ = (1 + gain_error)·T(t − delay) + bias + noise."""

    group = "sensors.torque"
    bias_nm: float = number(0.0, -100.0, 100.0, doc="offset [N·m]")
    gain_error: float = number(0.0, -0.5, 0.5, doc="relative gain error")
    delay_s: float = number(0.02, 0.0, 0.5, doc="signal delay [s]")
    noise_nm: float = number(1.0, 0.0, 100.0, doc="white noise per sample, 1 σ [N·m]")


@dataclass(frozen=True)
class SensorFaults(Settings):
    """Injected faults (``[sensors.faults]``), for testing what a controller does with them:
    from ``wheel_at_s`` the left rear wheel speed reads NaN, drops to 0 or freezes at its last
    value; from ``torque_jump_at_s`` the torque signal reads ``torque_jump_nm`` more."""

    group = "sensors.faults"
    wheel: str = choice("none", ("none", "nan", "dropout", "freeze"),
                        doc="what happens to the left rear wheel speed")
    wheel_at_s: float = number(0.0, 0.0, 600.0, doc="from this time [s]")
    torque_jump_nm: float = number(0.0, -1000.0, 1000.0, doc="a step in the torque signal [N·m]")
    torque_jump_at_s: float = number(0.0, 0.0, 600.0, doc="from this time [s]")

    def apply(self, now: float, out: dict[str, float], frozen: dict[str, float]) -> None:
        """Change the sample ``out`` in place; ``frozen`` keeps the value a frozen wheel holds."""
        if self.wheel != "none" and now >= self.wheel_at_s - 1e-12:
            key = "wheel_speed_left"
            if self.wheel == "nan":
                out[key] = math.nan
            elif self.wheel == "dropout":
                out[key] = 0.0
            else:
                out[key] = frozen.setdefault(key, out[key])
        if self.torque_jump_nm and now >= self.torque_jump_at_s - 1e-12:
            out["delivered_torque"] += self.torque_jump_nm


@dataclass(frozen=True)
class SensorSettings(Settings):
    """Which sensors a controller sees; ``ideal``: the exact states at the sample instant."""

    group = "sensors"
    kind: str = choice("ideal", ("ideal", "production"),
                       doc="ideal: exact states; production: the models of the module")
    seed: int = integer(0, 0, 2**32 - 1, doc="the torque signal's noise generator")
    crank: ToothWheel = field(default_factory=CrankWheel)
    turbine: ToothWheel = field(default_factory=TurbineWheel)
    output: ToothWheel = field(default_factory=OutputWheel)
    abs_ring: ToothWheel = field(default_factory=AbsRing)
    bus_period_s: float = number(0.02, 0.0, 1.0, lo_open=True,
                                  doc="ABS wheel-speed message period [s]")
    bus_latency_s: float = number(0.01, 0.0, 1.0,
                                   doc="from the ABS module to the controller [s]")
    torque: TorqueSignal = field(default_factory=TorqueSignal)
    faults: SensorFaults = field(default_factory=SensorFaults)

    @classmethod
    def ideal(cls) -> SensorSettings:
        return cls(kind="ideal")

    @classmethod
    def production(cls) -> SensorSettings:
        return cls(kind="production")


def tooth_edges(time: np.ndarray, angle: np.ndarray, wheel: ToothWheel,
                first_index: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(edge times [s], edge indices) where the angle ``angle`` [rad], sampled on ``time``
    and non-decreasing, passes m·2π/N, linearly interpolated and latched by the timer; the
    missing teeth (the last ``missing`` of each revolution) give no edge. Index m counts
    pitches from θ = 0, so a gap's span is known from the index difference."""
    pitch = 2.0 * math.pi / wheel.teeth
    lo = math.floor(angle[0] / pitch) + 1
    hi = math.floor(angle[-1] / pitch)
    if hi < lo:
        return np.empty(0), np.empty(0, dtype=int)
    m = np.arange(max(lo, first_index), hi + 1)
    keep = (m % wheel.teeth) < wheel.teeth - wheel.missing
    m = m[keep]
    t = np.interp(m * pitch, angle, time)
    if wheel.timer_resolution_s > 0:
        t = np.floor(t / wheel.timer_resolution_s + 1e-9) * wheel.timer_resolution_s
    return t, m


def speed_from_edges(t_edges: np.ndarray, m_edges: np.ndarray, now: float,
                     wheel: ToothWheel) -> float:
    """ω̂ [rad/s] at ``now`` from the edges seen up to then: the angle of the last n edges
    over their time; 0 when fewer than n + 1 edges came within ``timeout_s``."""
    seen = t_edges <= now + 1e-12
    t, m = t_edges[seen], m_edges[seen]
    n = wheel.edges
    if t.size < n + 1 or now - t[-1] > wheel.timeout_s:
        return 0.0
    span = t[-1] - t[-1 - n]
    if span <= 0:
        return 0.0
    return float((m[-1] - m[-1 - n]) * 2.0 * math.pi / wheel.teeth / span)


class _Shaft:
    """One tooth wheel's running angle and edge record, fed sub-step by sub-step."""

    def __init__(self, wheel: ToothWheel, t0: float, speed0: float) -> None:
        self.wheel = wheel
        # a fixed phase: θ(t0) = half a pitch, moving at speed0
        self.t, self.theta, self.w = t0, math.pi / wheel.teeth, float(speed0)
        # a settled start: the edges of the last timeout before t0 at the constant speed
        pitch = 2.0 * math.pi / wheel.teeth
        self.edge_t: list[float] = []
        self.edge_m: list[int] = []
        if speed0 > 0:
            n_back = min(int(speed0 * wheel.timeout_s / pitch) + 2, 4 * wheel.edges + 8)
            m_back = np.arange(-n_back + 1, 1)
            m_back = m_back[(m_back % wheel.teeth) < wheel.teeth - wheel.missing]
            self.edge_t = (t0 + (m_back * pitch - self.theta) / speed0).tolist()
            self.edge_m = m_back.tolist()

    def advance(self, t: np.ndarray, w: np.ndarray) -> None:
        """Integrate θ by the trapezoid rule over the sub-steps (t, ω) after the last one."""
        tt = np.concatenate([[self.t], t])
        ww = np.concatenate([[self.w], np.maximum(w, 0.0)])
        theta = self.theta + np.concatenate([[0.0], np.cumsum(0.5 * (ww[1:] + ww[:-1])
                                                              * np.diff(tt))])
        et, em = tooth_edges(tt, theta, self.wheel)
        self.edge_t += et.tolist()
        self.edge_m += em.tolist()
        keep = max(0, len(self.edge_t) - 4 * self.wheel.edges - 8)
        del self.edge_t[:keep], self.edge_m[:keep]
        self.t, self.theta, self.w = float(tt[-1]), float(theta[-1]), float(ww[-1])

    def speed(self, now: float) -> float:
        return speed_from_edges(np.asarray(self.edge_t), np.asarray(self.edge_m, dtype=int),
                                now, self.wheel)


class SensorSuite:
    """The sensors of one run: fed the plant's sub-step signals, asked for a sample.

    ``signals`` maps each measured quantity to its true value on the sub-steps:
    ``engine_speed``, ``transmission_input_speed``, ``transmission_output_speed``,
    ``wheel_speed_left``, ``wheel_speed_right`` [rad/s] and ``delivered_torque`` [N·m].
    """

    SPEEDS = ("engine_speed", "transmission_input_speed", "transmission_output_speed",
              "wheel_speed_left", "wheel_speed_right")

    def __init__(self, settings: SensorSettings, t0: float, initial: dict[str, float]) -> None:
        self.settings = settings
        self.rng = np.random.default_rng(settings.seed)
        wheels = {"engine_speed": settings.crank, "transmission_input_speed": settings.turbine,
                  "transmission_output_speed": settings.output,
                  "wheel_speed_left": settings.abs_ring, "wheel_speed_right": settings.abs_ring}
        self.shafts = {k: _Shaft(w, t0, initial[k]) for k, w in wheels.items()}
        self.now = t0
        self.latest = dict(initial)
        self.torque_t, self.torque_v = [t0], [initial["delivered_torque"]]
        # the ABS messages: (arrival time, left, right)
        self.messages: list[tuple[float, float, float]] = [
            (t0, initial["wheel_speed_left"], initial["wheel_speed_right"])]
        self.next_send = t0 + settings.bus_period_s
        self._frozen: dict[str, float] = {}

    def advance(self, t: np.ndarray, signals: dict[str, np.ndarray]) -> None:
        """Take the sub-steps ``t`` (after the last ones) and their true signals."""
        for k in self.SPEEDS:
            self.shafts[k].advance(t, signals[k])
        self.torque_t += t.tolist()
        self.torque_v += np.asarray(signals["delivered_torque"]).tolist()
        horizon = float(t[-1]) - self.settings.torque.delay_s - 0.1
        cut = int(np.searchsorted(self.torque_t, horizon)) - 1
        if cut > 0:
            del self.torque_t[:cut], self.torque_v[:cut]
        while self.next_send <= float(t[-1]) + 1e-12:
            send = self.next_send
            left = self.shafts["wheel_speed_left"].speed(send)
            right = self.shafts["wheel_speed_right"].speed(send)
            self.messages.append((send + self.settings.bus_latency_s, left, right))
            self.next_send += self.settings.bus_period_s
        self.messages = self.messages[-8:]
        self.now = float(t[-1])
        self.latest = {k: float(np.asarray(v)[-1]) for k, v in signals.items()}

    def sample(self, now: float) -> dict[str, float]:
        """What the controller reads at ``now`` (the last sub-step fed, or earlier), with the
        injected faults."""
        out = self._sample(now)
        self.settings.faults.apply(now, out, self._frozen)
        return out

    def _sample(self, now: float) -> dict[str, float]:
        if self.settings.kind == "ideal":
            return dict(self.latest)
        out = {k: self.shafts[k].speed(now) for k in self.SPEEDS[:3]}
        arrived = [m for m in self.messages if m[0] <= now + 1e-12]
        _, out["wheel_speed_left"], out["wheel_speed_right"] = arrived[-1]
        ts = self.settings.torque
        true = float(np.interp(now - ts.delay_s, self.torque_t, self.torque_v))
        noise = float(self.rng.normal(0.0, ts.noise_nm)) if ts.noise_nm > 0 else 0.0
        out["delivered_torque"] = (1.0 + ts.gain_error) * true + ts.bias_nm + noise
        return out

"""``pid``: active damping on the twist rate plus explicit backlash-traversal logic.

Sensors only: engine speed ω_e, wheel speeds, the delivered-torque estimate. The twist rate
y = ω_e − n·ω_w (n: overall ratio) is the oscillation signal; its integral, started from the
preloaded flank, tracks where the driveline is in its lumped gap (φ̂, engine-side frame).

State machine (``mode``, logged in the trace):

- ``damping``: in contact. u = r + u_fb, u_fb the PID of :mod:`controllers.pid_design` on y.
- ``push``: the request turned towards the other flank (or is about to: moving fast towards
  it and within ``anticipation`` of zero). Drive the *predicted* relative speed — y plus the
  impulse still in the engine's delay line and lag, over the moving inertia — to the landing
  speed of the gap ahead (a Smith-type prediction compensates the engine delay).
- ``approach``: hold that relative speed (hold torque for the drag, plus a P correction on
  the predicted speed) until contact is detected: φ̂ at the flank, or the relative speed
  collapsing near it. Transmission and final drive are crossed one after the other, each
  with its own ``push`` then ``approach``; each lands at ``landing_clunk`` at its own output
  shaft, so the final drive (behind the axle ratio) is crossed faster. On a tip-in the final
  drive's push starts before the transmission closes (``pre_push``): issued after the closure
  it would arrive a delay and a lag later, while the engine side, braked for the landing,
  coasts to a stop in the gap. Before the last flank the rise (``ramp``) starts, timed so that
  its torque arrives with the contact; no new traversal starts before that predicted contact.
  On a tip-in the transmission's push is also held to no more than the *landing guard*'s
  plan (:mod:`controllers.pid_plan`): the fastest push whose landing, predicted on a model of
  the crossing (the shafts' twist, the output side's ring, the pipeline and the pre-push), is
  at most ``landing_guard`` × the pedal's own predicted landing, or ``landing_clunk`` if that
  is larger. The crossing is shorter than the pipeline, so nothing after the push can correct it.
  A traversal still crossing ``traversal_timeout`` after its first push hands over to
  ``damping`` and is reported as a fallback (:meth:`own_fallbacks`). A request that heads back
  for ``turn_back_time`` during ``push``/``approach`` (a pedal tap) turns the traversal back
  from where the driveline is: the same gaps in the other order, the open one first. The
  transmission's gap position comes from its own input/output speed pair, the final drive's
  from φ̂.
- ``ramp``: the rise from contact (``shaper``), then a bumpless hand-over to ``damping``
  (derivative state from the current y, integral at zero).

  - ``"rate"`` (default): the *delivered* torque rises at ``rise_rate`` from the instant of
    contact. One delay before the predicted contact the command steps to hold + R·τ and then
    ramps at R: through the lag τ that is exactly T_d(t) = hold + R·(t − t_c), no lagging
    start (the first-order lag's response to c(t) = R·(t + τ) is R·t). A contact landing at
    relative speed v winds the shafts at v; a delivered ramp keeps winding them instead of
    letting the engine side bounce back and the acceleration stall after the impact.
  - ``"ramp"``: the command blends to the request over one shuffle period from the predicted
    arrival (delay + lag ahead); a ramp lasting one period leaves the undamped mode at rest.
  - ``"zv"``: a zero-vibration two-step shaper.

Torque limits (motoring … full load) and a torque-rate limit hold in every mode. The
feed-forward leads the request by (delay + lag)·ṙ only around a traversal (from a pipeline's
worth of change before the trigger band while the request heads for the other flank, through
the traversal and its rise); with no lash to cross it is the request itself. The lead falls
back to zero as a ramp over ``lead_release`` shuffle periods, not in one step. In ``damping``
the feed-forward is held within the limits before the feedback is added: a request beyond full
load would otherwise saturate the sum and leave the feedback no authority at all.
The feedback never takes the command across to the other flank's side (it stops at
side·min(contact_preload, |feed-forward|)): near zero load it would open the lash and rattle.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from controllers.base import Controller, ControllerContext, Measurement, check_positive
from controllers.pid_design import PidDesign, design_gains
from controllers.pid_plan import CrossingModel, Plan, pedal_landing, plan_push
from plant.errors import ParameterError
from plant.modes import transmission_open_ring
from reduced.validate import REFERENCE_SPEED, build_reduced


@dataclass(frozen=True)
class PidSettings:
    """Tuning of the traversal logic; validated at construction."""

    landing_clunk: float = 0.8  # rad/s at the transmission's output shaft when its gap closes
    final_drive_landing_clunk: float = 0.8  # rad/s at the final drive's output shaft
    shaper: str = "rate"  # post-contact rise: "rate", "ramp" (one shuffle period) or "zv"
    rise_rate: float = 1500.0  # N·m/s: the delivered torque's rise from contact ("rate")
    push_torque: float = 120.0  # N·m above the hold torque while pushing
    anticipation: float = 30.0  # N·m: start the traversal this far before the request's zero
    trigger_rate: float = 100.0  # N·m/s: ...when the request moves that fast towards it
    torque_rate_limit: float = 5000.0  # N·m/s
    push_gain_time: float = 0.01  # s: gain J/τ on the predicted relative speed while pushing
    speed_gain_time: float = 0.03  # s: ... and while approaching
    contact_preload: float = 12.0  # N·m above the hold torque that arrives with the contact
    brake_fraction: float = 0.7  # of the deceleration the motoring torque allows, for the
    # braking curve v_ref(d) = sqrt(v_land² + 2·a·d) towards each flank
    lead: float = 1.0  # fraction of (delay + lag)·dr/dt added to the request (feed-forward)
    lead_release: float = 1.0  # shuffle periods over which the lead falls back to zero
    damping: bool = True
    # tip-in: start pushing across the final drive's gap when the transmission's flank is this
    # fraction of the pipeline's travel (y·(delay + lag)) away, so that push arrives with the
    # transmission's closure instead of a delay and a lag after it (0: after the closure)
    pre_push: float = 0.7
    traversal_timeout: float = 1.0  # s from the first push: hand over to damping after it
    # a traversal turns back when the request has headed back (faster than trigger_rate) this
    # long within anticipation of zero: two periods, so a one-period step (the seed's dip) does
    # not turn it, a pedal tap does (before the transmission closes)
    turn_back_time: float = 0.02
    # tip-in: the push into the transmission's gap is held to the fastest whose predicted
    # landing (controllers.pid_plan) is at most this fraction of the pedal's own predicted
    # landing, or landing_clunk if that is larger; 0: no such check
    landing_guard: float = 0.4

    def __post_init__(self) -> None:
        if self.shaper not in ("rate", "ramp", "zv"):
            raise ParameterError("pid.shaper", self.shaper, "'rate', 'ramp' or 'zv'")
        if not (isinstance(self.pre_push, (int, float)) and not isinstance(self.pre_push, bool)
                and 0.0 <= self.pre_push <= 1.0):
            raise ParameterError("pid.pre_push", self.pre_push, "a fraction in [0, 1]")
        if not (isinstance(self.landing_guard, (int, float))
                and not isinstance(self.landing_guard, bool) and 0.0 <= self.landing_guard <= 1.0):
            raise ParameterError("pid.landing_guard", self.landing_guard,
                                 "a fraction in [0, 1] (0: off)")
        for name in ("landing_clunk", "final_drive_landing_clunk", "push_torque",
                     "anticipation", "trigger_rate", "torque_rate_limit", "push_gain_time",
                     "speed_gain_time", "contact_preload", "brake_fraction", "rise_rate",
                     "traversal_timeout", "turn_back_time", "lead_release"):
            check_positive(f"pid.{name}", getattr(self, name))


class ActiveDampingPid(Controller):
    name = "pid"

    def __init__(self, settings: PidSettings | None = None) -> None:
        self.settings = settings or PidSettings()

    @classmethod
    def with_aggressiveness(cls, a: float) -> ActiveDampingPid:
        """Both landing speeds and the rise rate in proportion (the defaults at a ≈ 0.19)."""
        d = PidSettings()
        scale = (0.3 + 2.7 * a) / d.landing_clunk
        return cls(PidSettings(landing_clunk=d.landing_clunk * scale,
                               final_drive_landing_clunk=d.final_drive_landing_clunk * scale,
                               rise_rate=d.rise_rate * scale))

    def describe(self) -> str:
        s = self.settings
        rise = f", rises at {s.rise_rate:.0f} N·m/s" if s.shaper == "rate" else f", {s.shaper}"
        return (f"pid (lands at {s.landing_clunk:.1f}/{s.final_drive_landing_clunk:.1f} rad/s"
                f"{rise})")

    # ---- set-up ----------------------------------------------------------------------
    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        p, g = context.params, context.gear
        self.design: PidDesign = design_gains(p, g, context.sample_time)
        red = build_reduced(p, g)
        L = red.lumped
        i_t = abs(p.gear_ratio(g))
        n = L.total_ratio
        tr, fd = p.transmission, p.final_drive
        self._n = n if p.gear_ratio(g) > 0 else -n
        self._i_t = i_t
        self._alpha = L.half_gap
        self._b_tx = math.radians(tr.backlash_deg)
        # moving inertias: engine + turbine in the transmission gap, plus the gear set,
        # propshaft and differential in the final-drive gap (engine-side frame)
        j_a = p.engine.inertia + p.torque_converter.turbine_inertia
        j_b = j_a + tr.input_inertia + tr.output_inertia / i_t**2 + p.propshaft.inertia / i_t**2 \
            + fd.output_inertia / n**2
        self._j_tx, self._j_fd = j_a, j_b
        self._b_fd_input = math.radians(fd.backlash_deg) * n  # the final drive's gap, input side
        self._drag = tr.drag_torque
        # viscous losses of what moves with the engine in the final drive's gap (see
        # _hold_torque): the gear set's alone, and with the pinion bearing's (b_p/i_t², lumped)
        self._visc_first, self._visc_last = tr.drag_damping, L.engine_damping
        self._stiffness = L.stiffness
        self._road = L.road_torque
        self._j2 = L.inertia_wheel
        self._tau_lag = L.time_constant
        self._delay_steps = max(1, round(L.delay / context.sample_time))
        # the pipeline: what a command takes to arrive (the delay) and build up (the lag) [s]
        self._t_pipe = self._delay_steps * context.sample_time + self._tau_lag
        self._shuffle_period = 1.0 / L.shuffle_frequency_hz
        zeta = self.design.damping_open_loop
        k_zv = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta**2))
        self._zv_first = 1.0 / (1.0 + k_zv)
        self._lo, self._hi = L.motoring_torque, L.max_torque
        self._last = context.initial_request
        self._pipeline = deque([context.initial_request] * self._delay_steps,
                               maxlen=self._delay_steps)
        self._side = 1.0 if context.initial_request >= 0 else -1.0
        self._phi = None  # lash estimate, set on the first step from the preload
        self._ratio = p.gear_ratio(g)
        self._y_prev = 0.0
        self._d = 0.0
        self._i = 0.0
        self._prev_request = context.initial_request
        self.mode = "damping"
        self._target = self._side
        self._stage = 0  # 0: transmission gap, 1: final-drive gap
        self._t_mode = 0.0
        self._ramp_from = 0.0
        self._t_traversal = 0.0
        self._contact_at: float | None = None  # a predicted contact not yet reached
        self._timeouts: list[str] = []  # traversals handed to damping by traversal_timeout
        # the transmission's gap position, engine side: ∫ of its input/output speed pair,
        # anchored on the flank while in contact
        self._phi_tx = self._side * self._b_tx
        self._leading = False  # the feed-forward's lead is on (see step)
        self._lead_term, self._lead_peak = 0.0, 0.0  # the lead added to the request [N·m]
        self._backing = 0  # periods the request has headed back from the traversal's target
        self._turned = False  # this traversal turned back: it starts inside a gap, not on a flank
        self._crossing = self._crossing_model(p, g, L) if self.settings.landing_guard > 0 else None
        self._plan: tuple[float, Plan | None] | None = None  # (made at, plan) this traversal

    def _crossing_model(self, p, g, L) -> CrossingModel | None:
        """The tip-in crossing's model (controllers.pid_plan), or None where the plant has no
        preloaded point to take the ring from."""
        try:
            ring = transmission_open_ring(p, g, REFERENCE_SPEED)
        except ValueError:  # OperatingPointError, ParameterError
            return None
        omega = 2.0 * math.pi * ring.frequency_hz
        T = self.context.sample_time
        return CrossingModel(
            sample_time=T, delay_steps=self._delay_steps, time_constant=self._tau_lag,
            stiffness=L.stiffness, damping=L.damping, inertia_engine=L.inertia_engine,
            inertia_wheel=L.inertia_wheel, inertia_gap=self._j_tx, gap=2.0 * self._b_tx,
            ring_frequency=omega * math.sqrt(1.0 - ring.damping_ratio**2),
            ring_decay=omega * ring.damping_ratio, pre_push=self.settings.pre_push,
            rate_step=self.settings.torque_rate_limit * T, motoring=self._lo,
            full_load=self._hi)

    def _guarded_plan(self, delivered: float, y: float, w_wheel: float, hold: float,
                      request: float, rate: float) -> Plan | None:
        """The fastest push into the transmission's gap whose predicted landing is at most
        max(landing_clunk, landing_guard × the pedal's own predicted landing). ``hold``: the
        transmission's gap's hold torque."""
        m = self._crossing
        road = float(self._road(self._n * w_wheel))
        theta = m.contact_twist(delivered, road)
        target = self.settings.landing_clunk * self._i_t
        pedal = pedal_landing(m, request, rate, delivered, theta, y, road)
        if pedal is not None:
            target = max(target, self.settings.landing_guard * pedal)
        return plan_push(m, list(self._pipeline), self._last, hold,
                         hold + self.settings.push_torque, delivered, theta, y, road, target)

    # ---- helpers ---------------------------------------------------------------------
    def _predicted_speed(self, y: float, delivered: float, hold: float, j: float,
                         loaded: bool) -> float:
        """y plus the relative speed the torque already on its way will add.

        The lag is stepped exactly through the commands still in the delay line (each held one
        period: T⁺ = c + (T − c)·e^{−T/τ}, its integral over the period in closed form), then
        left to relax to the hold torque (residual impulse (T − hold)·τ). While the start flank
        is still loaded (``loaded``), torque on the wrong side of the hold level only presses
        it, so only the part beyond hold counts.
        """
        T, tau = self.context.sample_time, self._tau_lag
        s = self._target
        e = math.exp(-T / tau)
        level, impulse = delivered, 0.0
        for c in self._pipeline:
            part = (c - hold) * T + (level - c) * tau * (1.0 - e)
            impulse += max(s * part, 0.0) * s if loaded else part
            level = c + (level - c) * e
        tail = (level - hold) * tau
        impulse += max(s * tail, 0.0) * s if loaded else tail
        return y + impulse / j

    def _hold_torque(self, w_e: float, w_wheel: float) -> float:
        """Torque that keeps the relative speed constant in the gap ahead: the spin drag when
        the gear set moves with the engine (the final-drive gap), plus what keeps the engine
        side decelerating with the road-loaded wheel side (J·a_w, a_w = −T_road/J₂).

        The pinion bearing's viscous loss (b_p·ω_e/i_t², 2–8 N·m) is counted when the final
        drive is the last gap (tip-in): without it the crossing slows down, in 10th gear it
        turns back. When it is the first (tip-out) it is left out: the torque that holds it is
        still in the pipeline when the final drive closes, and that torque throws the engine
        side back in the transmission's gap behind it (measured: shuffle −76% → −16%)."""
        drag = 0.0
        if self._stage_gap_is_fd():
            visc = self._visc_last if self._stage == 1 else self._visc_first
            drag = self._drag * (1.0 if w_e >= 0 else -1.0) + visc * w_e
        a_w = -float(self._road(self._n * w_wheel)) / self._j2
        return drag + self._inertia() * a_w

    def _brake_torque(self, sg: float) -> float:
        """The torque that decelerates hardest towards a flank on side ``sg``."""
        return self._lo if sg > 0 else self._hi

    def _stage_gap_is_fd(self) -> bool:
        return (self._stage == 1) == (self._target > 0)

    def _gaps(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """((gap, moving inertia, landing speed) crossed first, then second), engine side.
        A tip-in opens the transmission first (the final drive stays loaded by the wheels), a
        tip-out the final drive first. Each gap lands at ``landing_clunk`` at its own output
        shaft: × i_t (transmission) or × i_t·i_fd (final drive) at the engine side."""
        c_tx, c_fd = self.settings.landing_clunk, self.settings.final_drive_landing_clunk
        tx = (2 * self._b_tx, self._j_tx, c_tx * self._i_t)
        fd = (2 * self._b_fd_input, self._j_fd, c_fd * abs(self._n))
        return (tx, fd) if self._target > 0 else (fd, tx)

    def _landing_speed(self) -> float:
        """The landing speed at the next flank. At the first flank no faster than the second
        gap can still be crossed in the time the torque takes to arrive (gap / (delay + lag)):
        on a tip-out the short transmission gap follows the final drive's, and an engine side
        arriving fast from the first would hit the second before any braking torque acts."""
        gaps = self._gaps()
        if self._stage == 1:
            return gaps[1][2]
        return min(gaps[0][2], max(gaps[1][2], gaps[1][0] / self._t_pipe))

    def _inertia(self) -> float:
        return self._gaps()[self._stage][1]

    def _flank(self) -> float:
        """Lash position of the next flank on the way to the target side."""
        s = self._target
        if self._stage == 0:
            return -s * self._alpha + s * self._gaps()[0][0]
        return s * self._alpha

    @property
    def plan(self) -> Plan | None:
        """The landing guard's plan for the last tip-in (None: none made, or none landed
        soft enough, and the push was left alone)."""
        return None if self._plan is None else self._plan[1]

    @property
    def crossing(self) -> CrossingModel | None:
        """The tip-in crossing's model the landing guard plans on (None: guard off)."""
        return self._crossing

    def own_fallbacks(self) -> list[str]:
        return list(self._timeouts)

    def _rise_start(self, hold: float, sg: float, ff: float) -> float:
        """The command the rise starts from: the preload ("ramp", "zv"), or hold + R·τ, which
        through the lag starts the delivered torque rising at R with no lagging start (no
        further than the request: a smaller change is a step, its lag the whole rise)."""
        if self.settings.shaper == "rate":
            step = min(self.settings.rise_rate * self._tau_lag, max(sg * (ff - hold), 0.0))
            return hold + sg * step
        return hold + sg * self.settings.contact_preload

    def _limit(self, cmd: float) -> float:
        step = self.settings.torque_rate_limit * self.context.sample_time
        cmd = min(max(cmd, self._last - step), self._last + step)
        return min(max(cmd, self._lo), self._hi)

    # ---- the step --------------------------------------------------------------------
    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        T = self.context.sample_time
        s = self.settings
        w_e = measurement.engine_speed
        y = w_e - self._n * measurement.wheel_speed
        delivered = measurement.delivered_torque_estimate
        if self._phi is None:
            self._phi = self._side * self._alpha + delivered / self._stiffness
        else:
            self._phi += T * y
        # the transmission's own gap speed, from its input/output speed pair
        y_tx = (measurement.transmission_input_speed
                - self._ratio * measurement.transmission_output_speed)
        if self.mode in ("damping", "ramp"):
            self._phi_tx = self._side * self._b_tx
        else:
            self._phi_tx += T * y_tx
        rate = (driver_request - self._prev_request) / T
        self._prev_request = driver_request
        # feed-forward: the request extrapolated over the engine's delay and lag, so the
        # delivered torque follows a ramping request instead of trailing it. Only where the lag
        # costs a traversal: once the request, heading for the other flank, is a pipeline's
        # worth of its own change from the trigger band, and through the traversal and its rise
        # until the request stops moving. Elsewhere it would only make the pedal sharper than
        # the engine's own (a positive tip-in: shuffle 2.7× none's, a positive tip-out 3.6×)
        t_pipe = self._t_pipe
        coming = (-self._side * rate > s.trigger_rate
                  and self._side * driver_request < s.anticipation + t_pipe * abs(rate))
        if self.mode in ("push", "approach", "ramp") or coming:
            self._leading = True
        elif abs(rate) < s.trigger_rate:
            self._leading = False
        lead = s.lead if self._leading else 0.0
        term = lead * t_pipe * rate
        if abs(term) < abs(self._lead_term) and term * self._lead_term >= 0:
            # the lead leaves as a ramp over lead_release shuffle periods, not in one step: when
            # the request stops ramping the step (t_p·ṙ, 65 N·m at 500 N·m/s) excites the
            # shuffle, a ramp of one period leaves it at rest (as the "ramp" rise does)
            fall = self._lead_peak * T / (s.lead_release * self._shuffle_period)
            term = math.copysign(max(abs(self._lead_term) - fall, abs(term)), self._lead_term)
        else:
            self._lead_peak = abs(term)
        self._lead_term = term
        ff = driver_request + term
        hold = self._hold_torque(w_e, measurement.wheel_speed)
        cmd = driver_request

        if self._contact_at is not None and t >= self._contact_at:
            # the predicted contact is due: anchor the lash estimate on the flank, as a
            # detected contact does, before anything may start from it
            self._phi, self._contact_at = self._side * self._alpha, None
        if self.mode in ("damping", "ramp"):
            other = -self._side
            heading = other * rate > s.trigger_rate and other * driver_request > -s.anticipation
            if (other * driver_request > 0 or heading) and self._contact_at is None:
                self._target, self._stage = other, 0
                self.mode, self._t_mode = "push", t
                self._t_traversal = t
                self._turned = False
                self._plan = None
        if self.mode in ("push", "approach"):
            if self._t_traversal == t:
                # a traversal starting now: the hold torque above was the old target's gap's
                hold = self._hold_torque(w_e, measurement.wheel_speed)
            j = self._inertia()
            loaded = self._stage == 0 and self.mode == "push" and not self._turned
            sg = self._target
            fd_gap = self._stage_gap_is_fd()
            if fd_gap:
                remaining = sg * (self._flank() - self._phi)
            else:
                # the transmission's own gap, from its own sensor pair: the lumped estimate also
                # carries the shafts' twist, and loses the gap after an unplanned contact with
                # its far flank (a traversal that turned back)
                remaining = sg * (sg * self._b_tx - self._phi_tx)
            yg = y  # the speed across the gap ahead, engine side
            if fd_gap and self._stage == 1:
                # the final drive's gap, crossed second (tip-in): while the transmission is still
                # open its gap speed joins this crossing only with the momentum it carries
                # (J_tx·y_tx shared over J_fd), not whole as the lumped y counts it
                yg = y - y_tx * (1.0 - self._j_tx / self._j_fd)
            v = self._predicted_speed(yg, delivered, hold, j, loaded)
            # braking curve: as fast as the motoring torque can still slow down to the landing
            # speed by the flank, from where the engine side will be once the torque arrives
            ahead = max(remaining - 0.5 * (max(sg * yg, 0.0) + max(sg * v, 0.0)) * t_pipe, 0.0)
            # the deceleration the approach can command: towards the brake torque, but no more
            # than push_torque past hold (the correction's clip), else the curve promises
            # braking the loop never asks for (a tip-out brakes with full load, 470 N·m)
            margin = min(max(sg * (hold - self._brake_torque(sg)), 0.0), s.push_torque)
            brake = s.brake_fraction * margin / j
            v_land = self._landing_speed()
            if fd_gap:
                # self-consistent: the speed v whose own travel during the pipeline still
                # leaves room to brake, v² = v_l² + 2a·(d − ½(y + v)·t_p), solved for v
                h = 0.5 * brake * t_pipe
                rest = max(remaining - 0.5 * max(sg * yg, 0.0) * t_pipe, 0.0)
                speed = max(v_land, -h + math.sqrt(h * h + v_land**2 + 2.0 * brake * rest))
            else:
                # the transmission's gap keeps v from the travel of the speed predicted now
                speed = math.sqrt(v_land**2 + 2.0 * brake * ahead)
            if sg * v >= speed:
                self.mode = "approach"
            gain_time = s.push_gain_time if self.mode == "push" else s.speed_gain_time
            correction = j / gain_time * (sg * speed - v)
            correction = min(max(correction, -s.push_torque), s.push_torque)
            cmd = hold + correction
            if (self._crossing is not None and sg > 0 and self._stage == 0 and not fd_gap
                    and not self._turned):
                # tip-in, the transmission's gap: no more than the guarded plan's push (a
                # check on the braking curve's deadbeat push, whose rate-limited pulse
                # overshoots what its prediction asked for)
                if self._plan is None:
                    self._plan = (t, self._guarded_plan(delivered, y, measurement.wheel_speed,
                                                        hold, driver_request, rate))
                t_plan, plan = self._plan
                if plan is not None:
                    k = round((t - t_plan) / T)
                    cmd = min(cmd, plan.commands[min(k, len(plan.commands) - 1)])
                    if k >= plan.pulse_periods and self.mode == "push":
                        self.mode = "approach"  # the planned pulse is out
            lead = max(sg * yg, 0.0) * t_pipe
            # the rise is timed to arrive with the contact: the "rate" step acts after the
            # delay (its lag is part of the design), the "ramp" after delay and lag
            t_rise = self._delay_steps * T if s.shaper == "rate" else t_pipe
            arriving = (self._stage == 1 and remaining <= max(sg * yg, 0.0) * t_rise
                        and sg * yg >= 0.5 * v_land)
            past = remaining <= 0
            collapsed = (remaining < 0.3 * self._gaps()[self._stage][0]
                         and sg * yg < 0.3 * speed and t - self._t_mode > 0.05
                         and self.mode == "approach")
            if (s.pre_push > 0 and sg > 0 and self._stage == 0 and sg * yg > 0
                    and remaining <= s.pre_push * lead):
                # the final drive's push, issued now, arrives with the transmission's closure
                self._stage, self._t_mode = 1, t
                self.mode = "push"
                arriving = past = collapsed = False
            if arriving:
                # torque commanded now arrives with the contact: start the shaped rise here,
                # from the preload, so the flanks are pressed together as they meet
                self._side = sg
                self.mode, self._t_mode = "ramp", t
                self._ramp_from = self._rise_start(hold, sg, ff)
                self._contact_at = t + remaining / max(sg * yg, 1e-6)
            elif past or collapsed:
                if self._stage == 0:
                    self._stage, self._t_mode = 1, t
                else:
                    self._side = sg
                    self._phi = sg * self._alpha
                    self.mode, self._t_mode = "ramp", t
                    self._ramp_from = self._rise_start(hold, sg, ff)
            self._backing = self._backing + 1 if sg * rate < -s.trigger_rate else 0
            if (self.mode in ("push", "approach") and self._backing * T >= s.turn_back_time - 1e-9
                    and sg * driver_request < s.anticipation):
                # the request turned back before this traversal ended (a pedal tap): cross back
                # from where the driveline is. The same two gaps in the other order: the one
                # being crossed first, then, if the first was already closed, that one.
                self._target = -sg
                self._stage = 1 if self._stage == 0 else 0
                self.mode, self._t_mode = "push", t
                self._t_traversal = t
                self._turned = True
            elif sg * driver_request < -s.anticipation:  # the driver changed his mind
                self.mode = "damping"
            elif self.mode in ("push", "approach") and t - self._t_traversal > s.traversal_timeout:
                # the estimate lost the gap (a crossing that turned back, a rattle): damping
                # takes over rather than holding the approach torque indefinitely
                self.mode = "damping"
                self._side = sg
                self._y_prev, self._d, self._i = y, 0.0, 0.0
                self._timeouts.append(f"t = {t:.3f} s: traversal not done after "
                                      f"{s.traversal_timeout:g} s, handed to damping")
        if self.mode == "ramp":
            if s.shaper == "rate":
                span = abs(ff - self._ramp_from)
                done = s.rise_rate * (t - self._t_mode)
                frac = 1.0 if span <= done else done / span
            elif s.shaper == "ramp":
                frac = min(1.0, (t - self._t_mode) / self._shuffle_period)
            else:  # zero-vibration shaper: A₁ = 1/(1+K) now, the rest half a period later
                frac = 1.0 if t - self._t_mode >= 0.5 * self._shuffle_period else self._zv_first
            cmd = self._ramp_from + frac * (ff - self._ramp_from)
            if frac >= 1.0:
                self.mode = "damping"
                self._y_prev, self._d, self._i = y, 0.0, 0.0
        if self.mode == "damping":
            d = self.design
            a = d.derivative_filter / (d.derivative_filter + T)
            b = 1.0 / (d.derivative_filter + T)
            self._d = a * self._d + b * (y - self._y_prev)
            self._y_prev = y
            u_fb = -(d.kp * y + d.kd * self._d + d.ki * self._i) if s.damping else 0.0
            # the feed-forward within the limits first: a request beyond full load would
            # otherwise saturate the sum and leave the feedback no authority on either side
            ff_held = min(max(ff, self._lo), self._hi)
            raw = ff_held + u_fb
            # ...but never across to the other flank's side: near zero load a feedback swing
            # would open the lash, and the gap's speed fed back as twist rate keeps it rattling
            # (a 0.1 s pedal tap settled into a 9 rad/s rattle at the motoring limit)
            side = self._side
            floor = side * min(s.contact_preload, side * ff_held)
            if side * raw < side * floor:
                raw = floor
            if self._lo < raw < self._hi:  # anti-windup: integrate only when unsaturated
                self._i += T * y
            cmd = raw
        cmd = self._limit(cmd)
        self._pipeline.append(cmd)
        self._last = cmd
        return cmd

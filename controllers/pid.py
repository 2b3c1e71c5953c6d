"""``pid``: active damping on the twist rate plus explicit backlash-traversal logic.

Sensors only: engine speed ω_e, wheel speeds, the delivered-torque estimate. The twist rate
y = ω_e − n·ω_w (n: overall ratio) is the oscillation signal; its integral, started from the
preloaded flank, tracks where the driveline is in its lumped gap (φ̂, engine-side frame).

State machine (``mode``, logged in the trace):

- ``damping``: in contact. u = r + u_fb, u_fb the PID of :mod:`torqueshape.controllers.pid_design`
  on y.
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
  plan (:mod:`torqueshape.controllers.pid_plan`): the fastest push whose landing, predicted on a
  model of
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
side·min(contact_preload, abs(feed-forward))): near zero load it would open the lash and rattle.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import StrEnum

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
from torqueshape.controllers.pid_design import PidDesign, design_gains
from torqueshape.controllers.pid_plan import CrossingModel, Plan, pedal_landing, plan_push
from torqueshape.core.settings import Settings, choice, flag, nonnegative, number, positive
from torqueshape.core.units import REFERENCE_ENGINE_SPEED
from torqueshape.estimation.backlash_kalman import BacklashKalman
from torqueshape.estimation.base import Estimate, Estimator
from torqueshape.plant.modes import transmission_open_ring
from torqueshape.reduced.two_inertia import TwoInertiaParams, build_reduced

__all__ = [
    "SHAPERS",
    "ActiveDampingPid",
    "Mode",
    "OraclePid",
    "PidModel",
    "PidSettings",
]

SHAPERS = ("rate", "ramp", "zv")


@dataclass(frozen=True)
class PidSettings(Settings):
    """Tuning of the traversal logic; validated at construction (``[pid]`` in a settings file).

    The braking curve towards each flank is v_ref(d) = √(v_land² + 2·a·d), a = ``brake_fraction``
    of the deceleration the motoring torque allows.
    """

    group = "pid"
    landing_clunk: float = positive(
        0.8, "relative speed at the transmission's output shaft when its gap closes [rad/s]")
    final_drive_landing_clunk: float = positive(
        0.8, "relative speed at the final drive's output shaft when its gap closes [rad/s]")
    shaper: str = choice("rate", SHAPERS,
                         doc="post-contact rise: at rise_rate, a ramp over one shuffle period, or "
                             "a zero-vibration shaper")
    rise_rate: float = positive(1500.0, "the delivered torque's rise from contact ('rate') [N·m/s]")
    slip_limit: float = slip_limit_setting()
    fault_rate: float = fault_rate_setting()
    push_torque: float = positive(120.0, "torque above the hold torque while pushing [N·m]")
    anticipation: float = positive(
        30.0, "start the traversal this far before the request's zero crossing [N·m]")
    trigger_rate: float = positive(
        100.0, "… when the request moves at least this fast towards it [N·m/s]")
    torque_rate_limit: float = positive(5000.0, "command rate limit [N·m/s]")
    push_gain_time: float = positive(
        0.01, "gain J/τ on the predicted relative speed while pushing: τ [s]")
    speed_gain_time: float = positive(0.03, "… and while approaching: τ [s]")
    contact_preload: float = positive(
        12.0, "torque above the hold torque that arrives with the contact [N·m]")
    brake_fraction: float = positive(
        0.7, "fraction of the motoring torque's deceleration the braking curve uses [-]")
    lead: float = nonnegative(
        1.0, "fraction of (delay + lag)·dr/dt added to the request (feed-forward) [-]")
    lead_release: float = positive(
        1.0, "shuffle periods over which the lead falls back to zero [-]")
    damping: bool = flag(True, doc="active damping feedback in contact")
    pre_push: float = number(
        0.7, 0.0, 1.0,
        doc="tip-in: push across the final drive's gap once the transmission's flank is this "
            "fraction of the pipeline's travel y·(delay + lag) away, so that push arrives with "
            "the transmission's closure (0: after the closure) [-]")
    traversal_timeout: float = positive(
        1.0, "hand over to damping this long after a traversal's first push [s]")
    turn_back_time: float = positive(
        0.02, "a traversal turns back once the request has headed back (faster than "
              "trigger_rate) this long within anticipation of zero: two periods, so a "
              "one-period step (the seed's dip) does not turn it and a pedal tap does [s]")
    landing_guard: float = number(
        0.4, 0.0, 1.0,
        doc="tip-in: the push into the transmission's gap is held to the fastest whose "
            "predicted landing (torqueshape.controllers.pid_plan) is at most this fraction of "
            "the pedal's own, or landing_clunk if that is larger (0: off) [-]")


class Mode(StrEnum):
    """The traversal state machine's modes (module docstring); logged in the trace."""

    DAMPING = "damping"
    PUSH = "push"
    APPROACH = "approach"
    RAMP = "ramp"


@dataclass(frozen=True)
class PidModel:
    """What the PID knows of the driveline, engine side, from its context's parameters and the
    reduced model (:func:`torqueshape.reduced.two_inertia.build_reduced`) at its gear.

    Gaps: the transmission's half gap ``transmission_half_gap`` [rad], the final drive's full
    gap seen from the input ``final_drive_gap`` = 2·b_fd·n [rad], the lumped half gap
    ``half_gap`` [rad]. Inertias moving in each gap [kg·m²]: the engine and turbine in the
    transmission's, plus the gear set, propshaft and differential in the final drive's.
    """

    ratio: float  # signed transmission ratio i_t [-]
    total_ratio: float  # signed n = ±i_t·i_fd [-]
    half_gap: float  # lumped half gap α [rad]
    transmission_half_gap: float  # [rad]
    final_drive_gap: float  # final drive's full gap at the input side [rad]
    inertia_transmission_gap: float  # [kg·m²]
    inertia_final_drive_gap: float  # [kg·m²]
    drag_torque: float  # gear-set spin loss [N·m]
    drag_damping_first: float  # viscous loss of the gear set alone [N·m·s/rad]
    drag_damping_last: float  # … with the pinion bearing's, lumped [N·m·s/rad]
    stiffness: float  # lumped shaft stiffness [N·m/rad]
    road: Callable[[float], float]  # road torque at a reflected wheel speed [N·m]
    inertia_wheel: float  # J₂ [kg·m²]
    time_constant: float  # engine lag τ [s]
    delay_steps: int  # engine delay in controller periods
    pipeline_time: float  # delay + lag: what a command takes to arrive and build up [s]
    shuffle_period: float  # [s]
    zv_first: float  # zero-vibration shaper's first impulse 1/(1 + K) [-]
    motoring: float  # lowest torque [N·m]
    full_load: float  # highest torque at the reference speed [N·m]
    lumped: TwoInertiaParams  # the reduced model's lumped values it was built from

    @classmethod
    def build(cls, context: ControllerContext, design: PidDesign) -> PidModel:
        p, g = context.params, context.gear
        L = build_reduced(p, g).lumped
        i_t = abs(p.gear_ratio(g))
        n = L.total_ratio
        tr, fd = p.transmission, p.final_drive
        signed_n = n if p.gear_ratio(g) > 0 else -n
        j_a = p.engine.inertia + p.torque_converter.turbine_inertia
        j_b = j_a + tr.input_inertia + tr.output_inertia / i_t**2 + p.propshaft.inertia / i_t**2 \
            + fd.output_inertia / n**2
        delay_steps = max(1, round(L.delay / context.sample_time))
        zeta = design.damping_open_loop
        k_zv = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta**2))
        return cls(
            ratio=p.gear_ratio(g), total_ratio=signed_n, half_gap=L.half_gap,
            transmission_half_gap=p.si.transmission_half_gap,
            final_drive_gap=2.0 * p.si.final_drive_half_gap * n,
            inertia_transmission_gap=j_a, inertia_final_drive_gap=j_b,
            drag_torque=tr.drag_torque, drag_damping_first=tr.drag_damping,
            drag_damping_last=L.engine_damping, stiffness=L.stiffness, road=L.road_torque,
            inertia_wheel=L.inertia_wheel, time_constant=L.time_constant,
            delay_steps=delay_steps,
            pipeline_time=delay_steps * context.sample_time + L.time_constant,
            shuffle_period=1.0 / L.shuffle_frequency_hz, zv_first=1.0 / (1.0 + k_zv),
            motoring=L.motoring_torque, full_load=L.max_torque, lumped=L)


@dataclass
class _Lash:
    """Where the driveline is in its gaps, engine side: the lumped estimate φ̂ (∫y, anchored on
    the preload), the transmission's own (∫ of its input/output speed pair, anchored on the
    flank in contact), and the flank last in contact (``side``, ±1)."""

    side: float
    phi: float | None = None  # set on the first step from the preload
    phi_transmission: float = 0.0


@dataclass
class _Traversal:
    """The traversal under way: its target side, which gap (``stage`` 0: the one crossed
    first, 1: the second), when it and its mode began, and what it has decided."""

    target: float
    stage: int = 0
    t_mode: float = 0.0
    t_start: float = 0.0
    ramp_from: float = 0.0
    contact_at: float | None = None  # a predicted contact not yet reached
    backing: int = 0  # periods the request has headed back from the target
    turned: bool = False  # turned back: it starts inside a gap, not on a flank
    plan: tuple[float, Plan | None] | None = None  # (made at, plan) of the landing guard


@dataclass
class _Lead:
    """The feed-forward's lead (delay + lag)·ṙ: on or not, its last value and its peak [N·m]."""

    on: bool = False
    term: float = 0.0
    peak: float = 0.0


@dataclass
class _Pid:
    """The damping loop's state: previous y, filtered derivative, integral."""

    y_prev: float = 0.0
    derivative: float = 0.0
    integral: float = 0.0

    def restart(self, y: float) -> None:
        """Bumpless hand-over: derivative from the current y, integral at zero."""
        self.y_prev, self.derivative, self.integral = y, 0.0, 0.0


@dataclass(frozen=True)
class _Step:
    """One period's measurements and what follows from them."""

    t: float
    y: float  # twist rate ω_e − n·ω_w [rad/s]
    y_transmission: float  # the transmission's gap speed, from its sensor pair [rad/s]
    engine_speed: float  # [rad/s]
    wheel_speed: float  # [rad/s]
    delivered: float  # delivered-torque estimate [N·m]
    request: float  # driver request [N·m]
    rate: float  # its rate [N·m/s]
    feed_forward: float  # request plus lead [N·m]
    hold: float  # hold torque of the gap ahead [N·m]


class ActiveDampingPid(Controller):
    """Active damping with backlash traversal (module docstring).

    Transitions (checked in this order each period; one step may pass through several):

    ============== ============================================================= ============
    from           when                                                          to
    ============== ============================================================= ============
    damping, ramp  request across zero, or heading for it fast within             push
                   ``anticipation``, and no predicted contact pending
    push           predicted speed reaches the braking curve, or the landing     approach
                   guard's pulse is out
    push/approach  tip-in, transmission's gap: pre-push point reached             push (2nd)
    push/approach  2nd gap: torque issued now arrives with the contact            ramp
    push/approach  flank passed or speed collapsed near it: 1st gap → 2nd gap,   push/ramp
                   2nd gap → ramp
    push/approach  request headed back for ``turn_back_time``                     push (back)
    push/approach  request beyond −``anticipation`` on the start side            damping
    push/approach  ``traversal_timeout`` since the first push (a fallback)        damping
    ramp           the rise is complete                                          damping
    ============== ============================================================= ============
    """

    name = "pid"

    def __init__(self, settings: PidSettings | None = None,
                 estimator: Estimator | None = None) -> None:
        """``estimator``: what filters the sensors before the PID reads them (the backlash
        Kalman filter by default; :class:`OraclePid` reads the exact signals)."""
        self.settings = settings or PidSettings()
        self.estimator = estimator if estimator is not None or self.reference_row else (
            BacklashKalman())
        self.estimator_name = ("own lash-position integrators" if self.estimator is None else
                               f"own lash-position integrators on the {self.estimator.name}'s "
                               "speeds")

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
        self.design: PidDesign = design_gains(context.params, context.gear, context.sample_time)
        self.model = PidModel.build(context, self.design)
        m = self.model
        r0 = context.initial_request
        self._last = r0
        self.pipeline: deque[float] = deque([r0] * m.delay_steps, maxlen=m.delay_steps)
        self._prev_request = r0
        self._lash = _Lash(side=1.0 if r0 >= 0 else -1.0)
        self._lash.phi_transmission = self._lash.side * m.transmission_half_gap
        self._trav = _Traversal(target=self._lash.side)
        self._lead = _Lead()
        self._pid = _Pid()
        self._timeouts: list[str] = []  # traversals handed to damping by traversal_timeout
        self._slip = SlipGuard(self.settings.slip_limit)
        self.mode = Mode.DAMPING
        self.estimate: Estimate | None = None
        self._faults = FaultGuard()
        self._filtering = self.estimator is not None and context.sensors.kind != "ideal"
        if self._filtering:  # exact signals have nothing to filter
            self.estimator.reset(context.estimator_context())
        self._crossing = (self._crossing_model(context)
                          if self.settings.landing_guard > 0 else None)

    def _crossing_model(self, context: ControllerContext) -> CrossingModel | None:
        """The tip-in crossing's model (:mod:`torqueshape.controllers.pid_plan`), or None
        where the plant has no preloaded point to take the ring from."""
        try:
            ring = transmission_open_ring(context.params, context.gear, REFERENCE_ENGINE_SPEED)
        except ValueError:  # OperatingPointError, ParameterError
            return None
        m = self.model
        L = m.lumped
        omega = 2.0 * math.pi * ring.frequency_hz
        T = context.sample_time
        return CrossingModel(
            sample_time=T, delay_steps=m.delay_steps, time_constant=m.time_constant,
            stiffness=L.stiffness, damping=L.damping, inertia_engine=L.inertia_engine,
            inertia_wheel=L.inertia_wheel, inertia_gap=m.inertia_transmission_gap,
            gap=2.0 * m.transmission_half_gap,
            ring_frequency=omega * math.sqrt(1.0 - ring.damping_ratio**2),
            ring_decay=omega * ring.damping_ratio, pre_push=self.settings.pre_push,
            rate_step=self.settings.torque_rate_limit * T, motoring=m.motoring,
            full_load=m.full_load)

    # ---- read-outs -------------------------------------------------------------------
    @property
    def plan(self) -> Plan | None:
        """The landing guard's plan for the last tip-in (None: none made, or none landed
        soft enough, and the push was left alone)."""
        return None if self._trav.plan is None else self._trav.plan[1]

    @property
    def crossing(self) -> CrossingModel | None:
        """The tip-in crossing's model the landing guard plans on (None: guard off)."""
        return self._crossing

    def own_fallbacks(self) -> list[str]:
        return [*self._timeouts, *self._slip.events, *self._faults.events]

    def sensor_faults(self) -> list[str]:
        return list(self.estimate.faults) if self.estimate is not None else []

    def _filtered(self, t: float, measurement: Measurement) -> Measurement:
        """The measurement with the estimator's engine and wheel speeds (delay-compensated,
        engine-side ω̂₁ and ω̂₂/(i_t·i_fd)) and delivered torque T̂; the turbine and output
        speeds as measured. On ideal (exact) signals, the measurement itself."""
        if not self._filtering:
            return measurement
        e = self.estimate = self.estimator.update(t, measurement, self._last)
        wheel = float(e.x[1]) / self.model.total_ratio
        return replace(measurement, engine_speed=float(e.x[0]), wheel_speed_left=wheel,
                       wheel_speed_right=wheel, delivered_torque_estimate=float(e.x[3]))

    def _safe(self, t: float, driver_request: float) -> float | None:
        """While a sensor is faulty: the request at ``fault_rate`` from the last command
        (:class:`FaultGuard`); None while the sensors are healthy."""
        if not self._faults.degraded(t, self.estimate):
            return None
        return rate_limit(self._last, driver_request, self.settings.fault_rate,
                          self.context.sample_time)

    def applied(self, command: float, own: bool) -> None:
        """A refused or failed step: the pipeline (the engine delay's commands) holds the
        fallback's command."""
        self._hold_applied(self.pipeline, command, own)

    # ---- the gaps --------------------------------------------------------------------
    def _predicted_speed(self, y: float, delivered: float, hold: float, j: float,
                         loaded: bool) -> float:
        """y plus the relative speed the torque already on its way will add.

        The lag is stepped exactly through the commands still in the delay line (each held one
        period: T⁺ = c + (T − c)·e^{−T/τ}, its integral over the period in closed form), then
        left to relax to the hold torque (residual impulse (T − hold)·τ). While the start flank
        is still loaded (``loaded``), torque on the wrong side of the hold level only presses
        it, so only the part beyond hold counts.
        """
        T, tau = self.context.sample_time, self.model.time_constant
        s = self._trav.target
        e = math.exp(-T / tau)
        level, impulse = delivered, 0.0
        for c in self.pipeline:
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

        The pinion bearing's viscous loss (b_p·ω_e/i_t²) is counted when the final drive is
        the last gap (tip-in): without it the crossing slows down, and in the high gears turns
        back. When it is the first (tip-out) it is left out: the torque that holds it is still
        in the pipeline when the final drive closes, and that torque throws the engine side
        back in the transmission's gap behind it."""
        m = self.model
        drag = 0.0
        if self._stage_gap_is_fd():
            visc = m.drag_damping_last if self._trav.stage == 1 else m.drag_damping_first
            drag = m.drag_torque * (1.0 if w_e >= 0 else -1.0) + visc * w_e
        a_w = -float(m.road(m.total_ratio * w_wheel)) / m.inertia_wheel
        return drag + self._inertia() * a_w

    def _brake_torque(self, sg: float) -> float:
        """The torque that decelerates hardest towards a flank on side ``sg``."""
        return self.model.motoring if sg > 0 else self.model.full_load

    def _stage_gap_is_fd(self) -> bool:
        return (self._trav.stage == 1) == (self._trav.target > 0)

    def _gaps(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """((gap, moving inertia, landing speed) crossed first, then second), engine side.
        A tip-in opens the transmission first (the final drive stays loaded by the wheels), a
        tip-out the final drive first. Each gap lands at ``landing_clunk`` at its own output
        shaft: × i_t (transmission) or × i_t·i_fd (final drive) at the engine side."""
        m, s = self.model, self.settings
        tx = (2 * m.transmission_half_gap, m.inertia_transmission_gap,
              s.landing_clunk * abs(m.ratio))
        fd = (m.final_drive_gap, m.inertia_final_drive_gap,
              s.final_drive_landing_clunk * abs(m.total_ratio))
        return (tx, fd) if self._trav.target > 0 else (fd, tx)

    def _landing_speed(self) -> float:
        """The landing speed at the next flank. At the first flank no faster than the second
        gap can still be crossed in the time the torque takes to arrive (gap / (delay + lag)):
        on a tip-out the short transmission gap follows the final drive's, and an engine side
        arriving fast from the first would hit the second before any braking torque acts."""
        gaps = self._gaps()
        if self._trav.stage == 1:
            return gaps[1][2]
        return min(gaps[0][2], max(gaps[1][2], gaps[1][0] / self.model.pipeline_time))

    def _inertia(self) -> float:
        return self._gaps()[self._trav.stage][1]

    def _flank(self) -> float:
        """Lash position of the next flank on the way to the target side."""
        s = self._trav.target
        if self._trav.stage == 0:
            return -s * self.model.half_gap + s * self._gaps()[0][0]
        return s * self.model.half_gap

    def _rise_start(self, hold: float, sg: float, ff: float) -> float:
        """The command the rise starts from: the preload ("ramp", "zv"), or hold + R·τ, which
        through the lag starts the delivered torque rising at R with no lagging start (no
        further than the request: a smaller change is a step, its lag the whole rise)."""
        if self.settings.shaper == "rate":
            step = min(self.settings.rise_rate * self.model.time_constant,
                       max(sg * (ff - hold), 0.0))
            return hold + sg * step
        return hold + sg * self.settings.contact_preload

    def _limit(self, cmd: float) -> float:
        step = self.settings.torque_rate_limit * self.context.sample_time
        cmd = min(max(cmd, self._last - step), self._last + step)
        return min(max(cmd, self.model.motoring), self.model.full_load)

    def _guarded_plan(self, x: _Step, hold: float) -> Plan | None:
        """The fastest push into the transmission's gap whose predicted landing is at most
        max(landing_clunk, landing_guard × the pedal's own predicted landing). ``hold``: the
        transmission's gap's hold torque."""
        c, m = self._crossing, self.model
        road = float(m.road(m.total_ratio * x.wheel_speed))
        theta = c.contact_twist(x.delivered, road)
        target = self.settings.landing_clunk * abs(m.ratio)
        pedal = pedal_landing(c, x.request, x.rate, x.delivered, theta, x.y, road)
        if pedal is not None:
            target = max(target, self.settings.landing_guard * pedal)
        return plan_push(c, list(self.pipeline), self._last, hold,
                         hold + self.settings.push_torque, x.delivered, theta, x.y, road,
                         target)

    # ---- the step --------------------------------------------------------------------
    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        measurement = self._filtered(t, measurement)
        x = self._observe(t, measurement, driver_request)
        safe = self._safe(t, driver_request)
        if safe is not None or self._slip.slipping(t, measurement):
            # a faulty sensor, or the model's locked clutch does not hold
            cmd = self._limit(driver_request if safe is None else safe)
            self.pipeline.append(cmd)
            self._issued += 1
            self._last = cmd
            return cmd
        trav = self._trav
        cmd = driver_request
        if trav.contact_at is not None and t >= trav.contact_at:
            # the predicted contact is due: anchor the lash estimate on the flank, as a
            # detected contact does, before anything may start from it
            self._lash.phi, trav.contact_at = self._lash.side * self.model.half_gap, None
        if self.mode in (Mode.DAMPING, Mode.RAMP):
            self._start_traversal_if_due(x)
        if self.mode in (Mode.PUSH, Mode.APPROACH):
            cmd = self._traverse(x)
        if self.mode is Mode.RAMP:
            cmd = self._ramp(x)
        if self.mode is Mode.DAMPING:
            cmd = self._damp(x)
        cmd = self._limit(cmd)
        self.pipeline.append(cmd)
        self._issued += 1
        self._last = cmd
        return cmd

    def _observe(self, t: float, measurement: Measurement, request: float) -> _Step:
        """Read the sensors, integrate the lash estimates, form the feed-forward and the hold
        torque of the gap ahead."""
        T, m, lash = self.context.sample_time, self.model, self._lash
        w_e = measurement.engine_speed
        y = w_e - m.total_ratio * measurement.wheel_speed
        delivered = measurement.delivered_torque_estimate
        if lash.phi is None:
            lash.phi = lash.side * m.half_gap + delivered / m.stiffness
        else:
            lash.phi += T * y
        y_tx = (measurement.transmission_input_speed
                - m.ratio * measurement.transmission_output_speed)
        if self.mode in (Mode.DAMPING, Mode.RAMP):
            lash.phi_transmission = lash.side * m.transmission_half_gap
        else:
            lash.phi_transmission += T * y_tx
        rate = (request - self._prev_request) / T
        self._prev_request = request
        ff = request + self._lead_term(request, rate)
        hold = self._hold_torque(w_e, measurement.wheel_speed)
        return _Step(t, y, y_tx, w_e, measurement.wheel_speed, delivered, request, rate, ff,
                     hold)

    def _lead_term(self, request: float, rate: float) -> float:
        """The feed-forward's lead: the request extrapolated over the engine's delay and lag,
        lead·(delay + lag)·ṙ, so the delivered torque follows a ramping request instead of
        trailing it. On only where the lag costs a traversal: once the request, heading for
        the other flank, is a pipeline's worth of its own change from the trigger band, and
        through the traversal and its rise until the request stops moving; elsewhere it would
        only make the pedal sharper than the engine's own. It leaves as a ramp over
        ``lead_release`` shuffle periods, not in one step: the step would excite the shuffle,
        a ramp of one period leaves it at rest (as the "ramp" rise does)."""
        s, lead_state, side = self.settings, self._lead, self._lash.side
        t_pipe = self.model.pipeline_time
        coming = (-side * rate > s.trigger_rate
                  and side * request < s.anticipation + t_pipe * abs(rate))
        if self.mode in (Mode.PUSH, Mode.APPROACH, Mode.RAMP) or coming:
            lead_state.on = True
        elif abs(rate) < s.trigger_rate:
            lead_state.on = False
        term = (s.lead if lead_state.on else 0.0) * t_pipe * rate
        if abs(term) < abs(lead_state.term) and term * lead_state.term >= 0:
            fall = lead_state.peak * self.context.sample_time / (
                s.lead_release * self.model.shuffle_period)
            term = math.copysign(max(abs(lead_state.term) - fall, abs(term)), lead_state.term)
        else:
            lead_state.peak = abs(term)
        lead_state.term = term
        return term

    def _start_traversal_if_due(self, x: _Step) -> None:
        """damping/ramp → push: the request is across zero, or heading there fast within
        ``anticipation`` of it, and no predicted contact is still pending."""
        s, other = self.settings, -self._lash.side
        heading = other * x.rate > s.trigger_rate and other * x.request > -s.anticipation
        if (other * x.request > 0 or heading) and self._trav.contact_at is None:
            # the count of periods heading back carries over: a new traversal's first period
            # adds to it, as the last one's did
            self._trav = _Traversal(target=other, t_mode=x.t, t_start=x.t,
                                    backing=self._trav.backing)
            self.mode = Mode.PUSH

    def _gap_ahead(self, x: _Step) -> tuple[float, float, bool]:
        """(distance to the next flank, speed across the gap ahead, whether that gap is the
        final drive's), engine side."""
        trav, lash = self._trav, self._lash
        sg, fd_gap = trav.target, self._stage_gap_is_fd()
        if fd_gap:
            remaining = sg * (self._flank() - lash.phi)
        else:
            # the transmission's own gap, from its own sensor pair: the lumped estimate also
            # carries the shafts' twist, and loses the gap after an unplanned contact with
            # its far flank (a traversal that turned back)
            tx_half = self.model.transmission_half_gap
            remaining = sg * (sg * tx_half - lash.phi_transmission)
        yg = x.y
        if fd_gap and trav.stage == 1:
            # the final drive's gap, crossed second (tip-in): while the transmission is still
            # open its gap speed joins this crossing only with the momentum it carries
            # (J_tx·y_tx shared over J_fd), not whole as the lumped y counts it
            m = self.model
            yg = x.y - x.y_transmission * (
                1.0 - m.inertia_transmission_gap / m.inertia_final_drive_gap)
        return remaining, yg, fd_gap

    def _braking_curve(self, hold: float, remaining: float, yg: float, v: float,
                       fd_gap: bool) -> tuple[float, float]:
        """(reference speed towards the flank, landing speed): as fast as the deceleration
        the approach can command still slows the engine side to the landing speed by the flank,
        from where it will be once the torque arrives."""
        s, sg, j = self.settings, self._trav.target, self._inertia()
        t_pipe = self.model.pipeline_time
        ahead = max(remaining - 0.5 * (max(sg * yg, 0.0) + max(sg * v, 0.0)) * t_pipe, 0.0)
        # the deceleration the approach can command: towards the brake torque, but no more
        # than push_torque past hold (the correction's clip), else the curve promises braking
        # the loop never asks for (a tip-out would count on braking with full load)
        margin = min(max(sg * (hold - self._brake_torque(sg)), 0.0), s.push_torque)
        brake = s.brake_fraction * margin / j
        v_land = self._landing_speed()
        if fd_gap:
            # self-consistent: the speed v whose own travel during the pipeline still leaves
            # room to brake, v² = v_l² + 2a·(d − ½(y + v)·t_p), solved for v
            h = 0.5 * brake * t_pipe
            rest = max(remaining - 0.5 * max(sg * yg, 0.0) * t_pipe, 0.0)
            return max(v_land, -h + math.sqrt(h * h + v_land**2 + 2.0 * brake * rest)), v_land
        # the transmission's gap keeps v from the travel of the speed predicted now
        return math.sqrt(v_land**2 + 2.0 * brake * ahead), v_land

    def _traverse(self, x: _Step) -> float:
        """push/approach: drive the predicted speed onto the braking curve of the gap ahead;
        then the stage and mode changes of the transition table."""
        s, trav, t = self.settings, self._trav, x.t
        # a traversal starting now: the hold torque observed was the old target's gap's
        hold = self._hold_torque(x.engine_speed, x.wheel_speed) if trav.t_start == t else x.hold
        j = self._inertia()
        loaded = trav.stage == 0 and self.mode is Mode.PUSH and not trav.turned
        sg = trav.target
        remaining, yg, fd_gap = self._gap_ahead(x)
        v = self._predicted_speed(yg, x.delivered, hold, j, loaded)
        speed, v_land = self._braking_curve(hold, remaining, yg, v, fd_gap)
        if sg * v >= speed:
            self.mode = Mode.APPROACH
        gain_time = s.push_gain_time if self.mode is Mode.PUSH else s.speed_gain_time
        correction = j / gain_time * (sg * speed - v)
        cmd = hold + min(max(correction, -s.push_torque), s.push_torque)
        if (self._crossing is not None and sg > 0 and trav.stage == 0 and not fd_gap
                and not trav.turned):
            cmd = self._guard(x, cmd, hold)
        self._advance(x, hold, remaining, yg, speed, v_land)
        self._turn_back_or_give_up(x)
        return cmd

    def _guard(self, x: _Step, cmd: float, hold: float) -> float:
        """Tip-in, the transmission's gap: no more than the guarded plan's push (a check on
        the braking curve's deadbeat push, whose rate-limited pulse overshoots what its
        prediction asked for)."""
        trav = self._trav
        if trav.plan is None:
            trav.plan = (x.t, self._guarded_plan(x, hold))
        t_plan, plan = trav.plan
        if plan is None:
            return cmd
        k = round((x.t - t_plan) / self.context.sample_time)
        if k >= plan.pulse_periods and self.mode is Mode.PUSH:
            self.mode = Mode.APPROACH  # the planned pulse is out
        return min(cmd, plan.commands[min(k, len(plan.commands) - 1)])

    def _advance(self, x: _Step, hold: float, remaining: float, yg: float, speed: float,
                 v_land: float) -> None:
        """The next stage or the rise: pre-push (tip-in), torque arriving with the contact,
        or the flank passed (or the speed collapsed near it)."""
        s, trav, t = self.settings, self._trav, x.t
        sg, t_pipe = trav.target, self.model.pipeline_time
        lead = max(sg * yg, 0.0) * t_pipe
        # the rise is timed to arrive with the contact: the "rate" step acts after the delay
        # (its lag is part of the design), the "ramp" after delay and lag
        t_rise = (self.model.delay_steps * self.context.sample_time if s.shaper == "rate"
                  else t_pipe)
        arriving = (trav.stage == 1 and remaining <= max(sg * yg, 0.0) * t_rise
                    and sg * yg >= 0.5 * v_land)
        past = remaining <= 0
        collapsed = (remaining < 0.3 * self._gaps()[trav.stage][0]
                     and sg * yg < 0.3 * speed and t - trav.t_mode > 0.05
                     and self.mode is Mode.APPROACH)
        if (s.pre_push > 0 and sg > 0 and trav.stage == 0 and sg * yg > 0
                and remaining <= s.pre_push * lead):
            # the final drive's push, issued now, arrives with the transmission's closure
            trav.stage, trav.t_mode = 1, t
            self.mode = Mode.PUSH
            return
        if arriving:
            # torque commanded now arrives with the contact: start the shaped rise here, from
            # the preload, so the flanks are pressed together as they meet
            self._lash.side = sg
            self._begin_ramp(t, hold, x.feed_forward)
            trav.contact_at = t + remaining / max(sg * yg, 1e-6)
        elif past or collapsed:
            if trav.stage == 0:
                trav.stage, trav.t_mode = 1, t
            else:
                self._lash.side = sg
                self._lash.phi = sg * self.model.half_gap
                self._begin_ramp(t, hold, x.feed_forward)

    def _begin_ramp(self, t: float, hold: float, ff: float) -> None:
        self.mode, self._trav.t_mode = Mode.RAMP, t
        self._trav.ramp_from = self._rise_start(hold, self._trav.target, ff)

    def _turn_back_or_give_up(self, x: _Step) -> None:
        """A pedal tap turns the traversal back; a request beyond −anticipation on the start
        side, or a traversal over ``traversal_timeout``, hands over to damping."""
        s, trav, t = self.settings, self._trav, x.t
        sg, T = trav.target, self.context.sample_time
        trav.backing = trav.backing + 1 if sg * x.rate < -s.trigger_rate else 0
        crossing = self.mode in (Mode.PUSH, Mode.APPROACH)
        if (crossing and trav.backing * T >= s.turn_back_time - 1e-9
                and sg * x.request < s.anticipation):
            # the request turned back before this traversal ended (a pedal tap): cross back
            # from where the driveline is. The same two gaps in the other order: the one being
            # crossed first, then, if the first was already closed, that one.
            trav.target = -sg
            trav.stage = 1 if trav.stage == 0 else 0
            trav.t_mode = trav.t_start = t
            trav.turned = True
            self.mode = Mode.PUSH
        elif sg * x.request < -s.anticipation:  # the driver changed his mind
            self.mode = Mode.DAMPING
        elif crossing and t - trav.t_start > s.traversal_timeout:
            # the estimate lost the gap (a crossing that turned back, a rattle): damping takes
            # over rather than holding the approach torque indefinitely
            self.mode = Mode.DAMPING
            self._lash.side = sg
            self._pid.restart(x.y)
            self._timeouts.append(f"t = {t:.3f} s: traversal not done after "
                                  f"{s.traversal_timeout:g} s, handed to damping")

    def _ramp(self, x: _Step) -> float:
        """ramp: the rise from contact (``shaper``), then a bumpless hand-over to damping."""
        s, trav, m = self.settings, self._trav, self.model
        ff, elapsed = x.feed_forward, x.t - trav.t_mode
        if s.shaper == "rate":
            span = abs(ff - trav.ramp_from)
            done = s.rise_rate * elapsed
            frac = 1.0 if span <= done else done / span
        elif s.shaper == "ramp":
            frac = min(1.0, elapsed / m.shuffle_period)
        else:  # zero-vibration shaper: A₁ = 1/(1+K) now, the rest half a period later
            frac = 1.0 if elapsed >= 0.5 * m.shuffle_period else m.zv_first
        cmd = trav.ramp_from + frac * (ff - trav.ramp_from)
        if frac >= 1.0:
            self.mode = Mode.DAMPING
            self._pid.restart(x.y)
        return cmd

    def _damp(self, x: _Step) -> float:
        """damping: u = clip(r_ff) + u_fb, u_fb = −(K_p·y + K_d·ẏ_f + K_i·∫y), never across to
        the other flank's side."""
        s, d, pid, m = self.settings, self.design, self._pid, self.model
        T, y = self.context.sample_time, x.y
        a = d.derivative_filter / (d.derivative_filter + T)
        b = 1.0 / (d.derivative_filter + T)
        pid.derivative = a * pid.derivative + b * (y - pid.y_prev)
        pid.y_prev = y
        u_fb = -(d.kp * y + d.kd * pid.derivative + d.ki * pid.integral) if s.damping else 0.0
        # the feed-forward within the limits first: a request beyond full load would otherwise
        # saturate the sum and leave the feedback no authority on either side
        ff_held = min(max(x.feed_forward, m.motoring), m.full_load)
        raw = ff_held + u_fb
        # ...but never across to the other flank's side: near zero load a feedback swing would
        # open the lash, and the gap's speed fed back as twist rate keeps it rattling
        side = self._lash.side
        floor = side * min(s.contact_preload, side * ff_held)
        if side * raw < side * floor:
            raw = floor
        if m.motoring < raw < m.full_load:  # anti-windup: integrate only when unsaturated
            pid.integral += T * y
        return raw


class OraclePid(ActiveDampingPid):
    """``pid-oracle``: the same PID on exact signals and the truck's own parameters, no
    estimator — a reference row."""

    name = "pid-oracle"
    reference_row = True

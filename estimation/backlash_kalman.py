"""A mode-aware Kalman filter of the lash position, twist and speeds from production sensors.

In the manner of Lagerberg & Egardt's backlash estimators: one linear Kalman filter per mode of
the piecewise-affine reduced model (:mod:`torqueshape.estimation.model`), the mode chosen from
the estimated lash angle φ̂, so in contact φ̂ follows the shaft torque the speeds and the torque
signal imply, and in the gap it integrates ω̂₁ − ω̂₂.

The half gap α is a state of the filter (:mod:`torqueshape.estimation.model`): the lash-size
estimate, learned from each traversal, since φ̂ travels by the measured speeds' integral and the
next contact's twist then shows where its flank was.

Entering a gap (leaving a flank) switches the mode as soon as φ̂ crosses the flank. Closing one
does not: near the flank ahead (``closure_window``) two hypotheses are scored each period on
this sample's measurement, (a) the gap goes on, (b) it has closed (the pseudo-measurement
"φ at the flank", the mode beyond it), by their log-likelihoods ℓ
(:mod:`torqueshape.estimation.kalman_step`). A CUSUM g ← max(0, g + ℓ_b − ℓ_a) above
``impact_threshold`` takes the closure, and the filter carries on from (b)'s update: a gap
smaller than α̂ is seen there. Past the flank by ``closure_overrun``·α̂ without it, the filter
closes anyway.

A closure at a relative speed too low to show in the speeds can go unseen: the controller then
finds the driveline stalled short of the flank it believes ahead and says so
(:meth:`BacklashKalman.assume_closed`). The filter takes that flank as closed and puts φ̂ on
it, φ = w·α̂ with φ's covariance that of w·α̂; α̂ is left as it was, because the controllers
place their flanks at their model's gap, and a smaller α̂ alone would leave them short of
their own flank still.

Sensor faults (:mod:`torqueshape.estimation.faults`) remove a channel from the update; the
estimate is ``healthy`` while no channel is out and the wheel speeds are usable. While the
lock-up clutch slips (crank and turbine apart by more than ``slip_limit``) the model does
not hold and no channel is judged.
"""

from __future__ import annotations

import math

import numpy as np

from torqueshape.core.jit import Buffered
from torqueshape.estimation.base import Estimate, Estimator, EstimatorContext, Measurement
from torqueshape.estimation.faults import ChannelMonitor, WheelCheck
from torqueshape.estimation.kalman_step import kalman_step_function
from torqueshape.estimation.model import (
    CHANNELS,
    ESTIMATOR_MODES,
    EstimatorModel,
    EstimatorSettings,
    build_estimator_model,
)

__all__ = ["START_SPREAD", "BacklashKalman"]

_CONTACTS = ("negative", "positive")
#: 1 σ of the settled start, by state (others 0.5; the half gap's from the settings): the
#: speeds as read, the twist of the load, the torque as held
START_SPREAD = {"engine_speed": 0.2, "wheel_speed_reflected": 0.2, "lash_angle": 0.005,
                "delivered_torque": 1.0, "signal_offset": 10.0, "engine_disturbance": 5.0,
                "wheel_disturbance": 5.0}


class BacklashKalman(Estimator):
    """The filter of the module docstring; ``reset`` with the controller's own model."""

    name = "backlash Kalman filter"

    def __init__(self, settings: EstimatorSettings | None = None,
                 hub_lag_periods: int | None = None) -> None:
        """``hub_lag_periods``: the hub speed's line fixed at this length (the C module's
        layout, :func:`~torqueshape.estimation.model.build_estimator_model`); None: sized
        for the start speed."""
        self.settings = settings or EstimatorSettings()
        self.hub_lag_periods = hub_lag_periods

    def reset(self, context: EstimatorContext) -> None:
        self.context = context
        self.model: EstimatorModel | None = None
        self.events: list[str] = []
        self.closures: list[tuple[float, str]] = []  # (t, the flank closed: a mode name)
        st = self.settings
        self._wheels = WheelCheck(st.frozen_periods)
        floors = np.array([st.fault_floor_speed] * 4 + [st.fault_floor_torque])
        periods = np.array([st.fault_periods] * 4 + [1])  # a torque signal's jump at once
        self._monitor = ChannelMonitor(CHANNELS, st.fault_gate, periods, floors)

    # -- start ------------------------------------------------------------------------------
    def _start(self, measurement: Measurement, applied: float) -> None:
        """Build the model at the measured engine speed and start from the settled state the
        first sample implies: speeds equal, torque the command held, the twist its load."""
        c, st = self.context, self.settings
        w = measurement.engine_speed
        if not (math.isfinite(w) and w > 1.0):
            w = measurement.transmission_input_speed
        w = w if math.isfinite(w) and w > 1.0 else 150.0
        m = build_estimator_model(c.params, c.gear, c.sample_time, c.sensors, st, w,
                                  self.hub_lag_periods)
        self.model, L = m, m.lumped
        applied = self._engine_range(applied, w)
        road = float(L.road_torque(w))
        j_tot = L.inertia_engine + L.inertia_wheel
        shaft = L.inertia_wheel * (applied - L.engine_damping * w - road) / j_tot + road
        side = 1.0 if shaft >= 0 else -1.0
        x = np.zeros(len(m.state_names))
        x[:4] = (w, w, side * m.half_gap + shaft / L.stiffness, applied)
        x[4:4 + m.delay_steps] = applied
        signal = measurement.delivered_torque_estimate
        x[m.index("signal_offset")] = signal - applied if math.isfinite(signal) else 0.0
        x[m.index("half_gap")] = m.half_gap
        for k, name in enumerate(m.state_names):
            if name.startswith("torque_signal_lag_"):
                x[k] = x[3] + x[m.index("signal_offset")]
            elif name.startswith("hub_speed_lag_"):
                x[k] = w
        spread = START_SPREAD | {"half_gap": st.initial_lash_spread * m.half_gap}
        self.x = x
        self.P = np.diag([spread.get(k, 0.5) ** 2 for k in m.state_names])
        self.mode = "positive" if side > 0 else "negative"
        self._cusum = 0.0
        self._age = m.hub_age(w)  # the hub speed's age this period [periods]
        self._ages = m.speed_ages(self.mode, x)  # the tooth speeds' ages [periods]
        self._steps: dict[tuple, Buffered] = {}
        self._C: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def _engine_range(self, command: float, engine_speed: float) -> float:
        """The command clipped to what the engine delivers: motoring … full load at the
        engine's speed [N·m] (the model's lag state follows what is delivered)."""
        si = self.context.params.si
        top = float(si.full_load_torque_at(max(engine_speed, 1.0)))
        return min(max(command, self.context.params.engine.motoring_torque), top)

    # -- one period -------------------------------------------------------------------------
    def update(self, t: float, measurement: Measurement, applied: float) -> Estimate:
        if self.model is None or not (np.all(np.isfinite(self.x))
                                      and np.all(np.isfinite(self.P))):
            if self.model is not None:
                self.events.append(f"t = {t:.3f} s: estimator restarted (non-finite state)")
            self._start(measurement, applied)
            return self.estimate()
        applied = self._engine_range(applied, float(self.x[0]))
        self._advance(t, self._channels(t, measurement), applied)
        return self.estimate()

    def _channels(self, t: float, me: Measurement) -> np.ndarray:
        m = self.model
        hub = self._wheels(t, me.wheel_speed_left, me.wheel_speed_right, self.events)
        return np.array([me.engine_speed, me.transmission_input_speed,
                         me.transmission_output_speed * m.gear_ratio, hub * m.total_ratio,
                         me.delivered_torque_estimate])

    def _run(self, x: np.ndarray, P: np.ndarray, mode_a: str, mode_c: str, u: float, y, valid):
        """One predict–update with the transition of ``mode_a`` and the measurement rows of
        ``mode_c`` (the hub and the tooth speeds read at this period's ages; the rows' constant
        taken off ``y``): (x⁺, P⁺, x⁻, ν, S, ℓ)."""
        key = (mode_a, mode_c, self._age, self._ages)
        step = self._steps.get(key)
        if step is None:  # one bound Function per mode pair and age: tables written once
            m = self.model
            step = self._steps[key] = Buffered(kalman_step_function(len(self.x), len(CHANNELS)))
            step(x, P, u, y, valid, m.A[mode_a], m.B, m.f[mode_a], m.Q, self._rows(mode_c)[0],
                 m.R[mode_c])
        xn, Pn, prior, nu, S, score = step(x, P, u, y - self._rows(mode_c)[1], valid)
        return xn.ravel(), Pn, prior.ravel(), nu.ravel(), S, float(score.ravel()[0])

    def _rows(self, mode: str) -> tuple[np.ndarray, np.ndarray]:
        """(C, c) of ``mode`` at this period's ages, y = C·x + c, each pair built once."""
        key = (mode, self._age, self._ages)
        if key not in self._C:
            m = self.model
            self._C[key] = (m.measurement_rows(mode, self._age, self._ages),
                            m.measurement_offset(mode, self._ages))
        return self._C[key]

    @property
    def half_gap(self) -> float:
        return float(self.x[self.model.index("half_gap")])

    def _advance(self, t: float, measured: np.ndarray, u: float) -> None:
        """One period: the fault checks on this sample against the prior (the channels as
        measured, those left out included, so they can come back), the closure test near a
        flank ahead, and the update on the channels still valid."""
        m = self.model
        self._age = m.hub_age(float(self.x[1]))
        i_phi = m.index("lash_angle")
        natural = m.mode_of(float(self.x[i_phi]), self.half_gap)
        self._ages = m.speed_ages(self.mode, self.x)
        mode = self._hold(natural)
        self._check_faults(t, measured, self.mode, mode, u)
        valid = self._monitor.valid(measured)
        y = np.where(valid > 0, measured, 0.0)
        xa, Pa, prior, _nu, _S, score_a = self._run(self.x, self.P, self.mode, mode, u, y, valid)
        ahead = self._closure_ahead(prior)
        if ahead is not None:
            xb, Pb = self._closed(*ahead)
            out_b = self._run(xb, Pb, ahead[1], ahead[1], u, y, valid)
            self._cusum = max(0.0, self._cusum + out_b[5] - score_a)
            if self._cusum > self.settings.impact_threshold:
                self.closures.append((t, ahead[1]))
                self._cusum = 0.0
                self._enter(ahead[1], out_b[0], out_b[1])
                return
        else:
            self._cusum = 0.0
        if natural in _CONTACTS and mode not in _CONTACTS and self._overrun(prior[i_phi]):
            mode = natural
        self._enter(mode, xa, Pa)

    def _closed(self, flank_weight: float, beyond: str) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) of the last sample given that the flank ahead closed within the period since:
        the pseudo-measurement φ − w·α = −d·v·T/2, variance (v·T)²/12 + (1e-3 rad)², v = abs(ω̂₁ −
        ω̂₂), d its sign, w the flank's weight on α (±1 the contacts, the sub-gap flank's
        share). It moves φ̂ and α̂ as their covariance says: how far the traversal has gone is
        known better than where the flank is. A flank φ̂ has passed already closed late: the
        gap is wider than α̂, which the contact's dynamics then show (α is a state there)."""
        m = self.model
        i_phi, i_a = m.index("lash_angle"), m.index("half_gap")
        v = float(self.x[0] - self.x[1])
        h = np.zeros(len(self.x))
        h[i_phi], h[i_a] = 1.0, -flank_weight
        if v * (flank_weight * self.x[i_a] - self.x[i_phi]) <= 0:
            return self.x, self.P  # φ̂ is past it already: the travel stands, α̂ learns in contact
        z = -0.5 * v * m.sample_time
        r = (v * m.sample_time) ** 2 / 12.0 + 1e-6
        s = float(h @ self.P @ h) + r
        k = self.P @ h / s
        x = self.x + k * (z - float(h @ self.x))
        P = self.P - np.outer(k, h @ self.P)
        return x, 0.5 * (P + P.T)

    def assume_closed(self, t: float, direction: float) -> Estimate | None:
        """The flank ahead in ``direction`` taken as closed (module docstring); None in a
        contact or when φ̂ is past that flank already."""
        if self.model is None or self.mode in _CONTACTS:
            return None
        weight, beyond = self._flank_ahead(direction)
        m = self.model
        i_phi, i_a = m.index("lash_angle"), m.index("half_gap")
        if direction * (weight * self.x[i_a] - self.x[i_phi]) <= 0:
            return None
        x, P = self.x.copy(), self.P.copy()
        x[i_phi] = weight * x[i_a]  # φ = w·α: φ̂ on the flank, α̂ as it was
        P[i_phi, :] = P[:, i_phi] = weight * P[i_a, :]
        P[i_phi, i_phi] = weight**2 * P[i_a, i_a] + 1e-6
        self.closures.append((t, beyond))
        self._cusum = 0.0
        self._enter(beyond, x, 0.5 * (P + P.T))
        return self.estimate()

    def _direction(self) -> float:
        return 1.0 if self.x[0] - self.x[1] >= 0 else -1.0

    def _weights(self) -> dict[str, tuple[float, float]]:
        """Each mode's (lower, upper) flank as a multiple of α̂."""
        w = self.model.sub_gap_flank(1.0)
        return {"negative": (-math.inf, -1.0), "gap_transmission": (-1.0, w),
                "gap_final_drive": (w, 1.0), "positive": (1.0, math.inf)}

    def _flank_ahead(self, direction: float) -> tuple[float, str]:
        """(the flank ahead's weight on α̂, the mode beyond it) from this gap mode, moving in
        ``direction`` (±1)."""
        lo, hi = self._weights()[self.mode]
        step = 1 if direction > 0 else -1
        return (hi if step > 0 else lo), ESTIMATOR_MODES[ESTIMATOR_MODES.index(self.mode) + step]

    def _hold(self, natural: str) -> str:
        """The mode this period: the natural one (from φ̂), unless that closes a flank from a
        gap, which waits for the closure test or the overrun."""
        if self.mode in _CONTACTS or natural == self.mode:
            return natural
        return self.mode

    def _closure_ahead(self, prior: np.ndarray) -> tuple[float, str] | None:
        """(the flank ahead's weight on α̂, the mode beyond it) while the closure test should
        run: in a gap, within ``closure_window`` of that region's width from the flank, or
        past it."""
        if self.mode in _CONTACTS:
            return None
        lo, hi = self._weights()[self.mode]
        d = self._direction()
        weight, beyond = self._flank_ahead(d)
        a = self.half_gap
        phi = float(prior[self.model.index("lash_angle")])
        if d * (weight * a - phi) > self.settings.closure_window * (hi - lo) * a:
            return None
        return weight, beyond

    def _overrun(self, phi: float) -> bool:
        lo, hi = self._weights()[self.mode]
        a = self.half_gap
        over = self.settings.closure_overrun * a
        return phi > hi * a + over or phi < lo * a - over

    def _enter(self, mode: str, x: np.ndarray, P: np.ndarray) -> None:
        self.mode, self.x, self.P = mode, x, P

    def _check_faults(self, t: float, y: np.ndarray, mode_a: str, mode_c: str,
                      u: float) -> None:
        """The channel gates on this sample against the prior ŷ⁻ = C (A x + B u + f) and its
        spread, before the update uses it; except while the converter slips: the model's
        locked clutch does not hold then, and its innovations say so, not the sensors."""
        if abs(y[0] - y[1]) > self.settings.slip_limit:
            return
        m = self.model
        A, (C, c) = m.A[mode_a], self._rows(mode_c)
        prior = A @ self.x + m.B * u + m.f[mode_a]
        P = A @ self.P @ A.T + m.Q
        spread = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", C, P, C) + np.diag(m.R[mode_c]),
                                    1e-12))
        self._monitor.check(t, y, C @ prior + c, spread, self.events)

    def estimate(self) -> Estimate:
        m = self.model
        healthy = not self._monitor.left_out and not self._wheels.faulty
        return Estimate(self.x[:4].copy(), self.P[:4, :4].copy(),
                        float(self.x[m.index("signal_offset")]), self.half_gap, self.mode,
                        tuple(self.events), healthy)

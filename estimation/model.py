"""The estimator's model: the reduced piecewise-affine driveline, augmented for the sensors.

State (engine-side frame, SI)::

    x = (ω₁, ω₂, φ, T,  u₋₁ … u₋d,  d_T, d_e, d_w,  α,  S₁ … S_a,  H₁ … H_b)

- ω₁, ω₂, φ, T and the commands still in the engine delay: the controller's own reduced model
  (:mod:`torqueshape.reduced.discretize`), one affine mode per region of φ: ``negative``
  (φ ≤ −α), ``gap_transmission`` (−α < φ < φ_f), ``gap_final_drive`` (φ_f ≤ φ < α),
  ``positive`` (φ ≥ α), φ_f = −α + 2·b_tx the sub-gap flank.
- d_T [N·m]: the torque signal's offset from the model's T (its bias and gain error); the
  signal reads T + d_T.
- d_e, d_w [N·m]: torque disturbances on the engine side (J₁ ω̇₁ = T + d_e − T_s …) and the
  wheel side (J₂ ω̇₂ = T_s − T_road − d_w): what the model's friction and road load get wrong.
  In contact only d_e − d_w moves the speeds (one lumped disturbance); in the gap each side
  shows its own. Each is a first-order Gauss–Markov process, ḋ = −d/τ_d + w, so the
  covariance of the combination contact cannot see stays bounded.
- α [rad]: the half gap, the lash-size estimate. The contact modes' affine terms are linear in
  it (T_s = k·(φ ∓ α) + c·φ̇), so it is a state with a slow random walk (wear). In one contact
  only φ ± α (the twist) is observable; across a traversal φ travels by the integral of the
  speeds, so the next contact's twist tells α.
- S₁ … S_a: the torque signal's values over its delay (a = round(τ_s/T)), S₁⁺ = T + d_T.
- H₁ … H_b: the hub speed's values over the wheel speeds' delay, H₁⁺ = c_hub·x, H₀ = c_hub·x.
  The speeds' mean age b(ω) is the bus latency, half a bus period of message age and half the
  tone ring's averaging span at the wheel speed ω, so it falls as the truck speeds up. The hub
  channel reads the line at that fractional age, (1 − μ)·H_k + μ·H_{k+1}, with k + μ = b(ω̂)
  (:meth:`EstimatorModel.measurement_rows`). The line is long enough for the age at 0.7× the
  start speed.

Over one period, mode m: x⁺ = A_m x + B_m u + f_m. Measurements y = (crank ω₁, turbine,
output × i_t, mean rear hub × i_t·i_fd, torque signal): in contact each speed is its node's
(1 − s)·ω₁ + s·ω₂ (static twist shape,
:func:`~torqueshape.reduced.two_inertia.twist_fractions`), in a gap the node moves with its side
of the open lash. Noise: Q from the settings' process-noise densities, R from the sensor models
(:func:`measurement_noise`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from torqueshape.core.settings import Settings, integer, nonnegative, number, positive
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.sensors import SensorSettings, ToothWheel
from torqueshape.reduced.discretize import discretize
from torqueshape.reduced.two_inertia import build_reduced, twist_fractions

__all__ = [
    "CHANNELS",
    "ESTIMATOR_MODES",
    "EstimatorModel",
    "EstimatorSettings",
    "build_estimator_model",
    "hub_age_periods",
    "measurement_noise",
    "node_ringing",
    "wheel_delay_periods",
]

#: The measured channels, in y's order (engine-side frame).
CHANNELS = ("engine_speed", "turbine_speed", "output_speed", "hub_speed", "torque_signal")
#: The filter's modes, in the order of φ.
ESTIMATOR_MODES = ("negative", "gap_transmission", "gap_final_drive", "positive")


@dataclass(frozen=True)
class EstimatorSettings(Settings):
    """The filter's tuning: process noise as the model error it stands for, the closure test,
    the fault checks (built in code, ``BacklashKalman(EstimatorSettings(...))``)."""

    group = "estimator"
    speed_model_error_nm: float = positive(
        6.0, "white torque noise on each inertia, what the two-inertia model misses of the "
             "chain's other modes [N·m·√s]")
    torque_model_error_nm: float = positive(
        3.0, "white noise on the engine's lag state: its delay and lag are nominal [N·m·√s]")
    lash_model_error: float = positive(
        0.005, "white noise on the lash angle's rate [rad/√s]")
    signal_offset_walk_nm: float = positive(
        4.0, "random walk of the torque signal's offset: its gain error moves it with T "
             "[N·m/√s]")
    disturbance_walk_nm: float = positive(
        10.0, "random walk density of d_e and d_w [N·m/√s]")
    disturbance_time_constant: float = positive(
        3.0, "τ_d of the disturbances' Gauss–Markov model [s]")
    speed_acceleration_rating: float = positive(
        40.0, "the acceleration a tooth-period speed's averaging lag is rated at, as noise: "
              "σ = a·t_span/2 [rad/s²]")
    lash_wear: float = positive(
        1e-5, "random walk of the half gap, wear between traversals [rad/√s]")
    node_ringing: float = nonnegative(
        2.0, "1 σ of the gear set's (output speed sensor's) speed about the two-inertia "
             "model's, the turbine's half of it: the chain's faster modes [rad/s, engine side]")
    initial_lash_spread: float = number(
        0.3, 0.0, 1.0, lo_open=True,
        doc="1 σ of the half gap before any traversal, relative to the model's (wear) [-]")
    impact_threshold: float = positive(
        12.0, "log-likelihood ratio at which a closure ahead is taken to have happened [-]")
    closure_window: float = number(
        0.35, 0.0, 2.0, lo_open=True,
        doc="how near the flank ahead (× the gap in front) the closure test runs; the "
            "filter's mode holds the gap until the test or ``closure_overrun`` says it "
            "closed [-]")
    closure_overrun: float = number(
        0.5, 0.0, 5.0, doc="past the flank by this × the half gap, the filter closes it "
                           "without a test [-]")
    slip_limit: float = positive(
        10.0, "converter slip (crank − turbine speed) past which the locked-clutch model does "
              "not hold: no channel is judged faulty then [rad/s]")
    fault_gate: float = positive(
        8.0, "a channel whose normalized innovation exceeds this for ``fault_periods`` in a "
             "row is taken as faulty [σ]")
    fault_floor_speed: float = positive(
        15.0, "… and deviates by more than this, engine side: no impact's model error does "
              "[rad/s]")
    fault_floor_torque: float = positive(
        25.0, "… the torque signal by more than this [N·m]")
    fault_periods: int = integer(
        3, 1, 100, doc="… for this many periods in a row, a speed (the torque signal: one) [-]")
    frozen_periods: int = integer(
        8, 2, 1000, doc="a wheel speed that repeats the same value this many periods while the "
                        "other wheel's reading changes is taken as frozen [-]")


@dataclass(frozen=True)
class EstimatorModel:
    """The matrices of every mode, and the layout of the state."""

    sample_time: float
    state_names: tuple[str, ...]
    A: dict[str, np.ndarray]
    B: np.ndarray
    f: dict[str, np.ndarray]
    C: dict[str, np.ndarray]
    Q: np.ndarray
    R: dict[str, np.ndarray]
    half_gap: float  # α, nominal [rad]
    transmission_half_gap: float  # b_tx [rad]
    total_ratio: float
    gear_ratio: float
    delay_steps: int
    lumped: object  # TwoInertiaParams
    sensors: SensorSettings | None = None  # as designed, for the hub speed's age
    hub_node: dict[str, np.ndarray] | None = None  # H₀ = c_hub per mode

    def index(self, name: str) -> int:
        return self.state_names.index(name)

    def hub_age(self, wheel_speed_reflected: float) -> float:
        """b(ω): the hub speed's age at this engine-side wheel speed [periods], quantized to
        an eighth of a period (one measurement table per step)."""
        if self.sensors is None:
            return 0.0
        age = hub_age_periods(self.sensors, wheel_speed_reflected / self.total_ratio,
                              self.sample_time)
        return round(8.0 * age) / 8.0

    def speed_ages(self, mode: str, x: np.ndarray) -> tuple[float, float, float]:
        """(crank, turbine, output) speeds' ages at the estimate ``x`` [periods]: half each
        wheel's averaging span at its shaft's speed (the node's row of ``mode``, the output's
        over the gear ratio), quantized to an eighth of a period; zeros on ideal sensors."""
        if self.sensors is None:
            return (0.0, 0.0, 0.0)
        wheels = (self.sensors.crank, self.sensors.turbine, self.sensors.output)
        ratios = (1.0, 1.0, self.gear_ratio)
        return tuple(
            round(8.0 * _tooth_span(w, float(self.C[mode][i] @ x) / r) / 2.0
                  / self.sample_time) / 8.0
            for i, (w, r) in enumerate(zip(wheels, ratios, strict=True)))

    def measurement_rows(self, mode: str, age: float,
                         speed_ages: tuple[float, ...] = (0.0, 0.0, 0.0)) -> np.ndarray:
        """C of ``mode`` with the hub row read at ``age`` [periods] along the line H₀ … H_b,
        (1 − μ)·H_k + μ·H_{k+1}, k + μ = age, clipped to the line's length; and each tooth
        speed i read ``speed_ages[i]`` = a periods late, to first order along the mode's own
        period, s(t − a·T) ≈ c·x − a·c·((A − I)·x + f): the row c − a·c·(A − I) here, the
        constant −a·c·f in :meth:`measurement_offset`."""
        C = self.C[mode].copy()
        for i, a in enumerate(speed_ages):
            C[i] -= a * (C[i] @ (self.A[mode] - np.eye(len(C[i]))))
        lags = [i for i, k in enumerate(self.state_names) if k.startswith("hub_speed_lag_")]
        if not lags or self.hub_node is None:
            return C
        taps = np.vstack([self.hub_node[mode], np.eye(len(self.state_names))[lags]])
        age = min(max(age, 0.0), float(len(lags)))
        k = min(math.floor(age), len(lags) - 1)
        mu = age - k
        C[3] = (1.0 - mu) * taps[k] + mu * taps[k + 1]
        return C

    def measurement_offset(self, mode: str, speed_ages: tuple[float, ...]) -> np.ndarray:
        """The measurement's constant in ``mode``: y = C·x + c, c_i = −a_i·C_i·f for the
        tooth speeds read a_i periods late (:meth:`measurement_rows`), 0 elsewhere."""
        c = np.zeros(len(CHANNELS))
        for i, a in enumerate(speed_ages):
            c[i] = -a * float(self.C[mode][i] @ self.f[mode])
        return c

    def sub_gap_flank(self, half_gap: float) -> float:
        """φ_f = −α + 2·b_tx, b_tx the transmission's share of the nominal gap kept as the
        gap α wears [rad]."""
        return half_gap * (2.0 * self.transmission_half_gap / self.half_gap - 1.0)

    def mode_of(self, phi: float, half_gap: float) -> str:
        if phi >= half_gap:
            return "positive"
        if phi <= -half_gap:
            return "negative"
        return "gap_transmission" if phi < self.sub_gap_flank(half_gap) else "gap_final_drive"


def _tooth_span(wheel: ToothWheel, speed: float) -> float:
    """The averaging span of a tooth-period speed at ``speed`` [s]."""
    return wheel.edges * 2.0 * math.pi / wheel.teeth / max(abs(speed), 1.0)


def hub_age_periods(sensors: SensorSettings, wheel_speed: float, period: float) -> float:
    """b(ω): the ABS speeds' mean age at the controller, latency + half a bus period + half the
    ring's averaging span at ``wheel_speed`` [rad/s], in periods (0: ideal sensors)."""
    if sensors.kind == "ideal":
        return 0.0
    return (sensors.bus_latency_s + 0.5 * sensors.bus_period_s
            + 0.5 * _tooth_span(sensors.abs_ring, wheel_speed)) / period


def wheel_delay_periods(sensors: SensorSettings, wheel_speed: float, period: float) -> int:
    """b(ω) (:func:`hub_age_periods`) in whole periods, rounded up."""
    return max(0, math.ceil(hub_age_periods(sensors, wheel_speed, period) - 1e-9))


def measurement_noise(sensors: SensorSettings, speeds: dict[str, float], ratios: dict[str, float],
                      rating: float) -> np.ndarray:
    """R, diagonal, engine-side frame: per tooth-wheel speed σ² = (i·ω·Δ/t_span)² +
    (a·t_span/2)², the timer's quantization over the span (ω at the wheel's shaft, i its ratio
    to the transmission input) plus its averaging lag rated at the engine-side acceleration a;
    the hub speeds add the jitter of a bus message's age, (a/2·t_bus/2)², the wheel side moving
    slower than the engine's; the torque signal its noise σ. Ideal sensors: a small floor."""
    if sensors.kind == "ideal":
        return np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1e-2])
    out = []
    for name, wheel in (("engine_speed", sensors.crank), ("turbine_speed", sensors.turbine),
                        ("output_speed", sensors.output), ("hub_speed", sensors.abs_ring)):
        w = speeds[name]
        span = _tooth_span(wheel, w)
        sigma2 = (ratios[name] * abs(w) * wheel.timer_resolution_s / span) ** 2 + (
            rating * span / 2.0) ** 2
        if name == "hub_speed":
            sigma2 += (0.5 * rating * sensors.bus_period_s / 2.0) ** 2
        out.append(sigma2)
    out.append(max(sensors.torque.noise_nm, 0.1) ** 2)
    return np.diag(out)


def _continuous(red) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(A, f, E) per estimator mode: E maps (d_e, d_w) to ẋ (1/J₁ on ω̇₁, −1/J₂ on ω̇₂, each
    mode's own inertias)."""
    L = red.lumped
    j_tot = L.inertia_engine + L.inertia_wheel
    sub = red.sub_gap_modes()
    modes = {"negative": (red.modes["negative"], L.inertia_engine),
             "positive": (red.modes["positive"], L.inertia_engine)}
    if sub:
        modes["gap_transmission"] = (sub["gap_transmission"], L.inertia_upstream_transmission)
        modes["gap_final_drive"] = (sub["gap_final_drive"], L.inertia_upstream_final_drive)
    else:
        modes["gap_transmission"] = modes["gap_final_drive"] = (red.modes["gap"],
                                                                L.inertia_engine)
    out = {}
    for name, (m, j1) in modes.items():
        E = np.zeros((4, 2))
        E[0, 0], E[1, 1] = 1.0 / j1, -1.0 / (j_tot - j1)
        out[name] = (m.A, m.f, E)
    return out


def _integral(A: np.ndarray, M: np.ndarray, T: float) -> np.ndarray:
    """∫₀ᵀ e^{As} ds · M."""
    n, m = M.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = A, M
    return expm(big * T)[:n, n:]


def _layout(d: int, a: int, b: int) -> tuple[str, ...]:
    return ("engine_speed", "wheel_speed_reflected", "lash_angle", "delivered_torque",
            *(f"demand_delayed_{j}" for j in range(1, d + 1)),
            "signal_offset", "engine_disturbance", "wheel_disturbance", "half_gap",
            *(f"torque_signal_lag_{j}" for j in range(1, a + 1)),
            *(f"hub_speed_lag_{j}" for j in range(1, b + 1)))


def _node_rows(mode: str, s: dict[str, float]) -> dict[str, tuple[float, float]]:
    """(weight on ω₁, weight on ω₂) of each measured node's speed in ``mode``."""
    if mode in ("negative", "positive"):
        return {k: (1.0 - v, v) for k, v in s.items()}
    return {"turbine": (1.0, 0.0), "gear_set": (0.0, 1.0) if mode == "gap_transmission"
            else (1.0, 0.0), "hub": (0.0, 1.0)}


def _lag_line(A: np.ndarray, names, prefix: str, row: np.ndarray) -> np.ndarray:
    """Fill the shift line ``prefix``1 … (first ⁺ = row·x) into A; the measured row: its last
    element, or ``row`` itself without a line."""
    lags = [i for i, k in enumerate(names) if k.startswith(prefix)]
    if not lags:
        return row
    A[lags[0]] = row
    for i, j in zip(lags[1:], lags[:-1], strict=True):
        A[i, j] = 1.0
    return np.eye(len(names))[lags[-1]]


def _mode_matrices(name, discrete, continuous, names, s, settings, T, half_gap):
    """(A, f, C, c_hub) of one mode on the layout ``names``, c_hub the hub node's own row (H₀,
    the line's first tap); the contact modes' affine term, linear in the half gap, moves into
    A's ``half_gap`` column (``discrete.f`` is at ``half_gap``)."""
    n, ix = len(names), {k: i for i, k in enumerate(names)}
    nz = discrete.A.shape[0]
    Ac, _fc, E = continuous
    A = np.zeros((n, n))
    A[:nz, :nz] = discrete.A
    ie = ix["engine_disturbance"]
    A[:4, ie:ie + 2] = _integral(Ac, E, T)
    A[ix["signal_offset"], ix["signal_offset"]] = 1.0
    decay = math.exp(-T / settings.disturbance_time_constant)
    A[ie, ie] = A[ie + 1, ie + 1] = decay
    rows = _node_rows(name, s)
    hub = np.zeros(n)
    hub[:2] = rows["hub"]
    torque = np.zeros(n)
    torque[ix["delivered_torque"]] = torque[ix["signal_offset"]] = 1.0
    torque_row, hub_row = _lag_line(A, names, "torque_signal_lag_", torque), _lag_line(
        A, names, "hub_speed_lag_", hub)
    f = np.zeros(n)
    f[:nz] = discrete.f
    ia = ix["half_gap"]
    A[ia, ia] = 1.0
    if name in ("negative", "positive"):  # ∂f/∂α = sign·k·(1/J₁, −1/J₂, 0, 0): α is a state
        sign = 1.0 if name == "positive" else -1.0
        df = -sign * np.array([[Ac[0, 2]], [Ac[1, 2]], [0.0], [0.0]])
        A[:4, ia] = _integral(Ac, df, T).ravel()
        f -= half_gap * A[:, ia] * (np.arange(n) < 4)
    C = np.zeros((len(CHANNELS), n))
    C[0, 0] = 1.0
    C[1, :2], C[2, :2] = rows["turbine"], rows["gear_set"]
    C[3], C[4] = hub_row, torque_row
    return A, f, C, hub


def build_estimator_model(params: DrivelineParams, gear, sample_time: float,
                          sensors: SensorSettings, settings: EstimatorSettings,
                          engine_speed: float, hub_lag_periods: int | None = None
                          ) -> EstimatorModel:
    """The augmented model of ``params`` (the controller's own) in ``gear``, for sensors rated
    as ``sensors`` at ``engine_speed`` [rad/s] (module docstring). ``hub_lag_periods``: the
    hub speed's line length b, fixed (the C module's layout, one for every gear and start
    speed: a longer line than the start speed needs only adds taps nothing reads until the
    truck slows); None: for the age at 0.7× ``engine_speed``; 0 on ideal sensors."""
    red = build_reduced(params, gear)
    pwa = discretize(red, sample_time)
    L = red.lumped
    i_t = abs(params.gear_ratio(gear))
    n_ratio = L.total_ratio
    a = 0 if sensors.kind == "ideal" else round(sensors.torque.delay_s / sample_time)
    b = wheel_delay_periods(sensors, 0.7 * engine_speed / n_ratio, sample_time)
    if hub_lag_periods is not None and sensors.kind != "ideal":
        b = int(hub_lag_periods)
    names = _layout(pwa.delay_steps, a, b)
    s = twist_fractions(params, gear)
    discrete = dict(pwa.modes)
    if pwa.sub_gap_modes:
        discrete |= pwa.sub_gap_modes
    else:
        discrete["gap_transmission"] = discrete["gap_final_drive"] = pwa.modes["gap"]
    continuous = _continuous(red)
    A, f, C, hub = {}, {}, {}, {}
    for m in ESTIMATOR_MODES:
        A[m], f[m], C[m], hub[m] = _mode_matrices(m, discrete[m], continuous[m], names, s,
                                                  settings, sample_time, L.half_gap)
    B = np.zeros(len(names))
    B[:pwa.modes["positive"].B.shape[0]] = pwa.modes["positive"].B.ravel()
    Q = _process_noise(names, L, settings, sample_time)
    speeds = {"engine_speed": engine_speed, "turbine_speed": engine_speed,
              "output_speed": engine_speed / i_t, "hub_speed": engine_speed / n_ratio}
    ratios = {"engine_speed": 1.0, "turbine_speed": 1.0, "output_speed": i_t,
              "hub_speed": n_ratio}
    R0 = measurement_noise(sensors, speeds, ratios, settings.speed_acceleration_rating)
    R = {k: R0 + np.diag(node_ringing(k, settings)) for k in ESTIMATOR_MODES}
    return EstimatorModel(sample_time, names, A, B, f, C, Q, R, L.half_gap,
                          L.transmission_half_gap, n_ratio, i_t, pwa.delay_steps, L,
                          None if sensors.kind == "ideal" else sensors, hub)


def node_ringing(mode: str, settings: EstimatorSettings) -> np.ndarray:
    """The variance the two-inertia model cannot explain at each measured node, added to R:
    the turbine and the gear set ring on their own shafts (``node_ringing``); the gear set the
    more (×2) while the transmission's lash is open and it rides, light, on the propshaft."""
    sigma = settings.node_ringing
    gear_set = 2.0 * sigma if mode == "gap_transmission" else sigma
    return np.array([0.0, 0.5 * sigma, gear_set, 0.0, 0.0]) ** 2


def _process_noise(names, L, settings: EstimatorSettings, T: float) -> np.ndarray:
    """Q = diag(σ²·T): the densities of the settings on the states they drive; the delay line
    and the lags are exact."""
    density = {"engine_speed": settings.speed_model_error_nm / L.inertia_engine,
               "wheel_speed_reflected": settings.speed_model_error_nm / L.inertia_wheel,
               "lash_angle": settings.lash_model_error,
               "delivered_torque": settings.torque_model_error_nm,
               "signal_offset": settings.signal_offset_walk_nm,
               "engine_disturbance": settings.disturbance_walk_nm,
               "wheel_disturbance": settings.disturbance_walk_nm,
               "half_gap": settings.lash_wear}
    return np.diag([density.get(k, 0.0) ** 2 * T for k in names])

"""C for the backlash Kalman filter (:mod:`torqueshape.estimation.backlash_kalman`): the data
the C port (``estimation/c/ts_estimator.c``) runs on, for every gear of one truck.

One layout serves every gear and start speed: the hub speed's delay line is as long as the
longest any gear needs when the truck starts at ``min_engine_speed`` (:func:`hub_line_periods`;
a longer line only adds taps nothing reads until the truck slows), so the state has the same
size n in every gear and one generated Kalman step serves them all. What is written:

- the Kalman period (:func:`~torqueshape.estimation.kalman_step.kalman_step_function`) and
  the prior check of the fault gates (:func:`prior_function`) as CasADi Functions, generated
  by the caller into its own C file;
- ``ts_est_tables.h`` (:func:`estimator_tables`): per gear the four modes' A (its nonzeros),
  f, the measurement rows C and the hub node's row, B, Q, each mode's node ringing, the
  ratios, the lumped inertias and stiffness for the settled start; for every gear the engine's
  full-load curve, the road load's constants, the sensors and the filter's settings.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from torqueshape.estimation.backlash_kalman import START_SPREAD
from torqueshape.estimation.faults import ChannelMonitor, WheelCheck
from torqueshape.estimation.kalman_step import pattern
from torqueshape.estimation.model import (
    CHANNELS,
    ESTIMATOR_MODES,
    EstimatorModel,
    EstimatorSettings,
    build_estimator_model,
    node_ringing,
    wheel_delay_periods,
)
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.sensors import SensorSettings

__all__ = ["estimator_models", "estimator_tables", "hub_line_periods", "prior_function",
           "structural_entries"]

@functools.cache
def prior_function(n: int, m: int, a_entries: tuple[tuple[int, int], ...] | None = None,
                   q_entries: tuple[tuple[int, int], ...] | None = None) -> ca.Function:
    """(x, P, u, A, B, f, Q, C, c, R) → (ŷ⁻, σ⁻): the prior prediction of the measurement
    and its spread, ŷ⁻ = C (A x + B u + f) + c, σ⁻ = √max(diag(C (A P Aᵀ + Q) Cᵀ + R), 10⁻¹²),
    the fault gates' reference (:meth:`BacklashKalman._check_faults`); A and Q on their
    patterns as in :func:`~torqueshape.estimation.kalman_step.kalman_step_function`."""
    x, P, u = ca.MX.sym("x", n), ca.MX.sym("P", n, n), ca.MX.sym("u")
    A, B, f = ca.MX.sym("A", pattern(n, a_entries)), ca.MX.sym("B", n), ca.MX.sym("f", n)
    Q, C, c, R = (ca.MX.sym("Q", pattern(n, q_entries)), ca.MX.sym("C", m, n),
                  ca.MX.sym("c", m), ca.MX.sym("R", m, m))
    prior = A @ x + B * u + f
    Pp = A @ P @ A.T + Q
    spread = ca.sqrt(ca.fmax(ca.diag(C @ Pp @ C.T + R), 1e-12))
    return ca.Function("ts_est_prior", [x, P, u, A, B, f, Q, C, c, R],
                       [C @ prior + c, spread],
                       ["x", "P", "u", "A", "B", "f", "Q", "C", "c", "R"],
                       ["predicted", "spread"])


def hub_line_periods(params: DrivelineParams, gears, sample_time: float,
                     sensors: SensorSettings, min_engine_speed: float) -> int:
    """b: the hub line every gear's start at ``min_engine_speed`` [rad/s] or faster needs,
    ``wheel_delay_periods`` at 0.7× that speed over the gear's total ratio (0: ideal)."""
    if sensors.kind == "ideal":
        return 0
    return max(wheel_delay_periods(sensors, 0.7 * min_engine_speed / params.total_ratio(g),
                                   sample_time) for g in gears)


def estimator_models(params: DrivelineParams, gears, sample_time: float,
                     sensors: SensorSettings, settings: EstimatorSettings,
                     hub_lag_periods: int) -> list[EstimatorModel]:
    """Each gear's model on the one layout (the start speed sets only R, done in C)."""
    models = [build_estimator_model(params, g, sample_time, sensors, settings, 100.0,
                                    hub_lag_periods) for g in gears]
    if len({m.state_names for m in models}) != 1:
        raise ValueError("the gears' estimator layouts differ: one module cannot hold them")
    return models


def structural_entries(models: list[EstimatorModel]) -> tuple[tuple, tuple]:
    """(A's, Q's) structural nonzeros over every gear and mode, in CasADi's column-major order
    ((row, column) pairs): the patterns the C module's generated functions take."""
    n = len(models[0].state_names)
    a = np.zeros((n, n), bool)
    q = np.zeros((n, n), bool)
    for m in models:
        q |= np.asarray(m.Q) != 0
        for A in m.A.values():
            a |= np.asarray(A) != 0

    def ordered(mask: np.ndarray) -> tuple:
        sp = pattern(n, tuple((int(r), int(c)) for r, c in zip(*np.nonzero(mask), strict=True)))
        rows, cols = sp.get_triplet()
        return tuple(zip(rows, cols, strict=True))

    return ordered(a), ordered(q)


def _nonzeros(M, entries: tuple) -> list[float]:
    return [float(M[r, c]) for r, c in entries]


def _array(values) -> str:
    return "{" + ", ".join(repr(float(v)) for v in np.ravel(values)) + "}"


def _per_mode(values: dict, order: str = "C") -> str:
    return "{" + ", ".join(_array(np.asarray(values[k]).ravel(order=order))
                           for k in ESTIMATOR_MODES) + "}"


def _gear_row(gear, m: EstimatorModel, settings: EstimatorSettings, entries) -> str:
    L = m.lumped
    hub = m.hub_node or {k: np.zeros(len(m.state_names)) for k in ESTIMATOR_MODES}
    a_nz = {k: _nonzeros(m.A[k], entries[0]) for k in ESTIMATOR_MODES}
    return (f"    {{ /* gear {gear} */\n"
            f"        {_per_mode(a_nz)},\n        {_per_mode(m.f)},\n"
            f"        {_per_mode(m.C)},\n        {_per_mode(hub)},\n"
            f"        {_array(m.B)},\n        {_array(_nonzeros(m.Q, entries[1]))},\n"
            f"        {_per_mode({k: node_ringing(k, settings) for k in ESTIMATOR_MODES})},\n"
            f"        {m.gear_ratio!r}, {m.total_ratio!r}, {m.half_gap!r}, "
            f"{m.transmission_half_gap!r},\n"
            f"        {L.inertia_engine!r}, {L.inertia_wheel!r}, {float(L.engine_damping)!r}, "
            f"{float(L.stiffness)!r}, {L.rolling_radius!r}}}")


def _defines(models: list[EstimatorModel], params: DrivelineParams, sensors: SensorSettings,
             settings: EstimatorSettings) -> dict[str, object]:
    m = models[0]
    names = m.state_names
    lags = [i for i, k in enumerate(names) if k.startswith("hub_speed_lag_")]
    torque_lags = [i for i, k in enumerate(names) if k.startswith("torque_signal_lag_")]
    L = m.lumped
    production = sensors.kind != "ideal"
    st = settings
    defs: dict[str, object] = {
        "TS_EST_N": len(names), "TS_EST_M": len(CHANNELS), "TS_EST_DELAY": m.delay_steps,
        "TS_EST_I_OFFSET": m.index("signal_offset"), "TS_EST_I_HALF_GAP": m.index("half_gap"),
        "TS_EST_I_PHI": m.index("lash_angle"),
        "TS_EST_I_TORQUE_LAG": torque_lags[0] if torque_lags else -1,
        "TS_EST_N_TORQUE_LAG": len(torque_lags),
        "TS_EST_I_HUB_LAG": lags[0] if lags else -1, "TS_EST_N_HUB_LAG": len(lags),
        "TS_EST_PRODUCTION": int(production),
        "TS_EST_MOTORING_TORQUE": repr(params.engine.motoring_torque),
        "TS_EST_FULL_LOAD_POINTS": len(params.si.full_load_speed),
        "TS_EST_MASS": repr(L.mass), "TS_EST_GRAVITY": repr(L.gravity),
        "TS_EST_ROLLING": repr(L.rolling_resistance),
        "TS_EST_ROLLING_QUADRATIC": repr(L.rolling_resistance_quadratic),
        "TS_EST_DRAG": repr(0.5 * L.air_density * L.frontal_area * L.drag_coefficient),
        "TS_EST_RATING": repr(st.speed_acceleration_rating),
        "TS_EST_TORQUE_NOISE": repr(max(sensors.torque.noise_nm, 0.1)),
        "TS_EST_BUS_PERIOD": repr(sensors.bus_period_s),
        "TS_EST_BUS_LATENCY": repr(sensors.bus_latency_s),
        "TS_EST_LASH_SPREAD": repr(st.initial_lash_spread),
        "TS_EST_IMPACT_THRESHOLD": repr(st.impact_threshold),
        "TS_EST_CLOSURE_WINDOW": repr(st.closure_window),
        "TS_EST_CLOSURE_OVERRUN": repr(st.closure_overrun),
        "TS_EST_SLIP_LIMIT": repr(st.slip_limit), "TS_EST_FAULT_GATE": repr(st.fault_gate),
        "TS_EST_FLOOR_SPEED": repr(st.fault_floor_speed),
        "TS_EST_FLOOR_TORQUE": repr(st.fault_floor_torque),
        "TS_EST_FAULT_PERIODS": st.fault_periods, "TS_EST_FROZEN_PERIODS": st.frozen_periods,
        "TS_EST_RECOVERY": ChannelMonitor.recovery,
        "TS_EST_WHEEL_MIN_SPEED": repr(WheelCheck.min_speed),
    }
    for key, wheel in (("CRANK", sensors.crank), ("TURBINE", sensors.turbine),
                       ("OUTPUT", sensors.output), ("ABS", sensors.abs_ring)):
        defs[f"TS_EST_{key}_PITCH"] = repr(wheel.edges * 2.0 * math.pi / wheel.teeth)
        defs[f"TS_EST_{key}_TIMER"] = repr(wheel.timer_resolution_s)
    return defs


def estimator_tables(models: list[EstimatorModel], gears, params: DrivelineParams,
                     sensors: SensorSettings, settings: EstimatorSettings) -> str:
    """``ts_est_tables.h``: the sizes and settings as macros, then the tables (module
    docstring); the gears in the order of ``gears``, as the MPC's tables; A and Q as their
    nonzeros on :func:`structural_entries`' patterns."""
    entries = structural_entries(models)
    defs = _defines(models, params, sensors, settings)
    defs["TS_EST_A_NNZ"], defs["TS_EST_Q_NNZ"] = len(entries[0]), len(entries[1])
    spread = [(START_SPREAD.get(k, 0.5) if k != "half_gap" else -1.0)
              for k in models[0].state_names]
    rows = ",\n".join(_gear_row(g, m, settings, entries)
                      for g, m in zip(gears, models, strict=True))
    a_rows, a_cols = zip(*entries[0], strict=True)
    return (
        "/* The backlash Kalman filter's data for every gear (torqueshape.estimation.codegen)."
        "\n * Modes in the order negative, gap_transmission, gap_final_drive, positive; A and Q"
        "\n * their nonzeros (column-major), C row-major (channels x states). Generated. */\n"
        "#ifndef TS_EST_TABLES_H\n#define TS_EST_TABLES_H\n\n"
        + "\n".join(f"#define {k} {v}" for k, v in defs.items()) + "\n\n"
        "typedef struct {\n"
        "    ts_real A[4][TS_EST_A_NNZ], f[4][TS_EST_N];\n"
        "    ts_real C[4][TS_EST_M * TS_EST_N], hub_node[4][TS_EST_N];\n"
        "    ts_real B[TS_EST_N], Q[TS_EST_Q_NNZ], ringing[4][TS_EST_M];\n"
        "    ts_real gear_ratio, total_ratio, half_gap, transmission_half_gap;\n"
        "    ts_real inertia_engine, inertia_wheel, engine_damping, stiffness, rolling_radius;\n"
        "} ts_est_gear_table;\n\n"
        "/* A's structural nonzeros (every gear and mode), column-major: row, column */\n"
        f"static const int ts_est_a_row[TS_EST_A_NNZ] = {{{', '.join(map(str, a_rows))}}};\n"
        f"static const int ts_est_a_col[TS_EST_A_NNZ] = {{{', '.join(map(str, a_cols))}}};\n"
        "/* the start's 1-sigma spread per state (-1: the half gap's, spread x alpha) */"
        f"\nstatic const ts_real ts_est_spread[TS_EST_N] = {_array(spread)};\n"
        "/* the engine's full-load curve: speed [rad/s], torque [N.m], held beyond */\n"
        "static const ts_real ts_est_full_load_speed[TS_EST_FULL_LOAD_POINTS] = "
        f"{_array(params.si.full_load_speed)};\n"
        "static const ts_real ts_est_full_load_torque[TS_EST_FULL_LOAD_POINTS] = "
        f"{_array(params.si.full_load_torque)};\n\n"
        f"static const ts_est_gear_table ts_est_tables[{len(gears)}] = {{\n{rows}\n}};\n\n"
        "#endif\n")

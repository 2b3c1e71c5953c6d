"""Gain design for the active-damping PID, from the reduced model (never typed per gear).

Design model: the reduced two-inertia model in positive contact, discretized exactly (ZOH at
the controller period T, the engine delay as shift-register states), from the torque command
to the twist rate y = ω₁ − ω₂ (engine speed minus wheel speed × overall ratio: production
sensors). Controller, discrete, on y::

    u_fb = −(Kp·y_k + Kd·D_k + Ki·I_k),  D_k = a·D_{k−1} + b·(y_k − y_{k−1}),  I_k = I_{k−1} + T·y_k
    a = T_f/(T_f + T), b = 1/(T_f + T)  (derivative on the filtered measurement)

Design rule: over a grid of (Kp, Kd), keep the gains whose loop L(e^{jωT}) = C·G has gain
margin ≥ 6 dB and phase margin ≥ 45° (computed on the exact discrete frequency response,
delay included) and whose closed loop is stable; pick the one that maximizes the damping
ratio of the closed-loop shuffle poles (s = ln z / T). Ki is kept at zero: the twist rate's
integral is the shaft twist, which must follow the driver's torque, so an integral action on
it would fight the request; the structure keeps Ki for designs that want it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from torqueshape.plant.parameters import DrivelineParams, validate_gear
from torqueshape.reduced.discretize import discretize
from torqueshape.reduced.two_inertia import build_reduced

__all__ = [
    "DERIVATIVE_FILTER_S",
    "MIN_GAIN_MARGIN_DB",
    "MIN_PHASE_MARGIN_DEG",
    "PidDesign",
    "closed_loop_matrix",
    "design_gains",
    "design_model",
    "loop_response",
    "margins",
]

MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 45.0
DERIVATIVE_FILTER_S = 0.01


@dataclass(frozen=True)
class PidDesign:
    gear: int | str
    sample_time: float
    kp: float  # N·m per rad/s
    ki: float  # N·m per rad
    kd: float  # N·m·s per rad
    derivative_filter: float  # s
    gain_margin_db: float
    phase_margin_deg: float
    damping_open_loop: float
    damping_closed_loop: float
    shuffle_hz: float


def design_model(params: DrivelineParams, gear, T: float):
    model = build_reduced(params, gear)
    d = discretize(model, T)
    m = d.modes["positive"]
    C = np.zeros((1, len(d.state_names)))
    C[0, 0], C[0, 1] = 1.0, -1.0
    return model, m.A, m.B, C


def loop_response(A, B, C, kp, ki, kd, tf, T, omega):
    """L(e^{jωT}) = C(z)·G(z) for negative feedback u = −C(z)·y."""
    z = np.exp(1j * omega * T)
    n = A.shape[0]
    G = np.array([(C @ np.linalg.solve(zk * np.eye(n) - A, B)).item() for zk in z])
    a, b = tf / (tf + T), 1.0 / (tf + T)
    Cz = kp + kd * b * (1 - 1 / z) / (1 - a / z) + (ki * T / (1 - 1 / z) if ki else 0.0)
    return Cz * G


def closed_loop_matrix(A, B, C, kp, ki, kd, tf, T):
    """ξ = [z, y_{k−1}, D_{k−1}, I_{k−1}] → ξ_{k+1} = M ξ_k."""
    n = A.shape[0]
    a, b = tf / (tf + T), 1.0 / (tf + T)
    # u = −kp·Cz − kd(a·D + b(Cz − y1)) − ki(I + T·Cz)
    ku_z = -(kp + kd * b + ki * T) * C  # (1, n)
    ku_y1, ku_d, ku_i = kd * b, -kd * a, -ki
    M = np.zeros((n + 3, n + 3))
    M[:n, :n] = A + B @ ku_z
    M[:n, n] = B[:, 0] * ku_y1
    M[:n, n + 1] = B[:, 0] * ku_d
    M[:n, n + 2] = B[:, 0] * ku_i
    M[n, :n] = C[0]  # y_k
    M[n + 1, :n] = b * C[0]
    M[n + 1, n] = -b
    M[n + 1, n + 1] = a
    M[n + 2, :n] = T * C[0]
    M[n + 2, n + 2] = 1.0
    return M


def _shuffle_damping(eig_z, T, band_hz=(1.0, 40.0)):
    eig_z = eig_z[np.abs(eig_z) > 1e-12]  # the delay line's poles at z = 0
    s = np.log(eig_z.astype(complex)) / T
    osc = [v for v in s if band_hz[0] * 2 * np.pi < v.imag < band_hz[1] * 2 * np.pi]
    return min((-v.real / abs(v) for v in osc), default=1.0)


def margins(L: np.ndarray, omega: np.ndarray | None = None) -> tuple[float, float]:
    """(gain margin [dB], phase margin [deg]) of sampled loop responses, along the last axis.

    Phase margin: 180° − abs(∠L) at every gain crossover abs(L) = 1, the smallest. Gain margin:
    −1/Re L at every phase crossover (Im L changes sign with Re L < 0), the smallest, in dB.
    No crossover: inf. Cross-checked against ``control.stability_margins`` in the tests.
    """
    L = np.atleast_2d(L)
    mag = np.abs(L)
    gc = (mag[:, :-1] - 1.0) * (mag[:, 1:] - 1.0) <= 0
    ang = np.degrees(np.abs(np.angle(0.5 * (L[:, :-1] + L[:, 1:]))))
    pm = np.where(gc, 180.0 - ang, np.inf).min(axis=1)
    im = L.imag
    pc = (im[:, :-1] * im[:, 1:] <= 0) & (0.5 * (L[:, :-1].real + L[:, 1:].real) < 0)
    re = 0.5 * (L[:, :-1].real + L[:, 1:].real)
    with np.errstate(divide="ignore"):
        gm = np.where(pc, -1.0 / re, np.inf).min(axis=1)
        gm_db = np.where(np.isfinite(gm), 20 * np.log10(np.maximum(gm, 1e-300)), np.inf)
    if gm_db.size == 1:
        return float(gm_db[0]), float(pm[0])
    return gm_db, pm


@functools.cache
def design_gains(params: DrivelineParams, gear, sample_time: float = 0.01) -> PidDesign:
    """The design rule of the module docstring, for one gear."""
    gear = validate_gear(gear)
    model, A, B, C = design_model(params, gear, sample_time)
    T, tf = sample_time, DERIVATIVE_FILTER_S
    omega = np.logspace(-1, math.log10(0.999 * math.pi / T), 1500)
    zeta_ol = _shuffle_damping(np.linalg.eigvals(A), T)
    n = A.shape[0]
    Gz = np.array([(C @ np.linalg.solve(zk * np.eye(n) - A, B)).item()
                   for zk in np.exp(1j * omega * T)])
    a, b = tf / (tf + T), 1.0 / (tf + T)
    zinv = np.exp(-1j * omega * T)
    deriv = b * (1 - zinv) / (1 - a * zinv)
    # gains scale with the engine-side inertia: search in units of J₁·(rad/s)
    j1 = model.lumped.inertia_engine
    kps = np.linspace(-60.0, 60.0, 121) * j1
    kds = np.linspace(-1.2, 1.2, 49) * j1
    KP, KD = np.meshgrid(kps, kds, indexing="ij")
    L = (KP.ravel()[:, None] + KD.ravel()[:, None] * deriv[None, :]) * Gz[None, :]
    gm_all, pm_all = margins(L, omega)
    ok = (gm_all >= MIN_GAIN_MARGIN_DB) & (pm_all >= MIN_PHASE_MARGIN_DEG)
    best = None
    for i in np.flatnonzero(ok):
        kp, kd = KP.ravel()[i], KD.ravel()[i]
        eig = np.linalg.eigvals(closed_loop_matrix(A, B, C, kp, 0.0, kd, tf, T))
        if np.any(np.abs(eig) > 1.0 + 1e-9):
            continue
        zeta = _shuffle_damping(eig, T)
        if best is None or zeta > best[0]:
            best = (zeta, kp, kd, float(gm_all[i]), float(pm_all[i]))
    if best is None:
        best = (zeta_ol, 0.0, 0.0, math.inf, math.inf)
    zeta, kp, kd, gm_db, pm_deg = best
    return PidDesign(gear, T, float(kp), 0.0, float(kd), tf, gm_db, pm_deg, zeta_ol, zeta,
                     model.lumped.shuffle_frequency_hz)

"""Zero-order-hold discretization of the reduced model's modes, engine delay as states.

Per mode, ``ẋ = A x + B u(t − τ) + f``. With the sample time T and τ = d·T − τ' (d = ⌈τ/T⌉,
0 ≤ τ' < T), the delayed input over [kT, (k+1)T) is u_{k−d} for the first T − τ' and u_{k−d+1}
for the last τ', so (exactly, for piecewise-constant u)::

    x_{k+1} = Φ x_k + Γ_a u_{k−d} + Γ_b u_{k−d+1} + Γ_f f
    Φ = e^{AT},  Γ_a = e^{Aτ'} ∫₀^{T−τ'} e^{As} ds B,  Γ_b = ∫₀^{τ'} e^{As} ds B,
    Γ_f = ∫₀^{T} e^{As} ds

The past inputs u_{k−1} … u_{k−d} become states (a shift register), so the augmented model
z_{k+1} = A_z z_k + B_z u_k + f_z is delay-free, ready for an MPC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from torqueshape.core.errors import ParameterError
from torqueshape.reduced.two_inertia import MODES, TwoInertiaModel

__all__ = [
    "DiscreteMode",
    "DiscretePWA",
    "discretize",
    "max_sample_time",
]


@dataclass(frozen=True)
class DiscreteMode:
    name: str
    A: np.ndarray
    B: np.ndarray
    f: np.ndarray


@dataclass(frozen=True)
class DiscretePWA:
    """z_{k+1} = A_m z_k + B_m u_k + f_m in mode m, with m set by the lash angle."""

    sample_time: float
    delay_steps: int
    modes: dict[str, DiscreteMode]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    half_gap: float
    lash_index: int
    # the gap split at the sub-gap flank (TwoInertiaModel.sub_gap_modes), same discretization
    sub_gap_modes: dict[str, DiscreteMode] = field(default_factory=dict)
    sub_gap_flank: float = 0.0

    def mode_of(self, z: np.ndarray) -> str:
        phi = float(z[self.lash_index])
        return "positive" if phi > self.half_gap else (
            "negative" if phi < -self.half_gap else "gap")

    def step(self, z: np.ndarray, u: float) -> np.ndarray:
        m = self.modes[self.mode_of(z)]
        return m.A @ z + m.B.ravel() * u + m.f


def _integrals(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{At}, ∫₀ᵗ e^{As} ds · B) from one matrix exponential of [[A, B], [0, 0]]."""
    n, m = B.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = A, B
    E = expm(big * t)
    return E[:n, :n], E[:n, n:]


def max_sample_time(model: TwoInertiaModel) -> float:
    """Nyquist bound π/abs(λ)max over the contact modes' oscillatory and lag poles [s]."""
    fastest = max(np.max(np.abs(np.linalg.eigvals(model.modes[m].A))) for m in MODES)
    return math.pi / fastest


def discretize(model: TwoInertiaModel, sample_time: float) -> DiscretePWA:
    """ZOH discretization of every mode with the engine delay augmented (module docstring).

    Parameters
    ----------
    model : TwoInertiaModel
        The reduced model (:func:`~torqueshape.reduced.two_inertia.build_reduced`).
    sample_time : float
        The controller period [s], below the Nyquist limit of the fastest kept mode.

    Returns
    -------
    DiscretePWA
        Per mode z⁺ = A z + B u + f, with d = ⌈τ/T⌉ delay states after the four physical ones.

    Examples
    --------
    >>> from torqueshape.plant.parameters import DrivelineParams
    >>> from torqueshape.reduced.two_inertia import build_reduced
    >>> d = discretize(build_reduced(DrivelineParams(), 5), 0.01)
    >>> d.delay_steps, d.state_names[:4]
    (5, ('engine_speed', 'wheel_speed_reflected', 'lash_angle', 'delivered_torque'))
    """
    limit = max_sample_time(model)
    if not (isinstance(sample_time, (int, float)) and math.isfinite(sample_time)
            and 0 < sample_time < limit):
        raise ParameterError("sample_time", sample_time,
                             f"(0, {limit:.4g}) s: below the Nyquist limit of the fastest kept "
                             "mode")
    T = float(sample_time)
    tau = model.lumped.delay
    d = max(1, math.ceil(tau / T - 1e-12)) if tau > 0 else 0
    frac = d * T - tau  # τ' in [0, T)
    nx = len(model.state_names)
    nz = nx + d

    def one(name: str, A: np.ndarray, B: np.ndarray, f: np.ndarray) -> DiscreteMode:
        Phi, _ = _integrals(A, B, T)
        _, Gf = _integrals(A, f[:, None], T)
        Ez = np.zeros((nz, nz))
        Bz = np.zeros((nz, 1))
        Ez[:nx, :nx] = Phi
        if d == 0:
            Bz[:nx] = _integrals(A, B, T)[1]
        else:
            _, Ga_inner = _integrals(A, B, T - frac)
            e_frac, Gb = _integrals(A, B, frac)
            Ga = e_frac @ Ga_inner
            # z = [x, u_{k-1}, ..., u_{k-d}]: u_{k-d} is the last, u_{k-d+1} the one before
            Ez[:nx, nz - 1:nz] += Ga
            if d == 1:
                Bz[:nx] += Gb
            else:
                Ez[:nx, nz - 2:nz - 1] += Gb
            Bz[nx, 0] = 1.0  # u_{k-1} ← u_k
            for j in range(1, d):
                Ez[nx + j, nx + j - 1] = 1.0  # shift
        fz = np.concatenate([Gf.ravel(), np.zeros(d)])
        return DiscreteMode(name, Ez, Bz, fz)

    modes = {name: one(name, m.A, m.B, m.f) for name, m in model.modes.items()}
    sub = {name: one(name, m.A, m.B, m.f) for name, m in model.sub_gap_modes().items()}
    names = model.state_names + tuple(f"demand_delayed_{j}" for j in range(1, d + 1))
    return DiscretePWA(T, d, modes, names, model.input_names, model.lumped.half_gap,
                       model.state_names.index("lash_angle"), sub,
                       model.lumped.sub_gap_flank)

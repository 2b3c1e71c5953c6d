"""One Kalman filter period as a CasADi Function, for any mode's matrices.

Given the posterior (x, P) of the last sample, the command u applied since, and this sample's
measurement y with its validity mask v (1: use the channel, 0: skip it)::

    x⁻ = A x + B u + f                P⁻ = A P Aᵀ + Q
    ν  = v ∘ (y − C x⁻)               S  = C P⁻ Cᵀ + R + diag(L·(1 − v))
    K  = P⁻ Cᵀ S⁻¹                    x⁺ = x⁻ + K ν
    P⁺ = (I − K C) P⁻ (I − K C)ᵀ + K R_v Kᵀ                       (Joseph form, stays symmetric)
    ℓ  = −½ (νᵀ S⁻¹ ν + Σ_valid log S_ii)                          (the hypothesis tests' score)

L = 10¹² makes a skipped channel's gain vanish. The mode tables are data (inputs), so the one
Function serves every mode and can be generated to C with the tables beside it.
"""

from __future__ import annotations

import functools

import casadi as ca

__all__ = ["SKIP_VARIANCE", "kalman_step_function", "pattern"]

SKIP_VARIANCE = 1e12


def pattern(n: int, entries: tuple[tuple[int, int], ...] | None) -> ca.Sparsity:
    """The n×n sparsity of ``entries`` ((row, column) pairs), dense for None."""
    if entries is None:
        return ca.Sparsity.dense(n, n)
    rows, cols = zip(*entries, strict=True) if entries else ((), ())
    return ca.Sparsity.triplet(n, n, list(rows), list(cols))


@functools.cache
def kalman_step_function(n: int, m: int,
                         a_entries: tuple[tuple[int, int], ...] | None = None,
                         q_entries: tuple[tuple[int, int], ...] | None = None) -> ca.Function:
    """(x[n], P[n×n], u, y[m], valid[m], A, B[n], f[n], Q, C[m×n], R[m×m]) →
    (x⁺, P⁺, x⁻, ν, S, ℓ) (module docstring). ``a_entries``, ``q_entries``: the structural
    nonzeros of A and Q (their inputs are then those nonzeros, column-major), for code that
    skips the zeros (the C module's; A is mostly shift lines, Q diagonal); dense for None."""
    x, P = ca.MX.sym("x", n), ca.MX.sym("P", n, n)
    u, y, v = ca.MX.sym("u"), ca.MX.sym("y", m), ca.MX.sym("valid", m)
    A, B, f = ca.MX.sym("A", pattern(n, a_entries)), ca.MX.sym("B", n), ca.MX.sym("f", n)
    Q, C, R = (ca.MX.sym("Q", pattern(n, q_entries)), ca.MX.sym("C", m, n),
               ca.MX.sym("R", m, m))
    xp = A @ x + B * u + f
    Pp = A @ P @ A.T + Q
    nu = v * (y - C @ xp)
    Rv = R + ca.diag(SKIP_VARIANCE * (1 - v))
    S = C @ Pp @ C.T + Rv
    S = 0.5 * (S + S.T)
    K = ca.solve(S, C @ Pp).T
    IKC = ca.MX.eye(n) - K @ C
    Pn = IKC @ Pp @ IKC.T + K @ Rv @ K.T
    Pn = 0.5 * (Pn + Pn.T)
    score = -0.5 * (ca.dot(nu, ca.solve(S, nu)) + ca.dot(v, ca.log(ca.diag(S))))
    return ca.Function("kalman_step", [x, P, u, y, v, A, B, f, Q, C, R],
                       [xp + K @ nu, Pn, xp, nu, S, score],
                       ["x", "P", "u", "y", "valid", "A", "B", "f", "Q", "C", "R"],
                       ["x_next", "P_next", "x_prior", "innovation", "S", "score"])

"""Systematic reduction of the full linearization for comparison: balanced truncation.

The full linear model has structural zero eigenvalues that no input reaches (the damper's Dahl
state against its deflection, the twist around the left/right loop), which a balanced
realization cannot hold; ``control.minreal`` (SLICOT TB01PD) removes them first, then
``control.balred`` (SLICOT AB09AD) truncates by Hankel singular values.
"""

from __future__ import annotations

import control
import numpy as np

from torqueshape.reduced.linearize import LinearModel

__all__ = [
    "balanced_truncation",
    "hankel_singular_values",
]


def balanced_truncation(full: LinearModel, order: int, inputs: list[str],
                        outputs: list[str]) -> control.StateSpace:
    """Balanced truncation of ``full`` (from ``inputs`` to ``outputs``) to ``order`` states."""
    if not (isinstance(order, int) and order >= 1):
        raise ValueError(f"order = {order!r}: expected a positive integer")
    sub = full.select(inputs, outputs).to_statespace()
    minimal = control.minreal(sub, tol=1e-9, verbose=False)
    if order > minimal.nstates:
        raise ValueError(f"order = {order}: the minimal realization has {minimal.nstates} states")
    return control.balred(minimal, order, method="truncate")


def hankel_singular_values(full: LinearModel, inputs: list[str], outputs: list[str]):
    sub = full.select(inputs, outputs).to_statespace()
    return np.asarray(control.hsvd(control.minreal(sub, tol=1e-9, verbose=False)))

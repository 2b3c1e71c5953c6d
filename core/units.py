"""Unit conversions at the edges, and the reference constants, each defined once.

Inside the toolkit everything is SI: rad, rad/s, N·m, s, kg, m. Degrees and rpm appear only in
files, plots and reports, and in the few parameter fields whose name carries the unit
(``backlash_deg``, ``full_load_speed_rpm``); they are converted here and nowhere else.

ω [rad/s] = N [rpm] · π/30;  φ [rad] = φ [deg] · π/180.

>>> round(rpm_to_rad_s(2090.0), 4)
218.8643
>>> round(rad_s_to_rpm(rpm_to_rad_s(1800.0)), 9)
1800.0
>>> deg_to_rad(180.0) == math.pi
True
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "REFERENCE_ENGINE_SPEED",
    "REFERENCE_ENGINE_SPEED_RPM",
    "deg_to_rad",
    "rad_s_to_rpm",
    "rad_to_deg",
    "rpm_to_rad_s",
]

#: rpm per rad/s (30/π): rpm = ω · RPM_PER_RAD_S.
RPM_PER_RAD_S = 30.0 / math.pi

#: The seed's cruise point: 5th gear at 2090 rpm (its Section 3.1 scenarios start there). The
#: reduced model, the controllers' gains and the exports are linearized at this engine speed.
REFERENCE_ENGINE_SPEED_RPM = 2090.0


def rpm_to_rad_s(rpm):
    """ω = N·π/30 [rad/s] from N [rpm] (a float or an array)."""
    return rpm * math.pi / 30.0


def rad_s_to_rpm(speed):
    """N = ω·30/π [rpm] from ω [rad/s] (a float or an array)."""
    return speed * 30.0 / math.pi


def deg_to_rad(deg):
    """φ = φ_deg·π/180 [rad] (a float or an array)."""
    return np.radians(deg) if isinstance(deg, np.ndarray) else math.radians(deg)


def rad_to_deg(rad):
    """φ_deg = φ·180/π [deg] (a float or an array)."""
    return np.degrees(rad) if isinstance(rad, np.ndarray) else math.degrees(rad)


#: The reference engine speed in SI [rad/s].
REFERENCE_ENGINE_SPEED = rpm_to_rad_s(REFERENCE_ENGINE_SPEED_RPM)

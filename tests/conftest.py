"""Shared fixtures: the default truck and its settled operating points (built once per run)."""

from __future__ import annotations

from pathlib import Path

import pytest

from torqueshape.core.units import REFERENCE_ENGINE_SPEED
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.steady_state import solve_operating_point


@pytest.fixture(scope="session")
def params() -> DrivelineParams:
    return DrivelineParams()


@pytest.fixture(scope="session")
def negative_point(params):
    """Seed 3.1.2.2 start: 5th gear, 2090 rpm, -10 N·m delivered, both flanks negative."""
    return solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, -10.0, contact="negative")


def perturbed_plant(params: DrivelineParams, backlash: float, stiffness: float,
                    mass: float) -> DrivelineParams:
    """The robustness corners: both backlashes, the half-shaft stiffnesses and the vehicle mass
    scaled by the given factors."""
    ds = params.driveshaft
    return params.with_overrides({
        "transmission.backlash_deg": params.transmission.backlash_deg * backlash,
        "final_drive.backlash_deg": params.final_drive.backlash_deg * backlash,
        "driveshaft.stiffness_left": ds.stiffness_left * stiffness,
        "driveshaft.stiffness_right": ds.stiffness_right * stiffness,
        "vehicle.mass": params.vehicle.mass * mass})


ROOT = Path(__file__).resolve().parents[1]
#: The package's layers, lowest first: a module may import its own layer and the ones before.
LAYERS = ("core", "plant", "reduced", "controllers", "experiments")


def layer_modules(with_init: bool = False) -> list[tuple[str, Path]]:
    """(layer, path) of every module of every layer, in layer order."""
    return [(layer, path) for layer in LAYERS for path in sorted((ROOT / layer).glob("*.py"))
            if with_init or path.stem != "__init__"]

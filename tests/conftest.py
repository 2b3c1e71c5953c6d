"""Shared fixtures: the default truck and its settled operating points (built once per run)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from torqueshape.core.jit import c_compiler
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


#: The one way a test that compiles C meets a machine without a compiler: it skips, saying so.
requires_c_compiler = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")

ROOT = Path(__file__).resolve().parents[1]
#: The package's layers, lowest first: a module may import its own layer and the ones before.
LAYERS = ("core", "plant", "reduced", "estimation", "controllers", "experiments")


def layer_modules(with_init: bool = False) -> list[tuple[str, Path]]:
    """(layer, path) of every module of every layer, in layer order."""
    return [(layer, path) for layer in LAYERS for path in sorted((ROOT / layer).glob("*.py"))
            if with_init or path.stem != "__init__"]


_CLEARED_IN: list[int] = []  # the process that last emptied the caches for mutmut


@pytest.fixture(autouse=True)
def _fresh_caches_under_mutmut():
    """Under mutmut (``tests/mutation/run.py``) the package's ``functools.cache`` builders start
    empty: in its stats run before every test, so each test that needs the symbolic plant or a
    compiled step is recorded as calling the functions that build them (warm, only the first
    would be); in a mutant's process once, before its first test, since that process is forked
    from one that ran the clean tests and would otherwise keep the unmutated builds."""
    mode = os.environ.get("MUTANT_UNDER_TEST", "")
    if mode == "stats" or (mode and _CLEARED_IN[-1:] != [os.getpid()]):
        _CLEARED_IN.append(os.getpid())
        for name, module in list(sys.modules.items()):
            if name.startswith("torqueshape."):
                for value in vars(module).values():
                    if callable(getattr(value, "cache_clear", None)):
                        value.cache_clear()
    yield


#: Runs the command line with Python's own SIGINT handler (KeyboardInterrupt) installed.
_INTERRUPTIBLE = ("import runpy, signal, sys; signal.signal(signal.SIGINT, "
                  "signal.default_int_handler); sys.argv = ['torqueshape', *sys.argv[1:]]; "
                  "runpy.run_module('torqueshape.experiments.cli', run_name='__main__')")


def interruptible_cli(*args: str) -> list[str]:
    """The argv of a ``torqueshape`` child that a test interrupts with SIGINT, the signal
    handled as in a terminal's foreground process. A test run started in the background of a
    shell without job control (``cmd &``) inherits SIGINT ignored, and so would its children:
    a Ctrl-C could not reach them, as on a terminal it would. (Handled, not ignored, the
    signal is back to its default in the child's own children: the compiler, the workers.)"""
    import sys

    return [sys.executable, "-c", _INTERRUPTIBLE, *args]

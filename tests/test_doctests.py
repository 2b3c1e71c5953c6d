"""The examples in the public API's docstrings run as doctests."""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULES = [f"torqueshape.{layer}.{p.stem}"
           for layer in ("core", "plant", "reduced", "controllers", "experiments")
           for p in sorted((ROOT / layer).glob("*.py")) if p.stem != "__init__"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"


def test_the_core_and_the_plant_have_examples():
    finder = doctest.DocTestFinder()
    with_examples = {name for name in MODULES
                     if any(t.examples for t in finder.find(importlib.import_module(name)))}
    assert {"torqueshape.core.units", "torqueshape.core.settings",
            "torqueshape.plant.parameters"} <= with_examples

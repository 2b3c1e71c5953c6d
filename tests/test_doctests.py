"""The examples in the public API's docstrings run as doctests."""

from __future__ import annotations

import doctest
import importlib

import pytest

from conftest import layer_modules

MODULES = [f"torqueshape.{layer}.{p.stem}" for layer, p in layer_modules()]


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

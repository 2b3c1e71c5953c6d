"""The API reference builds with Sphinx, warnings as errors, with the design documents and the
stored, executed notebooks rendered into it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import LAYERS, ROOT, layer_modules


@pytest.mark.slow
def test_the_api_reference_builds_without_a_warning(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b",
                           "html", str(ROOT / "docs"), str(tmp_path)],
                          check=False, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    plant = (tmp_path / "api" / "plant.html").read_text()
    assert "solve_operating_point" in plant and "DrivelineParams" in plant
    for name in ("pid_design", "mpc_design", "estimator_design"):
        assert (tmp_path / "notebooks" / f"{name}.html").exists()


@pytest.mark.parametrize("layer", LAYERS)
def test_every_module_is_in_the_api_reference(layer):
    page = (ROOT / "docs" / "api" / f"{layer}.rst").read_text()
    for _, path in (m for m in layer_modules() if m[0] == layer):
        assert f".. automodule:: torqueshape.{layer}.{path.stem}" in page, path.name


@pytest.mark.parametrize("path", sorted((ROOT / "notebooks").glob("*.ipynb")),
                         ids=lambda p: p.name)
def test_the_notebooks_are_stored_executed(path):
    """Every code cell carries the outputs of one run in order (``notebooks/execute.py``),
    which the API reference renders."""
    cells = [c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]
    counts = [c.get("execution_count") for c in cells]
    assert all(isinstance(n, int) for n in counts), "a code cell was never executed"
    assert counts == sorted(counts), "cells executed out of order"

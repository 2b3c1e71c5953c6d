"""Sphinx configuration: the API reference (autodoc + numpydoc), the design documents and the
executed design notebooks (MyST-NB, rendered from their stored outputs).

Build: ``python -m sphinx -W -b html docs docs/_build/html`` (``tests/test_docs.py`` does, with
warnings as errors).
"""

from __future__ import annotations

import torqueshape

project = "torqueshape"
author = "torqueshape developers"
release = torqueshape.__version__
extensions = [
    "myst_nb",  # Markdown design documents and the notebooks
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
]
exclude_patterns = ["_build", "**.ipynb_checkpoints"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
# the notebooks are stored executed (`python notebooks/execute.py`); the docs render those
# outputs, and tests/test_notebooks.py re-executes them
nb_execution_mode = "off"
myst_heading_anchors = 3
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
numpydoc_show_class_members = False
numpydoc_validation_checks: set[str] = set()
html_theme = "alabaster"
suppress_warnings = ["myst.header", "misc.highlighting_failure"]

"""torqueshape: model-predictive torque shaping of automotive drivelines with backlash.

The layers, each a subpackage, import only downwards (plant → reduced → controllers →
experiments; ``core`` is shared infrastructure below them all):

- :mod:`torqueshape.core` — errors, atomic output, compiled Functions, units, settings;
- :mod:`torqueshape.plant` — the full-order nonlinear plant: parameters, components, assembly,
  simulation;
- :mod:`torqueshape.reduced` — linearization, order reduction, discretization, export;
- :mod:`torqueshape.controllers` — every controller behind one interface;
- :mod:`torqueshape.experiments` — scenarios, the closed-loop harness, metrics, studies, CLI.

The folders of the layers sit at the repository's top level; the distribution installs them
under this one namespace (``package-dir`` in ``pyproject.toml``).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("torqueshape")
except PackageNotFoundError:  # pragma: no cover - running from a source tree not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]

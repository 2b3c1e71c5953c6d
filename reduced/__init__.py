"""Linearization, order reduction, discretization and export of the plant (issue 4)."""

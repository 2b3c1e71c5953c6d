"""The full-order nonlinear driveline plant: parameters, components, assembly, simulation."""

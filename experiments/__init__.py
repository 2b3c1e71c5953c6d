"""Scenarios, open- and closed-loop runs, metrics, reports and the command line."""

"""Errors raised for bad input, each naming the offending field and its allowed range."""

from __future__ import annotations

from typing import Any

__all__ = [
    "OperatingPointError",
    "ParameterError",
]


class ParameterError(ValueError):
    """A parameter (or operating-point) value outside its allowed range.

    ``field`` is the dotted name (``"vehicle.mass"``), ``value`` what was given, ``allowed``
    a human-readable range (``"(0, inf)"``). The message carries all three.
    """

    def __init__(self, field: str, value: Any, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r} is invalid: expected {allowed}")


class OperatingPointError(ValueError):
    """An operating point that the plant cannot hold (e.g. torque sign against the contact)."""

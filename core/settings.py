"""One base for every settings and parameter dataclass: declared ranges, validation at
construction, TOML load and save, errors named ``group.field``.

A settings class is a frozen dataclass that derives from :class:`Settings`, names its ``group``
and declares each field with one of the field makers below (:func:`number`, :func:`integer`,
:func:`flag`, :func:`choice`, :func:`numbers`) or as a nested :class:`Settings`. Building it
checks every field against its declaration, so a wrong value fails at construction with a
:class:`~torqueshape.core.errors.ParameterError` that names ``group.field``, the value and the
allowed range, never deep inside a solver. Cross-field rules go in :meth:`Settings.check`.

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Lag(Settings):
...     group = "lag"
...     time_constant: float = number(0.08, 0.0, None, lo_open=True, doc="first-order lag [s]")
...     order: int = integer(1, 1, 4, doc="filter order [-]")
>>> Lag(time_constant=2).time_constant      # numbers are stored as float
2.0
>>> Lag(order=7)
Traceback (most recent call last):
...
torqueshape.core.errors.ParameterError: lag.order = 7 is invalid: expected an integer in [1, 4]
>>> Lag.from_dict({"time_constant": 0.1}).to_dict()
{'time_constant': 0.1, 'order': 1}
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import tomli_w

from torqueshape.core.atomic import atomic_write_bytes
from torqueshape.core.errors import ParameterError
from torqueshape.core.tomlfile import TomlFileError, load_toml_file

__all__ = [
    "Settings",
    "Spec",
    "choice",
    "flag",
    "integer",
    "nonnegative",
    "number",
    "numbers",
    "positive",
    "read_toml",
]

S = TypeVar("S", bound="Settings")


@dataclass(frozen=True)
class Spec:
    """A field's declaration: its kind, range and meaning (held in the field's metadata)."""

    kind: str  # "number" | "integer" | "flag" | "choice" | "numbers"
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    options: tuple[str, ...] = ()
    length: int | None = None  # numbers: exactly this many
    min_length: int = 0  # numbers: at least this many
    doc: str = ""

    def interval(self) -> str:
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        left = "(" if self.lo_open or self.lo is None else "["
        right = ")" if self.hi_open or self.hi is None else "]"
        return f"{left}{lo}, {hi}{right}"

    def allowed(self) -> str:
        """The allowed values, as the error message states them."""
        if self.kind == "flag":
            return "true or false"
        if self.kind == "choice":
            return "one of " + ", ".join(repr(o) for o in self.options)
        if self.kind == "integer":
            return f"an integer in {self.interval()}"
        if self.kind == "numbers":
            count = (f"exactly {self.length}" if self.length is not None
                     else f"at least {self.min_length}")
            return f"a list of {count} numbers in {self.interval()}"
        return f"a number in {self.interval()}"

    def _inside(self, v: float) -> bool:
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            return False
        return not (self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi)))

    def _number(self, name: str, value: Any, allowed: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(name, value, allowed)
        v = float(value)
        if not math.isfinite(v) or not self._inside(v):
            raise ParameterError(name, value, allowed)
        return v

    def validate(self, name: str, value: Any) -> Any:
        """The value, normalized (numbers to float, lists to tuples), or a ParameterError."""
        allowed = self.allowed()
        if self.kind == "flag":
            if not isinstance(value, bool):
                raise ParameterError(name, value, allowed)
            return value
        if self.kind == "choice":
            if not isinstance(value, str) or value not in self.options:
                raise ParameterError(name, value, allowed)
            return value
        if self.kind == "integer":
            if isinstance(value, bool) or not isinstance(value, int) or not self._inside(value):
                raise ParameterError(name, value, allowed)
            return value
        if self.kind == "numbers":
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                raise ParameterError(name, value, allowed)
            seq = tuple(value)
            if (self.length is not None and len(seq) != self.length) or len(seq) < self.min_length:
                raise ParameterError(name, value, allowed)
            return tuple(self._number(f"{name}[{i}]", v, f"a number in {self.interval()}")
                         for i, v in enumerate(seq))
        return self._number(name, value, allowed)


def _field(default: Any, spec: Spec) -> Any:
    return dataclasses.field(default=default, metadata={"spec": spec, "doc": spec.doc})


def number(default: float, lo: float | None = None, hi: float | None = None, *,
           lo_open: bool = False, hi_open: bool = False, doc: str = "") -> Any:
    """A finite real in [lo, hi] (``lo_open``/``hi_open`` exclude the end; None: unbounded)."""
    return _field(default, Spec("number", lo, hi, lo_open, hi_open, doc=doc))


def positive(default: float, doc: str = "") -> Any:
    """A finite real in (0, inf)."""
    return number(default, 0.0, None, lo_open=True, doc=doc)


def nonnegative(default: float, doc: str = "") -> Any:
    """A finite real in [0, inf)."""
    return number(default, 0.0, None, doc=doc)


def integer(default: int, lo: int | None = None, hi: int | None = None, *, doc: str = "") -> Any:
    """An integer (not a bool) in [lo, hi]."""
    return _field(default, Spec("integer", lo, hi, doc=doc))


def flag(default: bool, *, doc: str = "") -> Any:
    """``true`` or ``false`` (not 0 or 1)."""
    return _field(default, Spec("flag", doc=doc))


def choice(default: str, options: Sequence[str], *, doc: str = "") -> Any:
    """One of a fixed set of names."""
    return _field(default, Spec("choice", options=tuple(options), doc=doc))


def numbers(default: Sequence[float], lo: float | None = None, hi: float | None = None, *,
            lo_open: bool = False, length: int | None = None, min_length: int = 0,
            doc: str = "") -> Any:
    """A list of finite reals in [lo, hi], of exactly ``length`` or at least ``min_length``."""
    return _field(tuple(default), Spec("numbers", lo, hi, lo_open, False, length=length,
                                       min_length=min_length, doc=doc))


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A TOML file as a table; any reading problem is a ParameterError naming the file
    (:func:`torqueshape.core.tomlfile.load_toml_file`)."""
    try:
        return load_toml_file(path)
    except TomlFileError as exc:
        raise ParameterError(str(path), "<file>", f"a UTF-8 TOML file: {exc.reason}") from None


class Settings:
    """Base of every validated settings dataclass (subclass it with ``@dataclass(frozen=True)``).

    ``group`` prefixes every error's field name (``"pid"`` → ``pid.landing_clunk``). Fields
    declared with a :class:`Spec` are checked and normalized on construction; a field whose
    type is itself a Settings is built from a nested table by :meth:`from_dict`.
    """

    group: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            spec = f.metadata.get("spec")
            if spec is not None:
                value = spec.validate(self._name(f.name), getattr(self, f.name))
                object.__setattr__(self, f.name, value)
        self.check()

    def check(self) -> None:
        """Cross-field rules; raise ParameterError naming the fields involved."""

    @classmethod
    def _name(cls, field_name: str) -> str:
        return f"{cls.group}.{field_name}" if cls.group else field_name

    @classmethod
    def _nested(cls) -> dict[str, type[Settings]]:
        hints = {f.name: f.default_factory for f in fields(cls)  # type: ignore[arg-type]
                 if f.default_factory is not dataclasses.MISSING}
        return {k: v for k, v in hints.items() if isinstance(v, type) and issubclass(v, Settings)}

    @classmethod
    def from_dict(cls: type[S], data: Mapping[str, Any]) -> S:
        """Build from a table ``{field: value}``; unknown names are errors naming them."""
        if not isinstance(data, Mapping):
            raise ParameterError(cls.group or "<root>", data, "a table of fields")
        known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        nested = cls._nested()
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key not in known:
                raise ParameterError(cls._name(key), value, f"one of {sorted(known)}")
            kwargs[key] = nested[key].from_dict(value) if key in nested else value
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """Every field as TOML-ready values (tuples as lists, nested settings as tables)."""
        out: dict[str, Any] = {}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if isinstance(v, Settings):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out

    @classmethod
    def load(cls: type[S], path: str | os.PathLike[str]) -> S:
        """Read a TOML file of fields; missing fields keep their defaults."""
        return cls.from_dict(read_toml(path))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write every field to TOML, atomically."""
        atomic_write_bytes(Path(path), tomli_w.dumps(self.to_dict()).encode())

    def replace(self: S, **changes: Any) -> S:
        """A copy with ``changes``, validated like a new one."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

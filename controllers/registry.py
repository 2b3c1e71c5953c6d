"""Controllers by name, as the command line and the harness know them, and their settings file.

A controller-settings file (``--controller-settings FILE.toml``) has one table per controller,
named as here, holding fields of that controller's settings class; a controller without a table
keeps its defaults::

    [pid]
    landing_clunk = 0.6

    [lashzone]
    slow_rate = 200.0
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from torqueshape.controllers.base import Controller
from torqueshape.controllers.baselines import (
    LashZone,
    LashZoneSettings,
    LowPass,
    LowPassSettings,
    PassThrough,
    RateLimit,
    RateLimitSettings,
    TorqueDip,
    TorqueDipSettings,
)
from torqueshape.controllers.mpc import LinearMpc, MpcSettings, OracleMpc
from torqueshape.controllers.pid import ActiveDampingPid, OraclePid, PidSettings
from torqueshape.core.errors import ParameterError
from torqueshape.core.settings import Settings, read_toml

__all__ = ["REGISTRY", "Entry", "default_names", "load_settings", "make", "make_tuned", "names",
           "register"]


@dataclass(frozen=True)
class Entry:
    """How to build one controller: from its settings (None: the defaults), and at an
    aggressiveness in (0, 1] (None: it has no such knob)."""

    build: Callable[[Settings | None], Controller]
    settings_class: type[Settings] | None = None
    tuned: Callable[[float], Controller] | None = None
    #: a row of ``compare``'s default set (off: run on request, ``--controllers NAME``)
    default: bool = True


def _c_mpc(settings: Settings | None) -> Controller:
    from torqueshape.controllers.mpc_c import CMpc  # builds C: only when asked for

    return CMpc(settings)


REGISTRY: dict[str, Entry] = {
    "none": Entry(lambda _settings: PassThrough()),
    "ratelimit": Entry(RateLimit, RateLimitSettings, RateLimit.with_aggressiveness),
    "lashzone": Entry(LashZone, LashZoneSettings, LashZone.with_aggressiveness),
    "filter": Entry(LowPass, LowPassSettings, LowPass.with_aggressiveness),
    "dip": Entry(TorqueDip, TorqueDipSettings, TorqueDip.with_aggressiveness),
    "pid": Entry(ActiveDampingPid, PidSettings, ActiveDampingPid.with_aggressiveness),
    "mpc": Entry(LinearMpc, MpcSettings, LinearMpc.with_aggressiveness),
    # reference rows: exact signals (the MPC: the full state) and the truck's own parameters
    "pid-oracle": Entry(OraclePid),
    "mpc-oracle": Entry(OracleMpc),
    # the mpc with its step in the generated C module and its torque monitor (a C compiler)
    "mpc-c": Entry(_c_mpc, MpcSettings, default=False),
}


def register(name: str, entry: Entry) -> None:
    REGISTRY[name] = entry


def _entry(name: str) -> Entry:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ParameterError("controllers", name, f"one of {', '.join(REGISTRY)}") from None


def make(name: str, settings: Mapping[str, Settings] | None = None) -> Controller:
    """The controller ``name``, with its settings from ``settings`` (by name) or its defaults.

    Examples
    --------
    >>> from torqueshape.controllers.pid import PidSettings
    >>> make("pid", {"pid": PidSettings(landing_clunk=0.6)}).settings.landing_clunk
    0.6
    >>> make("pidd")
    Traceback (most recent call last):
    ...
    torqueshape.core.errors.ParameterError: controllers = 'pidd' is invalid: expected one of ...
    """
    entry = _entry(name)
    # a reference row, and the C build, run with their controller's own settings
    own = (settings or {}).get(name)
    return entry.build(own or (settings or {}).get(name.removesuffix("-oracle")
                                                   .removesuffix("-c")))


def make_tuned(name: str, aggressiveness: float) -> Controller | None:
    """The controller at an aggressiveness in (0, 1], or None if it has no knob."""
    tuned = _entry(name).tuned
    return None if tuned is None else tuned(aggressiveness)


def names() -> list[str]:
    return list(REGISTRY)


def default_names() -> list[str]:
    """The rows ``compare`` runs without ``--controllers``."""
    return [n for n, e in REGISTRY.items() if e.default]


def load_settings(path: str | os.PathLike[str]) -> dict[str, Settings]:
    """Read a controller-settings file: ``{name: settings}`` for every table in it."""
    data = read_toml(path)
    out: dict[str, Settings] = {}
    for name, table in data.items():
        entry = REGISTRY.get(name)
        if entry is None or entry.settings_class is None:
            tunable = [n for n, e in REGISTRY.items() if e.settings_class is not None]
            raise ParameterError(f"{path}: [{name}]", table,
                                 f"a table named for one of {', '.join(tunable)}")
        out[name] = entry.settings_class.from_dict(table)
    return out

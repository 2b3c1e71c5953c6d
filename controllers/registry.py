"""Controllers by name, as the command line and the harness know them."""

from __future__ import annotations

from collections.abc import Callable

from torqueshape.controllers.base import Controller
from torqueshape.controllers.baselines import LashZone, LowPass, PassThrough, RateLimit, TorqueDip
from torqueshape.controllers.mpc import LinearMpc
from torqueshape.controllers.pid import ActiveDampingPid
from torqueshape.core.errors import ParameterError

# name → (default factory, aggressiveness factory or None)
REGISTRY: dict[str, tuple[Callable[[], Controller], Callable[[float], Controller] | None]] = {
    "none": (PassThrough, None),
    "ratelimit": (RateLimit, RateLimit.with_aggressiveness),
    "lashzone": (LashZone, LashZone.with_aggressiveness),
    "filter": (LowPass, LowPass.with_aggressiveness),
    "dip": (TorqueDip, TorqueDip.with_aggressiveness),
    "pid": (ActiveDampingPid, ActiveDampingPid.with_aggressiveness),
    "mpc": (LinearMpc, LinearMpc.with_aggressiveness),
}


def register(name: str, factory: Callable[[], Controller],
             tuned: Callable[[float], Controller] | None = None) -> None:
    REGISTRY[name] = (factory, tuned)


def make(name: str) -> Controller:
    try:
        return REGISTRY[name][0]()
    except KeyError:
        raise ParameterError("controllers", name, f"one of {', '.join(REGISTRY)}") from None


def make_tuned(name: str, aggressiveness: float) -> Controller | None:
    """The controller at an aggressiveness in (0, 1], or None if it has no knob."""
    if name not in REGISTRY:
        raise ParameterError("controllers", name, f"one of {', '.join(REGISTRY)}")
    tuned = REGISTRY[name][1]
    return None if tuned is None else tuned(aggressiveness)


def names() -> list[str]:
    return list(REGISTRY)

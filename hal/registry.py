"""Backends by name: a backend class registers itself, and hal.toml's `backend` key picks one."""

from __future__ import annotations

from typing import Callable, TypeVar

from wristctl.config import ConfigError, HalConfig, JointLimits
from wristctl.hal.interface import MotorBackend

_BACKENDS: dict[str, type[MotorBackend]] = {}
B = TypeVar("B", bound=type[MotorBackend])


def register_backend(name: str) -> Callable[[B], B]:
    """Class decorator: make the backend available as `name`."""

    def deco(cls: B) -> B:
        if name in _BACKENDS and _BACKENDS[name] is not cls:
            raise ValueError(f"backend name {name!r} is already registered by {_BACKENDS[name].__name__}")
        _BACKENDS[name] = cls
        return cls

    return deco


def backend_names() -> list[str]:
    """Registered backend names."""
    import wristctl.hal.sim  # noqa: F401  (registers "sim")

    return sorted(_BACKENDS)


def create_backend(hal: HalConfig, limits: JointLimits, name: str | None = None) -> MotorBackend:
    """Build the backend named by `name` (default: hal.toml's `backend`)."""
    names = backend_names()
    chosen = name or hal.backend
    if chosen not in _BACKENDS:
        raise ConfigError(f"hal.toml: backend: {chosen!r} is not a registered backend ({', '.join(names)})")
    return _BACKENDS[chosen](hal, limits)

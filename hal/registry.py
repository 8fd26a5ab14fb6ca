"""Backends by name: a backend class registers itself, or a package declares it as an entry point.

Entry points of the group ``wristctl.backends`` (``name = "package.module:Class"``) make a lab's
own drive a pip-installable package: once installed, ``backend = "name"`` in hal.toml (or
``--backend name``) builds it, and `wristctl backends` lists it. A class in this tree registers
itself with the `register_backend` decorator as well, so a source tree that was never installed
still finds the built-in ones.

A backend with a drive emulator of its own (``--emulate-drives``) offers it as a classmethod
``with_emulated_drives(hal, limits, lockstep)``, or registers a factory of that signature with
`register_emulation` in a module its package imports (the canopen package does: its backend and its
emulated drives never import each other, a third module joins them).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from importlib.metadata import EntryPoint, entry_points
from typing import TypeVar

from wristctl.config import ConfigError, HalConfig, JointLimits
from wristctl.hal.interface import MotorBackend

GROUP = "wristctl.backends"
_BUILTIN = {"sim": "wristctl.hal.sim", "canopen": "wristctl.hal.canopen"}
_BACKENDS: dict[str, type[MotorBackend]] = {}
_EMULATIONS: dict[str, Callable[..., MotorBackend]] = {}
B = TypeVar("B", bound=type[MotorBackend])
F = TypeVar("F", bound=Callable[..., MotorBackend])


def register_backend(name: str) -> Callable[[B], B]:
    """Class decorator: make the backend available as `name`."""

    def deco(cls: B) -> B:
        if name in _BACKENDS and _BACKENDS[name] is not cls:
            raise ValueError(f"backend name {name!r} is already registered by {_BACKENDS[name].__name__}")
        _BACKENDS[name] = cls
        return cls

    return deco


def register_emulation(name: str) -> Callable[[F], F]:
    """Function decorator: `factory(hal, limits, lockstep)` builds the backend `name` with its drive emulator."""

    def deco(factory: F) -> F:
        if name in _EMULATIONS and _EMULATIONS[name] is not factory:
            raise ValueError(f"backend {name!r} already has an emulation ({_EMULATIONS[name].__qualname__})")
        _EMULATIONS[name] = factory
        return factory

    return deco


def _entry_points() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def backend_names() -> list[str]:
    """Registered backend names: the built-in ones, and every installed entry point."""
    return sorted(set(_BUILTIN) | set(_BACKENDS) | set(_entry_points()))


def backend_class(name: str) -> type[MotorBackend]:
    """The class of the backend `name`, importing its module on first use (ConfigError if unknown or broken)."""
    cls = _BACKENDS.get(name)
    if cls is not None:
        return cls
    try:
        if name in _BUILTIN:
            importlib.import_module(_BUILTIN[name])
        else:
            ep = _entry_points().get(name)
            if ep is None:
                raise ConfigError(
                    f"hal.toml: backend: {name!r} is not a registered backend ({', '.join(backend_names())})"
                )
            loaded = ep.load()
            if not (isinstance(loaded, type) and issubclass(loaded, MotorBackend)):
                raise ConfigError(f"entry point {GROUP}:{name} = {ep.value!r} is not a MotorBackend class")
            _BACKENDS.setdefault(name, loaded)
    except ImportError as e:
        raise ConfigError(f"backend {name!r} cannot be imported: {e}") from e
    cls = _BACKENDS.get(name)
    if cls is None:
        raise ConfigError(f"backend {name!r}: its module registers no class of that name")
    return cls


def create_backend(
    hal: HalConfig,
    limits: JointLimits,
    name: str | None = None,
    *,
    emulate_drives: bool = False,
    lockstep: bool | None = None,
) -> MotorBackend:
    """Build the backend named by `name` (default: hal.toml's `backend`).

    `emulate_drives` also starts the backend's own drive emulator in this process (its registered
    emulation, else its class's `with_emulated_drives(hal, limits, lockstep)`; the simulated drive is
    its own); `lockstep` true makes the emulator answer each frame in the sender's thread
    (deterministic), false in a thread of its own, None lets the backend choose.
    """
    cls = backend_class(name or hal.backend)
    if emulate_drives:
        factory = _EMULATIONS.get(name or hal.backend) or getattr(cls, "with_emulated_drives", None)
        if factory is None:
            raise ConfigError(f"--emulate-drives: the {name or hal.backend!r} backend has no drive emulator")
        backend: MotorBackend = factory(hal, limits, lockstep=lockstep)
        return backend
    return cls(hal, limits)  # type: ignore[call-arg]  # the constructor contract: hal.interface.MotorBackend


def describe_backends() -> list[tuple[str, str, str]]:
    """(name, where it comes from, its summary) of every registered backend."""
    eps = _entry_points()
    rows = []
    for name in backend_names():
        origin = f"entry point {eps[name].value}" if name in eps else f"built in ({_BUILTIN.get(name, '?')})"
        try:
            cls = backend_class(name)
            # a compiled class carries no docstring: its module's first line then
            text = cls.__doc__ or getattr(importlib.import_module(cls.__module__), "__doc__", None) or ""
            doc = next(iter(text.strip().splitlines()), "")
        except ConfigError as e:
            doc = f"cannot be loaded: {e}"
        rows.append((name, origin, doc))
    return rows


def print_backends() -> int:
    """`wristctl backends`: the registered backends, one a line."""
    rows = describe_backends()
    width = max(len(n) for n, _, _ in rows)
    for name, origin, doc in rows:
        print(f"{name:<{width}}  {doc}\n{'':<{width}}  ({origin})")
    return 0

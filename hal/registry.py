"""Backends by name. The one registration is an entry point of the group ``wristctl.backends``
(``name = "package.module:Class"`` in a package's pyproject.toml), for the built-in backends as
for a lab's own drive: once its package is installed, ``backend = "name"`` in hal.toml (or
``--backend name``) builds it, and `wristctl backends` lists it with the distribution it comes
from. docs/howto-backend.md says what a backend must offer.

A backend with a drive emulator of its own (``--emulate-drives``, and the contract tests, which run
every registered backend against its emulator) offers it as a classmethod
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
#: The classes loaded so far, by name (from their entry points).
_BACKENDS: dict[str, type[MotorBackend]] = {}
_EMULATIONS: dict[str, Callable[..., MotorBackend]] = {}
B = TypeVar("B", bound=type[MotorBackend])
F = TypeVar("F", bound=Callable[..., MotorBackend])


def register_backend(name: str) -> Callable[[B], B]:
    """Class decorator kept for the modules that call it: it registers nothing (the entry point does) and
    checks that `name` is declared as an entry point, so that a backend is never thought registered when
    nothing can find it (ValueError saying what to add)."""

    def deco(cls: B) -> B:
        if name not in _entry_points():
            raise ValueError(
                f"backend {name!r} ({cls.__module__}.{cls.__qualname__}) is declared by no entry point of {GROUP}: "
                f'add {name} = "{cls.__module__}:{cls.__qualname__}" to [project.entry-points."{GROUP}"] of its '
                "package's pyproject.toml and install it (docs/howto-backend.md)"
            )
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
    """The registered backends' names: every installed entry point of the group, sorted."""
    return sorted(_entry_points())


def backend_class(name: str) -> type[MotorBackend]:
    """The class of the backend `name`, importing its module on first use (ConfigError if unknown or broken)."""
    cls = _BACKENDS.get(name)
    if cls is not None:
        return cls
    ep = _entry_points().get(name)
    if ep is None:
        raise ConfigError(f"hal.toml: backend: {name!r} is not a registered backend ({', '.join(backend_names())})")
    try:
        loaded = ep.load()
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"backend {name!r}: entry point {GROUP}:{name} = {ep.value!r} cannot be loaded: {e}") from e
    if not (isinstance(loaded, type) and issubclass(loaded, MotorBackend)):
        raise ConfigError(f"backend {name!r}: entry point {GROUP}:{name} = {ep.value!r} is not a MotorBackend class")
    _BACKENDS[name] = loaded
    return loaded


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
        ep = eps[name]
        dist = getattr(ep, "dist", None)
        origin = f"entry point {ep.value}" + (f" of {dist.name} {dist.version}" if dist is not None else "")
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
